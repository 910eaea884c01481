//! pc-patch through the binary: pairs and decompositions of a moving cloud, and bad input.
use super::{run_tool, workdir};
use liquid::io::patches::{read_decomposition, read_patch_batch};
use liquid::io::sequence::{Meta, SequenceWriter};
use liquid::Particles;
use std::path::Path;

/// A jittered ball of spacing s, radius r at c, translating with v and turning about z (ids kept).
pub(crate) fn write_moving_ball(dir: &Path, frames: usize, s: f32, dt: f32) {
    let (c, r) = ([0.5f32; 3], 0.12f32);
    let base = liquid::testutil::lattice_ball(c, r, s, 0.0, 4);
    let mut w = SequenceWriter::create(
        dir,
        Meta::new("test", 3, dt as f64, s as f64, vec![0.0; 3], vec![1.0; 3]),
        false,
    )
    .unwrap();
    let (v, omega) = ([0.2f32, -0.1, 0.05], 1.0f32);
    for f in 0..frames {
        let t = f as f32 * dt;
        let (sn, cs) = (omega * t).sin_cos();
        let mut p = Particles::at_rest(
            base.iter()
                .map(|x: &[f32; 3]| {
                    let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
                    [
                        c[0] + cs * d[0] - sn * d[1] + v[0] * t,
                        c[1] + sn * d[0] + cs * d[1] + v[1] * t,
                        c[2] + d[2] + v[2] * t,
                    ]
                })
                .collect(),
        );
        p.vel = base
            .iter()
            .map(|x| {
                let d = [x[0] - c[0], x[1] - c[1]];
                [
                    v[0] - omega * (sn * d[0] + cs * d[1]),
                    v[1] + omega * (cs * d[0] - sn * d[1]),
                    v[2],
                ]
            })
            .collect();
        p.id = Some((0..base.len() as i64).rev().collect());
        w.write(f, &p).unwrap();
    }
}

fn ok(out: &std::process::Output) -> serde_json::Value {
    super::ok_json(out)
}

fn fails(out: &std::process::Output, code: i32, what: &str) {
    super::fails_with("pc-patch", out, code, what)
}

#[test]
fn pairs_from_a_moving_cloud() {
    let d = workdir("pcp-pairs");
    write_moving_ball(&d.join("hi"), 5, 0.01, 0.02);
    let s = ok(&run_tool(
        "pc-patch",
        &d,
        &[
            "pairs",
            "hi",
            "-o",
            "pairs.npz",
            "--patches-per-frame",
            "6",
            "--vtk",
            "--json",
            "-q",
        ],
    ));
    // down-sampling by r = 8 points per input point (within 15%)
    let ratio = s["point_ratio"].as_f64().unwrap();
    assert!((ratio / 8.0 - 1.0).abs() < 0.15, "ratio {ratio}");
    let b = read_patch_batch(&d.join("pairs.npz")).unwrap();
    assert_eq!(
        (b.dim, b.frames, b.k_max, b.n_max, b.features),
        (3, 3, 1280, 10240, 6)
    );
    assert_eq!(b.len(), s["patches"].as_u64().unwrap() as usize);
    assert!(b.len() >= 6, "{} pairs", b.len());
    let r = b.radius[0];
    assert!((r - 3.0 * 0.01 * 2.0).abs() < 1e-6, "radius {r}");
    for p in 0..b.len() {
        let k = b.k[p * 3];
        assert!(b.k[p * 3..p * 3 + 3].iter().all(|&c| c == k) && k > 0);
        for f in 0..3 {
            let bt = p * 3 + f;
            for row in 0..b.k[bt] as usize {
                let o = (bt * b.k_max + row) * 6;
                assert!(b.x[o..o + 3].iter().all(|v| (-1.0..=1.0).contains(v)));
            }
            for row in 0..b.n[bt] as usize {
                let o = (bt * b.n_max + row) * 3;
                assert!(b.y[o..o + 3].iter().all(|v| (-1.0..=1.0).contains(v)));
            }
            // the centre moves with the cloud between frames: |Δc| ≈ |v|·Δt plus the rotation
            if f > 0 {
                let (c0, c1) = (
                    &b.center[(bt - 1) * 3..bt * 3],
                    &b.center[bt * 3..bt * 3 + 3],
                );
                let step: f32 = (0..3).map(|a| (c1[a] - c0[a]).powi(2)).sum::<f32>().sqrt();
                assert!(step > 0.001 && step < 0.01, "centre step {step}");
            }
        }
    }
    assert!(d.join("pairs_sample.vtp").is_file());

    // k_max smaller than a patch: a seeded subset, with a warning
    let out = run_tool(
        "pc-patch",
        &d,
        &[
            "pairs",
            "hi",
            "-o",
            "small.npz",
            "--k-max",
            "8",
            "--patches-per-frame",
            "2",
        ],
    );
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("more than k_max = 8"));
    let b = read_patch_batch(&d.join("small.npz")).unwrap();
    assert!(b.k.iter().all(|&k| k == 8));
}

#[test]
fn decomposition_persists_and_covers() {
    let d = workdir("pcp-dec");
    write_moving_ball(&d.join("lo"), 6, 0.02, 0.02);
    let s = ok(&run_tool(
        "pc-patch",
        &d,
        &["decompose", "lo", "-o", "patches", "--vtk", "--json", "-q"],
    ));
    assert!(s["persistence"].as_f64().unwrap() >= 0.9, "{s}");
    assert_eq!(s["uncovered"], 0);
    assert!(d.join("patches/patches.json").is_file() && d.join("patches/points.pvd").is_file());
    let n = liquid::io::frame::read_frame(&d.join("lo/frame_00003.npz"))
        .unwrap()
        .len();
    let (dec, r) = read_decomposition::<3>(&d.join("patches/patches_00003.npz"), n).unwrap();
    assert!((r - 0.06).abs() < 1e-6);
    assert!(dec.owner.iter().all(|&o| o >= 0));
    assert_eq!(dec.offsets.len(), dec.centers.len() + 1);
}

#[test]
fn bad_input_is_refused() {
    let d = workdir("pcp-bad");
    write_moving_ball(&d.join("hi"), 4, 0.02, 0.02);
    let o = |args: &[&str]| run_tool("pc-patch", &d, args);
    fails(
        &o(&["pairs", "hi", "-o", "p.npz", "--radius", "0"]),
        2,
        "radius",
    );
    fails(
        &o(&["decompose", "hi", "-o", "x", "--radius", "-1"]),
        2,
        "positive",
    );
    fails(
        &o(&["pairs", "hi", "-o", "p.npz", "--frames", "0:2"]),
        2,
        "at least 3 frames",
    );
    fails(&o(&["pairs", "nope", "-o", "p.npz"]), 1, "nope");
    // padded sizes beyond the memory budget are refused before allocating (issue 21.4)
    fails(
        &o(&["pairs", "hi", "-o", "p.npz", "--n-max", "100000000"]),
        2,
        "--n-max 100000000 targets needs about",
    );
    fails(
        &o(&["pairs", "hi", "-o", "p.npz", "--max-memory", "1M"]),
        2,
        "the memory budget is 1 MiB (--max-memory)",
    );
    // a low-res run with other frames
    write_moving_ball(&d.join("lo"), 3, 0.04, 0.02);
    fails(
        &o(&["pairs", "hi", "--lowres", "lo", "-o", "p.npz"]),
        2,
        "must share their frames",
    );
    // a missing frame
    std::fs::remove_file(d.join("hi/frame_00002.npz")).unwrap();
    fails(&o(&["pairs", "hi", "-o", "p.npz"]), 1, "frame_00002");
    fails(&o(&["decompose", "hi", "-o", "x"]), 1, "frame_00002");
    assert!(!d.join("p.npz").exists());
}

#[test]
fn surface_writes_an_aligned_moving_pattern_and_its_truth() {
    use liquid::io::sequence::Sequence;
    let d = workdir("pcp-surface");
    let o = |args: &[&str]| run_tool("pc-patch", &d, args);
    let s = ok(&o(&[
        "surface",
        "-o",
        "blobs",
        "--frames",
        "6",
        "--spacing",
        "0.05",
        "--json",
    ]));
    let (n_lo, n_truth) = (
        s["input_points"].as_u64().unwrap() as usize,
        s["truth_points"].as_u64().unwrap() as usize,
    );
    // half the spacing on the same surfaces: about four times the samples
    let ratio = n_truth as f64 / n_lo as f64;
    assert!(
        (3.0..5.0).contains(&ratio),
        "{n_lo} input, {n_truth} truth samples"
    );
    for (name, n, h) in [("lo", n_lo, 0.05), ("truth", n_truth, 0.025)] {
        let seq = Sequence::open(&d.join("blobs").join(name)).unwrap();
        assert_eq!(seq.len(), 6);
        assert_eq!(seq.meta().spacing, h);
        assert!((seq.meta().dt_frame - 0.02).abs() < 1e-12);
        let frames: Vec<Particles<3>> = (0..6)
            .map(|i| match seq.read(i).unwrap() {
                liquid::Cloud::D3(p) => p,
                _ => panic!("3D"),
            })
            .collect();
        for (f, p) in frames.iter().enumerate() {
            assert_eq!(p.len(), n);
            assert_eq!(
                p.id.as_deref(),
                Some(&(0..n as i64).collect::<Vec<_>>()[..])
            );
            if f == 0 {
                continue;
            }
            // the velocity written is the motion's derivative: the frame difference matches
            // the mean of the two frames' velocities to second order in dt
            let q = &frames[f - 1];
            let mut worst = 0f32;
            for i in 0..n {
                for k in 0..3 {
                    let fd = (p.pos[i][k] - q.pos[i][k]) / 0.02;
                    worst = worst.max((fd - 0.5 * (p.vel[i][k] + q.vel[i][k])).abs());
                }
            }
            assert!(worst < 0.02, "frame {f} of {name}: {worst} m/s");
        }
    }
    // the truth against itself: no error; the sparse input against the truth: some
    let e = |seq: &str| {
        super::ok_json(&run_tool(
            "eval-metrics",
            &d,
            &["surface", seq, "blobs/truth", "--json"],
        ))
    };
    let same = e("blobs/truth");
    assert!(same["velocity_error"].as_f64().unwrap() < 1e-6, "{same}");
    assert!(
        same["density_d1_variance"].as_f64().unwrap() < 1e-12,
        "{same}"
    );
    let lo = e("blobs/lo");
    assert!(lo["velocity_error"].as_f64().unwrap() > 1e-4, "{lo}");
    // bad settings
    fails(
        &o(&["surface", "-o", "x", "--spacing", "0"]),
        2,
        "--spacing",
    );
    fails(
        &o(&["surface", "-o", "x", "--truth-factor", "0.5"]),
        2,
        "sparser",
    );
    fails(&o(&["surface", "-o", "x", "--frames", "0"]), 2, "--frames");
    fails(
        &o(&["surface", "-o", "x", "--spacing", "1e-7"]),
        2,
        "the ground-truth pattern at spacing",
    );
    assert!(!d.join("x").exists());
}
