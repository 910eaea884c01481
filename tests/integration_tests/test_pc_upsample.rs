//! pc-upsample through the binary: fit on pc-patch pairs of a moving ball, eval, run on a
//! low-res sequence, and bad input.
use super::test_pc_patch::write_moving_ball;
use super::{ok_json, paraview, run_tool, snapshot, workdir};
use liquid::io::sequence::Sequence;
use std::path::Path;

fn fails(out: &std::process::Output, code: i32, what: &str) {
    super::fails_with("pc-upsample", out, code, what)
}

/// Pairs from a high-res ball (spacing 0.02), a model trained on them for a few steps, and a
/// low-res run of the same ball (spacing 0.04): r = 8.
fn setup(d: &Path) {
    write_moving_ball(&d.join("hi"), 5, 0.02, 0.02);
    write_moving_ball(&d.join("lo"), 4, 0.04, 0.02);
    let o = |a: &[&str]| run_tool("pc-patch", d, a);
    ok_json(&o(&[
        "pairs",
        "hi",
        "--factor",
        "8",
        "--k-max",
        "128",
        "--n-max",
        "1024",
        "--patches-per-frame",
        "3",
        "-o",
        "pairs.npz",
        "--quiet",
    ]));
}

#[test]
fn fit_eval_and_run_on_a_moving_ball() {
    let d = workdir("pcu-run");
    setup(&d);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    let s = ok_json(&u(&[
        "fit",
        "pairs.npz",
        "--val",
        "pairs.npz",
        "-o",
        "model",
        "--epochs",
        "2",
        "--width-scale",
        "0.125",
        "--json",
        "--quiet",
    ]));
    assert!(s["steps"].as_u64().unwrap() >= 2, "{s}");
    assert!(s["val"]["l_s"].as_f64().unwrap() > 0.0, "{s}");
    assert!(d.join("model/model.safetensors").is_file() && d.join("model/model.json").is_file());
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("model/model.json")).unwrap())
            .unwrap();
    assert_eq!(m["net"]["r"], 8);
    assert_eq!(m["history"].as_array().unwrap().len(), 2);
    // --resume continues from the saved epoch count
    let s2 = ok_json(&u(&[
        "fit",
        "pairs.npz",
        "-o",
        "model",
        "--epochs",
        "3",
        "--resume",
        "--json",
        "--quiet",
    ]));
    assert_eq!(s2["epochs"], 3);
    // several pair files are one training set, in order; a file of another layout is named
    let one = |files: &[&str]| {
        let mut a = vec!["fit"];
        a.extend(files);
        a.extend([
            "-o",
            "model-two",
            "--max-steps",
            "1",
            "--width-scale",
            "0.125",
        ]);
        a.extend(["--json", "--quiet"]);
        u(&a)
    };
    let n1 = ok_json(&one(&["pairs.npz"]))["patches"].as_u64().unwrap();
    let n2 = ok_json(&one(&["pairs.npz", "pairs.npz"]))["patches"]
        .as_u64()
        .unwrap();
    assert_eq!(n2, 2 * n1);
    ok_json(&run_tool(
        "pc-patch",
        &d,
        &[
            "pairs", "hi", "--factor", "8", "--k-max", "64", "--n-max", "512", "-o", "p64.npz",
            "--quiet",
        ],
    ));
    fails(&one(&["pairs.npz", "p64.npz"]), 1, "p64.npz");
    let resume = |flag: &str, value: &str| {
        u(&[
            "fit",
            "pairs.npz",
            "-o",
            "model",
            "--epochs",
            "4",
            "--resume",
            flag,
            value,
            "-q",
        ])
    };
    // resuming with another architecture is an error, not silently the stored one (issue 21.8)
    for (flag, value, what) in [
        ("--width-scale", "0.25", "not made with --width-scale 0.25"),
        ("--factor", "4", "has r = 8; --factor cannot change it"),
    ] {
        let e = resume(flag, value);
        super::fails_with("pc-upsample", &e, 2, what);
    }
    // the same width as stored continues
    ok_json(&resume("--width-scale", "0.125"));
    // Table 1 row with numbers
    let e = u(&["eval", "--model", "model", "pairs.npz"]);
    let text = String::from_utf8_lossy(&ok_json_text(&e)).to_string();
    assert!(
        text.contains("| L_S | L_N | L_M | L_2V | L_2A | L_EV | L_EA |"),
        "{text}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("| full"))
        .expect("a row");
    let nums: Vec<f64> = row
        .split('|')
        .skip(2)
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    assert_eq!(nums.len(), 7, "{row}");
    assert!(nums.iter().all(|v| v.is_finite() && *v >= 0.0), "{row}");
    // the generated patches, read by eval-metrics' independent Table 1
    let e = u(&[
        "eval",
        "--model",
        "model",
        "pairs.npz",
        "--save",
        "gen.npz",
        "--json",
    ]);
    let ours = ok_json(&e);
    let g = liquid::io::patches::read_patch_batch(&d.join("gen.npz")).unwrap();
    let p = liquid::io::patches::read_patch_batch(&d.join("pairs.npz")).unwrap();
    assert_eq!((g.len(), g.frames, g.n_max), (p.len(), 3, 8 * p.k_max));
    for (gn, pk) in g.n.iter().zip(&p.k) {
        assert_eq!(*gn, 8 * pk, "ñ = r·k");
    }
    let t = ok_json(&run_tool(
        "eval-metrics",
        &d,
        &["temporal", "gen.npz", "pairs.npz", "--json"],
    ));
    // one convention: eval-metrics' Table 1 of the saved outputs is eval's, term by term (its
    // L_M from the saved 'source', eval's from the groups of r)
    for k in ["l_s", "l_n", "l_m", "l_2v", "l_2a", "l_ev", "l_ea"] {
        let (a, b) = (ours["terms"][k].as_f64().unwrap(), t[k].as_f64().unwrap());
        assert!(a > 0.0 && (a / b - 1.0).abs() < 1e-6, "{k}: {ours} vs {t}");
    }
    // run: every input point yields r points (generated, or the sub-cell pattern)
    let r = ok_json(&u(&[
        "run", "--model", "model", "lo", "-o", "up", "--vtk", "--json", "--quiet",
    ]));
    assert_eq!(r["frames"], 4);
    let (n_in, n_out) = (
        r["input_points"].as_u64().unwrap(),
        r["output_points"].as_u64().unwrap(),
    );
    assert_eq!(n_out, 8 * n_in, "{r}");
    assert!(r["passed_through"].as_u64().unwrap() < n_in / 10, "{r}");
    // the relaxation separates the clumps the network and the projection leave
    let r0 = ok_json(&u(&[
        "run",
        "--model",
        "model",
        "lo",
        "-o",
        "up-raw",
        "--relax-iters",
        "0",
        "--json",
        "--quiet",
    ]));
    assert_eq!(r0["relaxed"], 0, "{r0}");
    assert!(r["relaxed"].as_u64().unwrap() > 0, "{r}");
    let clumped = |dir: &str| {
        let q = Sequence::open(&d.join(dir)).unwrap();
        let s = q.meta().spacing as f32;
        (0..4)
            .map(|f| {
                let b = q.read(f).unwrap().into_dim::<3>().unwrap();
                liquid::points::confine::clumped_fraction(&b.pos, 0.25 * s)
            })
            .sum::<f64>()
    };
    let (raw, relaxed) = (clumped("up-raw"), clumped("up"));
    assert!(raw > 0.0 && relaxed < 0.25 * raw, "{raw} -> {relaxed}");
    let radius = m["radius"].as_f64().unwrap() as f32;
    let lo = Sequence::open(&d.join("lo")).unwrap();
    let up = Sequence::open(&d.join("up")).unwrap();
    assert_eq!(up.len(), 4);
    assert!(d.join("up/frames.pvd").is_file());
    let mut counts = Vec::new();
    for f in 0..4 {
        let a = lo.read(f).unwrap().into_dim::<3>().unwrap();
        let b = up.read(f).unwrap().into_dim::<3>().unwrap();
        let (mut lo_b, mut hi_b) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in &a.pos {
            for k in 0..3 {
                lo_b[k] = lo_b[k].min(p[k]);
                hi_b[k] = hi_b[k].max(p[k]);
            }
        }
        for p in &b.pos {
            for k in 0..3 {
                assert!(
                    p[k] >= lo_b[k] - radius && p[k] <= hi_b[k] + radius,
                    "{p:?} outside"
                );
            }
        }
        let src = b.source.as_ref().expect("source per point");
        assert_eq!(src.len(), b.pos.len());
        let mut count = vec![0; a.pos.len()];
        for &s in src {
            count[s as usize] += 1;
        }
        assert!(
            count.iter().all(|&c| c == 8),
            "each input point is the source of r points, once"
        );
        counts.push(b.pos.len());
    }
    // surface-only on a block with an interior: points outside every band patch are not
    // upsampled by the network but replaced by the 2×2×2 sub-cell pattern (r per input point)
    let mut w = liquid::io::sequence::SequenceWriter::create(
        &d.join("block"),
        liquid::io::sequence::Meta::new("test", 3, 0.02, 0.04, vec![0.0; 3], vec![1.0; 3]),
        false,
    )
    .unwrap();
    let block: Vec<[f32; 3]> = (0..14 * 14 * 14)
        .map(|i| [(i % 14) as f32, ((i / 14) % 14) as f32, (i / 196) as f32])
        .map(|c| [0.2 + 0.04 * c[0], 0.2 + 0.04 * c[1], 0.2 + 0.04 * c[2]])
        .collect();
    for f in 0..2 {
        w.write(f, &liquid::Particles::<3>::at_rest(block.clone()))
            .unwrap();
    }
    let so = ok_json(&u(&[
        "run",
        "--model",
        "model",
        "block",
        "-o",
        "up-surface",
        "--surface-only",
        "--json",
        "--quiet",
    ]));
    assert_eq!(
        so["output_points"].as_u64().unwrap(),
        8 * 2 * block.len() as u64,
        "{so}"
    );
    assert!(
        so["passed_through"].as_u64().unwrap() > 0,
        "interior points pass through: {so}"
    );
    let full = ok_json(&u(&[
        "run", "--model", "model", "block", "-o", "up-all", "--json", "--quiet",
    ]));
    assert!(
        full["passed_through"].as_u64().unwrap() < so["passed_through"].as_u64().unwrap(),
        "{full} vs {so}"
    );
    // ParaView opens the upsampled series with its arrays (when pvpython is present)
    if paraview() {
        let manifest = serde_json::json!([{
            "file": "up/frames.pvd", "points": counts, "timesteps": 4,
            "arrays": {"velocity": 3, "source": 1}
        }]);
        std::fs::write(d.join("manifest.json"), manifest.to_string()).unwrap();
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/pv_verify.py");
        let out = std::process::Command::new("pvpython")
            .arg(script)
            .arg(d.join("manifest.json"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "ParaView check failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

fn ok_json_text(out: &std::process::Output) -> Vec<u8> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout.clone()
}

#[test]
fn bad_input_is_refused() {
    let d = workdir("pcu-bad");
    setup(&d);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    fails(&u(&["fit", "nope.npz", "-o", "m"]), 1, "nope.npz");
    std::fs::write(
        d.join("trunc.npz"),
        &std::fs::read(d.join("pairs.npz")).unwrap()[..500],
    )
    .unwrap();
    fails(&u(&["fit", "trunc.npz", "-o", "m"]), 1, "trunc.npz");
    fails(
        &u(&["fit", "pairs.npz", "-o", "m", "--epochs", "0"]),
        2,
        "--epochs",
    );
    fails(&u(&["fit", "pairs.npz", "-o", "m", "--lr", "0"]), 2, "--lr");
    assert!(!d.join("m").exists(), "no model written on bad input");
    fails(
        &u(&["eval", "--model", "missing", "pairs.npz"]),
        1,
        "missing",
    );
    fails(
        &u(&["run", "--model", "missing", "lo", "-o", "up"]),
        1,
        "missing",
    );
    // a model of another dimension
    ok_json(&u(&[
        "fit",
        "pairs.npz",
        "-o",
        "m3",
        "--max-steps",
        "1",
        "--width-scale",
        "0.125",
        "--quiet",
    ]));
    let seq2 = d.join("lo2");
    liquid::io::sequence::SequenceWriter::create(
        &seq2,
        liquid::io::sequence::Meta::new("test", 2, 0.02, 0.04, vec![0.0; 2], vec![1.0; 2]),
        false,
    )
    .unwrap()
    .write(
        0,
        &liquid::Particles::<2>::at_rest(vec![[0.5, 0.5], [0.52, 0.5]]),
    )
    .unwrap();
    fails(
        &u(&["run", "--model", "m3", "lo2", "-o", "up2"]),
        2,
        "2D sequence",
    );
    assert!(!d.join("up2").exists());
    // a truncated frame part-way: the error names it and no frames are left behind
    std::fs::create_dir_all(d.join("lo-cut")).unwrap();
    for f in std::fs::read_dir(d.join("lo")).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, d.join("lo-cut").join(f.file_name().unwrap())).unwrap();
    }
    let cut = d.join("lo-cut/frame_00002.npz");
    let bytes = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    fails(
        &u(&["run", "--model", "m3", "lo-cut", "-o", "up-cut", "--vtk"]),
        1,
        "frame_00002.npz",
    );
    let left: Vec<String> = std::fs::read_dir(d.join("up-cut"))
        .map(|r| {
            r.map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect()
        })
        .unwrap_or_default();
    assert!(
        left.iter()
            .all(|n| !n.starts_with("frame") && !n.ends_with(".pvd")),
        "{left:?}"
    );
    // a failed run over an earlier good output leaves that output exactly as it was, and no
    // staging directory behind
    let good = ok_json(&u(&[
        "run", "--model", "m3", "lo", "-o", "up-good", "--vtk", "--json", "--quiet",
    ]));
    assert_eq!(good["frames"], 4);
    let before = snapshot(&d.join("up-good"));
    assert!(before.len() >= 9, "4 frames, 4 .vtp, frames.pvd, meta.json");
    fails(
        &u(&["run", "--model", "m3", "lo-cut", "-o", "up-good", "--vtk"]),
        1,
        "frame_00002.npz",
    );
    assert!(
        snapshot(&d.join("up-good")) == before,
        "the earlier output changed"
    );
    let hidden: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
    // a successful rerun over it with fewer frames replaces it: no stale frames remain
    ok_json(&u(&[
        "run", "--model", "m3", "lo", "-o", "up-good", "--frames", "0:2", "--quiet",
    ]));
    let after = Sequence::open(&d.join("up-good")).unwrap();
    assert_eq!(after.len(), 2);
    assert!(!d.join("up-good/frame_00003.vtp").exists());
    assert!(!d.join("up-good/frames.pvd").exists());
    // its own input as the output: refused before anything is touched
    let lo_before = snapshot(&d.join("lo"));
    fails(
        &u(&["run", "--model", "m3", "lo", "-o", "lo"]),
        2,
        "is the input",
    );
    assert!(snapshot(&d.join("lo")) == lo_before);
    fails(
        &u(&["run", "--model", "m3", "lo", "-o", "up3", "--radius", "0"]),
        2,
        "--radius",
    );
}

/// [`setup`] and a tiny model (one epoch, widths × 0.125) in `d/model`.
pub(crate) fn setup_model(d: &Path) {
    setup(d);
    ok_json(&run_tool(
        "pc-upsample",
        d,
        &[
            "fit",
            "pairs.npz",
            "-o",
            "model",
            "--epochs",
            "1",
            "--width-scale",
            "0.125",
            "--json",
            "--quiet",
        ],
    ));
}

/// [`snapshot`] of `dir` with meta.json's `args` left out.
fn dir_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = snapshot(dir);
    if let Some(bytes) = out.get_mut("meta.json") {
        let mut v: serde_json::Value = serde_json::from_slice(bytes).unwrap();
        v["args"] = serde_json::Value::Null;
        *bytes = v.to_string().into_bytes();
    }
    out
}

#[test]
fn a_run_split_by_frames_writes_what_one_process_writes() {
    let d = workdir("pcu-split");
    setup_model(&d);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    // the decomposition of the whole sequence, once (at the model's patch radius)
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("model/model.json")).unwrap())
            .unwrap();
    let radius = m["radius"].as_f64().unwrap().to_string();
    ok_json(&run_tool(
        "pc-patch",
        &d,
        &[
            "decompose",
            "lo",
            "-o",
            "dec",
            "--radius",
            &radius,
            "--json",
            "-q",
        ],
    ));
    // `run --model model lo --patches dec` and more
    let dec = |more: &[&str]| {
        let mut a = vec!["run", "--model", "model", "lo", "--patches", "dec"];
        a.extend_from_slice(more);
        u(&a)
    };
    let one = ok_json(&dec(&["-o", "one", "--vtk", "--json", "-q"]));
    assert_eq!(one["frames"], 4);
    // two parts, the later one first; each writes only its frames
    let part = |frames: &str| {
        dec(&[
            "--part", "--frames", frames, "-o", "split", "--vtk", "--json", "-q",
        ])
    };
    let p2 = ok_json(&part("2:4"));
    assert_eq!(p2["frames"], 2);
    assert!(d.join("split/frame_00002.npz").is_file() && !d.join("split/frame_00000.npz").exists());
    ok_json(&part("0:2"));
    let (a, b) = (dir_files(&d.join("one")), dir_files(&d.join("split")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs between one process and the parts");
    }
    // meta.json names the one-process command the parts make up
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("split/meta.json")).unwrap()).unwrap();
    let args: Vec<&str> = meta["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        &args[1..],
        [
            "run",
            "--model",
            "model",
            "lo",
            "--patches",
            "dec",
            "-o",
            "split",
            "--vtk",
            "--json",
            "-q"
        ]
    );
    // the joined output opens as one sequence of all the input's frames
    let lo = Sequence::open(&d.join("lo")).unwrap();
    let up = Sequence::open(&d.join("split")).unwrap();
    assert_eq!(up.len(), lo.len());
    // the same part spelled differently (another working directory, ./ paths, flag order, no
    // --quiet) is the same run: accepted, the output byte for byte as it was
    let before = dir_files(&d.join("split"));
    std::fs::create_dir_all(d.join("sub")).unwrap();
    let again = run_tool(
        "pc-upsample",
        &d.join("sub"),
        &[
            "run",
            "--json",
            "--patches",
            "../dec",
            "--vtk",
            "-o",
            "./../split",
            "--frames",
            "0:2",
            "--part",
            "--model",
            "../model/",
            "../lo",
        ],
    );
    ok_json(&again);
    assert!(
        dir_files(&d.join("split")) == before,
        "a respelled part changed the output"
    );
    // a part of another run (different flags) is refused, and the output is left as it was
    fails(
        &dec(&["--part", "--frames", "0:1", "-o", "split", "--ply"]),
        1,
        "written by another run",
    );
    assert!(dir_files(&d.join("split")) == before);
    // --part needs --patches; with --patches the frame step is the decomposition's
    fails(
        &u(&[
            "run", "--model", "model", "lo", "--part", "--frames", "0:2", "-o", "x",
        ]),
        2,
        "--patches",
    );
    fails(&dec(&["--frames", "0:4:2", "-o", "x"]), 2, "frame step");
    fails(
        &dec(&["--frames", "7:9", "-o", "x"]),
        2,
        "no frame of the range",
    );
    // a decomposition of another sequence (more frames than this one has)
    write_moving_ball(&d.join("short"), 2, 0.04, 0.02);
    fails(
        &u(&[
            "run",
            "--model",
            "model",
            "short",
            "--patches",
            "dec",
            "-o",
            "x",
        ]),
        1,
        "decomposition of another sequence",
    );
    assert!(!d.join("x").exists());
}

fn read_f32_npy(path: &Path) -> (Vec<usize>, Vec<f32>) {
    match liquid::io::npy::read_npy(path).unwrap() {
        liquid::io::npy::AnyArray::F32(a) => (a.shape().to_vec(), a.iter().copied().collect()),
        _ => panic!("{}: not float32", path.display()),
    }
}

#[test]
fn latent_codes_follow_particles_and_ignore_a_translation() {
    let d = workdir("pcu-latent");
    setup_model(&d);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    // a lattice block translated by exactly representable steps: every patch sees the same
    // relative positions and velocities in every frame, so its code cannot change
    let s = 0.0625f32;
    let mut w = liquid::io::sequence::SequenceWriter::create(
        &d.join("block"),
        liquid::io::sequence::Meta::new("test", 3, 0.02, s as f64, vec![0.0; 3], vec![2.0; 3]),
        false,
    )
    .unwrap();
    let v = [0.015625f32, 0.0, 0.0078125];
    for f in 0..5 {
        let pos: Vec<[f32; 3]> = (0..6 * 6 * 6)
            .map(|i| [(i % 6) as f32, ((i / 6) % 6) as f32, (i / 36) as f32])
            .map(|c| std::array::from_fn(|a| 0.5 + s * c[a] + f as f32 * v[a]))
            .collect();
        let mut p = liquid::Particles::<3>::at_rest(pos);
        p.vel = vec![[v[0] / 0.02, 0.0, v[2] / 0.02]; p.pos.len()];
        w.write(f, &p).unwrap();
    }
    let j = ok_json(&u(&[
        "latent",
        "--model",
        "model",
        "block",
        "--sequences",
        "12",
        "-o",
        "block.npy",
        "--json",
        "-q",
    ]));
    assert_eq!(
        (j["sequences"].as_u64(), j["frames"].as_u64()),
        (Some(12), Some(5))
    );
    assert!(j["surface_centres"].as_u64().unwrap() > 0, "{j}");
    let (shape, z) = read_f32_npy(&d.join("block.npy"));
    let l = shape[2];
    assert_eq!(shape, [12, 5, 4 * 8], "4 levels × 64·0.125 features");
    for si in 0..12 {
        let row = |t: usize| &z[(si * 5 + t) * l..(si * 5 + t + 1) * l];
        for t in 1..5 {
            assert!(row(t) == row(0), "trajectory {si} changed at frame {t}");
        }
    }
    assert!(
        (1..12).any(|si| z[si * 5 * l..si * 5 * l + l] != z[..l]),
        "different particles have different codes"
    );
    // the rotating ball: codes change over time; --shuffle-frames permutes each trajectory's
    // frames by one permutation, and the frequency measure tells the two apart
    ok_json(&u(&[
        "latent",
        "--model",
        "model",
        "lo",
        "--sequences",
        "8",
        "-o",
        "ball.npy",
        "--json",
        "-q",
    ]));
    ok_json(&u(&[
        "latent",
        "--model",
        "model",
        "lo",
        "--sequences",
        "8",
        "--shuffle-frames",
        "-o",
        "ball-shuffled.npy",
        "--json",
        "-q",
    ]));
    let (sh, a) = read_f32_npy(&d.join("ball.npy"));
    let (_, b) = read_f32_npy(&d.join("ball-shuffled.npy"));
    let (t_n, l) = (sh[1], sh[2]);
    assert!(a[..l] != a[l..2 * l], "the rotating ball's codes change");
    let perm: Vec<usize> = (0..t_n)
        .map(|t| {
            (0..t_n)
                .find(|&q| b[t * l..(t + 1) * l] == a[q * l..(q + 1) * l])
                .expect("a shuffled frame is one of the frames")
        })
        .collect();
    assert_ne!(perm, (0..t_n).collect::<Vec<_>>());
    for s in 0..sh[0] {
        for (t, &q) in perm.iter().enumerate() {
            let o = s * t_n * l;
            assert!(b[o + t * l..o + (t + 1) * l] == a[o + q * l..o + (q + 1) * l]);
        }
    }
    let freq = |f: &str| {
        ok_json(&run_tool("eval-metrics", &d, &["latent", f, "--json"]))["latent_frequency"]
            .as_f64()
            .unwrap()
    };
    let (fa, fb) = (freq("ball.npy"), freq("ball-shuffled.npy"));
    assert!(fa.is_finite() && fb.is_finite() && fa != fb, "{fa} {fb}");
    // bad requests
    fails(
        &u(&[
            "latent",
            "--model",
            "model",
            "lo",
            "--sequences",
            "0",
            "-o",
            "x.npy",
        ]),
        2,
        "--sequences",
    );
    fails(
        &u(&[
            "latent", "--model", "model", "lo", "--frames", "0:1", "-o", "x.npy",
        ]),
        2,
        "at least 2 frames",
    );
    fails(
        &u(&[
            "latent",
            "--model",
            "model",
            "lo",
            "--sequences",
            "100000",
            "-o",
            "x.npy",
        ]),
        2,
        "present in all",
    );
    assert!(!d.join("x.npy").exists());
}

/// Non-finite hyper-parameters are refused before training (they used to hang the EMD), and a
/// model whose weights or model.json hold unusable numbers is refused on loading, naming the
/// file (a NaN weight used to hang `eval`).
#[test]
fn non_finite_settings_and_models_are_refused() {
    let d = workdir("pcu-nonfinite");
    setup_model(&d);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    for (flag, v) in [
        ("--gamma", "nan"),
        ("--mu", "-1"),
        ("--nu", "inf"),
        ("--lr", "inf"),
        ("--decay", "nan"),
    ] {
        let out = u(&["fit", "pairs.npz", "-o", "m", &format!("{flag}={v}")]);
        assert_eq!(out.status.code(), Some(2), "{flag} {v}");
        assert!(!d.join("m").exists());
    }
    // a NaN weight
    std::fs::create_dir_all(d.join("bad")).unwrap();
    std::fs::copy(d.join("model/model.json"), d.join("bad/model.json")).unwrap();
    let mut w = std::fs::read(d.join("model/model.safetensors")).unwrap();
    let header = u64::from_le_bytes(w[..8].try_into().unwrap()) as usize;
    w[8 + header..12 + header].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(d.join("bad/model.safetensors"), &w).unwrap();
    fails(
        &u(&["eval", "--model", "bad", "pairs.npz"]),
        1,
        "bad/model.safetensors: weight",
    );
    // model.json with dt 0
    let mut j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("model/model.json")).unwrap()).unwrap();
    j["dt"] = serde_json::json!(0.0);
    std::fs::write(d.join("bad/model.json"), j.to_string()).unwrap();
    std::fs::copy(
        d.join("model/model.safetensors"),
        d.join("bad/model.safetensors"),
    )
    .unwrap();
    fails(
        &u(&["eval", "--model", "bad", "pairs.npz"]),
        1,
        "bad/model.json: 'dt' is 0",
    );
}

/// Issue 41: the same model on the same moving ball, switching at hand-overs (the paper) and
/// with seamless transitions and steady outputs (the default): eval-metrics jitter reads both
/// (source, branch and patch per point), and the default moves its points less against the
/// liquid, with no more jumps; --steady 0 is the blend alone.
#[test]
fn seamless_steady_outputs_jitter_less_than_switching_patches() {
    let d = workdir("pcu-seamless");
    setup_model(&d);
    write_moving_ball(&d.join("long"), 12, 0.04, 0.02);
    let mut stats = Vec::new();
    for (name, flags) in [
        ("switch", &["--transitions", "switch", "--steady", "0"][..]),
        ("blend", &["--steady", "0"][..]),
        ("steady", &[][..]),
    ] {
        let mut a = vec![
            "run", "--model", "model", "long", "-o", name, "--json", "-q",
        ];
        a.extend_from_slice(flags);
        ok_json(&run_tool("pc-upsample", &d, &a));
        let f = liquid::io::frame::read_frame(&d.join(name).join("frame_00003.npz")).unwrap();
        let liquid::Cloud::D3(p) = f else {
            panic!("3D")
        };
        let (b, pa) = (p.branch.unwrap(), p.patch.unwrap());
        assert!(b.iter().all(|&x| (0..8).contains(&x)) && pa.len() == p.pos.len());
        let out = run_tool("eval-metrics", &d, &["jitter", name, "long", "--json"]);
        stats.push(ok_json(&out)["overall"].clone());
    }
    let v = |i: usize, k: &str| stats[i][k].as_f64().unwrap();
    assert!(v(0, "points") > 1000.0, "{:?}", stats[0]);
    assert!(
        v(2, "mean") < 0.5 * v(0, "mean"),
        "steady {} vs switch {}",
        v(2, "mean"),
        v(0, "mean")
    );
    assert!(v(2, "jump_fraction") <= v(0, "jump_fraction"), "{stats:?}");
    assert!(v(1, "jump_fraction") <= v(0, "jump_fraction"), "{stats:?}");
}

/// The shipped model (make paper-b-3d's, trained on dam breaks, drops and steps at input
/// spacing 0.005715) on a spinning, moving lattice ball at twice that spacing, a shape and a
/// scale it never saw: the patches scale to 3 input spacings, and the output fills the ball at
/// the output spacing without leaving it. A spacing beyond its range and a radius unlike its
/// training's are refused with the reason.
#[test]
fn the_shipped_model_upsamples_a_ball_it_was_not_trained_on() {
    let d = workdir("pcu-shipped");
    let s = 0.01143f32;
    write_moving_ball(&d.join("lo"), 3, s, 0.02);
    let u = |a: &[&str]| run_tool("pc-upsample", &d, a);
    let out = ok_json(&u(&[
        "run",
        "--model",
        "liquid-3d",
        "lo",
        "-o",
        "up",
        "--json",
        "-q",
    ]));
    let meta = Sequence::open(&d.join("up")).unwrap().meta().clone();
    assert!(
        (meta.spacing - s as f64 / 2.0).abs() < 1e-6,
        "{}",
        meta.spacing
    );
    assert!((meta.settings["model_scale"].as_f64().unwrap() - 2.0).abs() < 1e-3);
    assert!((meta.settings["radius"].as_f64().unwrap() - 3.0 * s as f64).abs() < 1e-5);
    let h = s / 2.0;
    let (r, c0, v) = (0.12f32, [0.5f32; 3], [0.2f32, -0.1, 0.05]);
    let mut inside = (0, 0);
    let mut covered = (0, 0);
    let mut nn = (0.0f64, 0);
    // the output's velocity against the ball's rigid motion at the point (ω = 1 about z), and
    // what its source's velocity would be off by
    let mut vel_err = (0.0f64, 0.0f64, 0usize);
    for f in 0..3 {
        let liquid::Cloud::D3(p) =
            liquid::io::frame::read_frame(&d.join(format!("up/frame_{f:05}.npz"))).unwrap()
        else {
            panic!("3D")
        };
        let liquid::Cloud::D3(lo) =
            liquid::io::frame::read_frame(&d.join(format!("lo/frame_{f:05}.npz"))).unwrap()
        else {
            panic!("3D")
        };
        assert_eq!(
            p.pos.len(),
            8 * lo.pos.len(),
            "r = 8 outputs per input point"
        );
        let t = f as f32 * 0.02;
        let c: [f32; 3] = std::array::from_fn(|a| c0[a] + v[a] * t);
        let dist = |x: &[f32; 3]| (0..3).map(|a| (x[a] - c[a]).powi(2)).sum::<f32>().sqrt();
        // write_moving_ball turns the ball at ω = 1 rad/s about z
        let omega = 1.0f32;
        let rigid = |x: &[f32; 3]| {
            [
                v[0] - omega * (x[1] - c[1]),
                v[1] + omega * (x[0] - c[0]),
                v[2],
            ]
        };
        let err2 =
            |a: [f32; 3], b: [f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2) as f64).sum::<f64>();
        let src = p.source.as_ref().unwrap();
        for (i, x) in p.pos.iter().enumerate() {
            vel_err.0 += err2(p.vel[i], rigid(x));
            vel_err.1 += err2(lo.vel[src[i] as usize], rigid(x));
            vel_err.2 += 1;
        }
        assert!(
            p.rho.is_none() && p.p.is_none(),
            "the input has no density or pressure"
        );
        // the ball's surface is half an input spacing beyond its outer particles: every output
        // point within half an output spacing of it (the network spreads its points a little)
        inside.0 += p.pos.iter().filter(|x| dist(x) <= r + 0.75 * s).count();
        inside.1 += p.pos.len();
        assert!(
            p.pos.iter().all(|x| dist(x) < r + 1.5 * s),
            "a point far off the ball"
        );
        // a dense lattice ball at the output spacing (the rotation does not matter for
        // coverage): its points deeper than one input spacing each have an output point nearby
        let grid = liquid::spatial::CellGrid::build(h, &p.pos);
        for x in liquid::testutil::lattice_ball(c, r - s, h, 0.0, 9) {
            let mut near = false;
            grid.for_each_neighbor(&p.pos, x, h, |_, _, _| near = true);
            covered.0 += usize::from(near);
            covered.1 += 1;
        }
        for (i, &x) in p.pos.iter().enumerate().step_by(7) {
            let mut best = f32::INFINITY;
            grid.for_each_neighbor(&p.pos, x, 3.0 * h, |j, _, d2| {
                if j as usize != i {
                    best = best.min(d2.sqrt());
                }
            });
            nn.0 += best.min(3.0 * h) as f64;
            nn.1 += 1;
        }
    }
    let inside = inside.0 as f64 / inside.1 as f64;
    let covered = covered.0 as f64 / covered.1 as f64;
    let nn = nn.0 / nn.1 as f64 / h as f64;
    let rms = |e: f64| (e / vel_err.2 as f64).sqrt();
    let (ve, vs) = (rms(vel_err.0), rms(vel_err.1));
    eprintln!(
        "shipped model on a ball: inside {inside:.4}, covered {covered:.4}, nn {nn:.3} h, \
         rms velocity error {ve:.5} m/s (the source's {vs:.5}); {out}"
    );
    assert!(
        ve < 0.7 * vs,
        "velocity error {ve} against the source's {vs}"
    );
    assert!(inside > 0.99, "{inside}");
    assert!(covered > 0.9, "{covered}");
    assert!(
        (0.4..1.2).contains(&nn),
        "mean nearest-neighbour distance {nn} output spacings"
    );

    // a sequence at 8.7x the training spacing, and a radius of 1.5 input spacings (the model's
    // own radius in world units, unscaled): refused, naming the sequence, with nothing written
    write_moving_ball(&d.join("coarse"), 2, 0.05, 0.02);
    let e = u(&[
        "run",
        "--model",
        "liquid-3d",
        "coarse",
        "-o",
        "up-coarse",
        "-q",
    ]);
    fails(&e, 2, "coarse: particle spacing 0.05 is 8.749 times");
    assert!(!d.join("up-coarse").exists());
    let e = u(&[
        "run",
        "--model",
        "liquid-3d",
        "lo",
        "--radius",
        "0.017145",
        "-o",
        "up-r",
        "-q",
    ]);
    fails(
        &e,
        2,
        "1.50 input spacings of this sequence; the network was trained on patches of 3.00",
    );
    assert!(!d.join("up-r").exists());
}
