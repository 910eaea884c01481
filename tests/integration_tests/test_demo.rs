//! `make demo`, the README's main command, run as a user runs it (with the tools this test
//! build made): it prints both tables with numbers; afterwards `make -q demo-data` finds
//! everything up to date, and touching one input re-plans only the stages that depend on it.
//! Then ParaView (scripts/pv_verify.py) opens one output of every kind the pipeline writes —
//! particle series, SDF grids and series, a 4D grid, deformation fields, meshes, training
//! pairs, the patch decomposition and the upsampled series — checks point counts (computed
//! here from the NPZ files), array names and timestep counts, and renders PNG previews when
//! `xvfb-run` is there. The ParaView part runs when `pvpython` is present
//! (LIQUID_REQUIRE_PARAVIEW=1 makes its absence a failure).
use super::{have, numbers, paraview, workdir};
use liquid::io::frame::read_frame;
use liquid::io::grid::read_grid;
use liquid::io::sequence::list_frames;
use liquid::sdf::mesh::zero_level_set;
use liquid::with_cloud;
use liquid::AnyGrid;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Where cargo put this test build's tools.
fn bin_dir() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_sph-sim")).parent().unwrap()
}

/// `make ARGS OUT=out` with this build's tools; `SRC=` keeps make from rebuilding them (cargo
/// built them for this test run).
fn make(out: &Path, args: &[&str]) -> Output {
    Command::new("make")
        .current_dir(repo())
        .args(args)
        .arg(format!("OUT={}", out.display()))
        .arg(format!("BIN={}", bin_dir().display()))
        .arg("SRC=")
        .output()
        .expect("make starts")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The tool invocations `make -n` plans (lines that run one of our binaries).
fn planned(o: &Output) -> Vec<String> {
    let prefix = format!("{}/", bin_dir().display());
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.strip_prefix(&prefix))
        .map(|l| l.split_whitespace().take(2).collect::<Vec<_>>().join(" "))
        .collect()
}

fn frame_counts(dir: &Path) -> Vec<usize> {
    list_frames(dir)
        .unwrap()
        .iter()
        .map(|f| with_cloud!(&read_frame(f).unwrap(), p => p.len()))
        .collect()
}

fn nodes(path: &Path) -> usize {
    let g = read_grid(path).unwrap().grid;
    liquid::with_grid!(&g, g => g.dims().iter().product::<usize>())
}

/// Vertices and cells of the zero level set of a 2D/3D grid (what the .vtp must hold).
fn surface(path: &Path) -> (usize, usize) {
    let m = match read_grid(path).unwrap().grid {
        AnyGrid::D2(g) => zero_level_set(&g),
        AnyGrid::D3(g) => zero_level_set(&g),
        AnyGrid::D4(_) => panic!("{}: a 4D grid", path.display()),
    };
    (m.vertices.len(), m.cells.len())
}

fn npz_len(path: &Path, name: &str) -> usize {
    let mut z = ndarray_npy::NpzReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let a: ndarray::ArrayD<f32> = z.by_name(name).unwrap();
    a.shape()[0]
}

fn npz_i32(path: &Path, name: &str) -> ndarray::ArrayD<i32> {
    let mut z = ndarray_npy::NpzReader::new(std::fs::File::open(path).unwrap()).unwrap();
    z.by_name(name).unwrap()
}

#[test]
fn make_demo_prints_tables_is_incremental_and_paraview_opens_every_output() {
    let d = workdir("demo");
    let out = d.join("out");
    let run = make(&out, &["demo"]);
    let t = text(&run);
    assert!(run.status.success(), "make demo failed:\n{t}");
    let param = t
        .lines()
        .find(|l| l.contains("parameter network") && l.contains('%'))
        .unwrap_or_else(|| panic!("no fig. 4 row:\n{t}"));
    assert!(!numbers(param).is_empty(), "{param}");
    let full = t
        .lines()
        .find(|l| l.trim_start().starts_with("| full"))
        .unwrap_or_else(|| panic!("no Table 1 row:\n{t}"));
    let n = numbers(full);
    assert_eq!(n.len(), 7, "{full}");
    assert!(n.iter().all(|v| v.is_finite() && *v >= 0.0), "{full}");
    // the jitter table: numbers for every run, fewer jumps with the seamless, steady default than
    // with the paper's switching; and the clean-output checks: no upsampled point outside the
    // tank, none more clumped than the high-res simulation itself
    let row = |label: &str| -> Vec<f64> {
        let l = t
            .lines()
            .filter(|l| l.trim_start().starts_with(label))
            .collect::<Vec<_>>();
        assert_eq!(l.len(), 2, "a jitter row and a clean row for {label}:\n{t}");
        let mut n = numbers(l[0]);
        n.extend(numbers(l[1]));
        n
    };
    let (switch, steady) = (
        row("liquid-3d, patches switched"),
        row("liquid-3d, seamless + steady"),
    );
    for n in [&switch, &steady] {
        assert_eq!(n.len(), 8, "{n:?}");
        assert!(n.iter().all(|v| v.is_finite() && *v >= 0.0), "{n:?}");
        assert_eq!(n[6], 0.0, "points outside the tank: {n:?}");
    }
    assert!(
        steady[1] <= switch[1] && steady[3] <= switch[3],
        "p95 and jumps: {steady:?} vs {switch:?}"
    );
    let truth = t
        .lines()
        .find(|l| l.trim_start().starts_with("the high-res simulation itself"))
        .unwrap_or_else(|| panic!("no truth row:\n{t}"));
    let tn = numbers(truth);
    assert!(
        steady[7] <= tn[0],
        "clumped {} vs the truth's {}",
        steady[7],
        tn[0]
    );

    // nothing to do after a full run
    let q = make(&out, &["-q", "demo-data"]);
    assert_eq!(q.status.code(), Some(0), "make -q demo-data:\n{}", text(&q));
    let again = make(&out, &["-n", "demo-data"]);
    assert!(planned(&again).is_empty(), "{}", text(&again));

    videos(&out);
    generated_liquid_stays_in_the_tank(&out);

    // touching the low-res run re-plans exactly its five consumers
    let pvd = out.join("dam3d-low/frames.pvd");
    let f = std::fs::File::options().append(true).open(&pvd).unwrap();
    f.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5))
        .unwrap();
    drop(f);
    let mut p = planned(&make(&out, &["-n", "demo-data"]));
    p.sort();
    assert_eq!(
        p,
        [
            "pc-patch decompose".to_string(),
            "pc-upsample run".to_string(),
            "pc-upsample run".to_string(),
            "pc-upsample run".to_string(),
            format!("sdf-from-particles {}", out.join("dam3d-low").display()),
        ],
        "{p:?}"
    );

    paraview_opens(&out, &d.join("png"));
}

/// `make video`: each MP4 has the frame count of its sequences, the panels' width, and a
/// decoded middle frame that is not blank (ffprobe and ffmpeg, the real clients).
fn videos(out: &Path) {
    if !paraview() || !have("ffprobe", &["-version"]) {
        assert!(
            !super::required("LIQUID_REQUIRE_FFMPEG"),
            "ffmpeg is required (LIQUID_REQUIRE_FFMPEG=1)"
        );
        eprintln!("skipping make video: pvpython or ffprobe not found");
        return;
    }
    let v = make(out, &["video"]);
    assert!(v.status.success(), "make video:\n{}", text(&v));
    for (name, frames, width) in [
        ("dam.mp4", 11, 3 * 480),
        ("seams.mp4", 100, 2 * 480),
        ("temporal.mp4", 100, 2 * 480),
    ] {
        let mp4 = out.join("video").join(name);
        let s = super::probe_video(&mp4);
        assert_eq!(
            s,
            format!("{width},360,{frames}"),
            "{name}: ffprobe's width, height, frames"
        );
        // one decoded frame as raw grey bytes: points drawn on the white background
        let raw = Command::new("ffmpeg")
            .args(["-v", "error", "-i"])
            .arg(&mp4)
            .args([
                "-vf",
                &format!("select=eq(n\\,{})", frames / 2),
                "-frames:v",
                "1",
            ])
            .args(["-f", "rawvideo", "-pix_fmt", "gray", "-"])
            .output()
            .unwrap();
        let px = &raw.stdout;
        assert_eq!(px.len(), width * 360, "{name}: {}", text(&raw));
        let dark = px.iter().filter(|&&g| g < 200).count();
        assert!(dark > 10_000, "{name}: a blank frame ({dark} drawn pixels)");
    }
}

/// The demo's 2D model knows its tank (the sweep's domain, recorded in the SDFs) and its
/// generated SDF has no liquid outside it: every node outside is at least its distance from the
/// tank (the constant-refinement gen2d had liquid at x = -0.036 in a [0, 1] tank).
fn generated_liquid_stays_in_the_tank(out: &Path) {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("model2d/model.json")).unwrap()).unwrap();
    let lo: Vec<f64> = serde_json::from_value(m["tank"]["min"].clone()).expect("a tank");
    let hi: Vec<f64> = serde_json::from_value(m["tank"]["max"].clone()).expect("a tank");
    let g = read_grid(&out.join("gen2d.npz")).unwrap();
    let AnyGrid::D2(g) = g.grid else {
        panic!("gen2d is 2D")
    };
    let (o, h, d) = (g.origin(), g.spacing(), g.dims());
    let mut outside = 0;
    for j in 0..d[1] {
        for i in 0..d[0] {
            let x = [o[0] + h[0] * i as f64, o[1] + h[1] * j as f64];
            let q: Vec<f64> = (0..2).map(|a| (lo[a] - x[a]).max(x[a] - hi[a])).collect();
            let dist = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
            if dist > 0.0 {
                outside += 1;
                let phi = g.data()[i + d[0] * j] as f64;
                assert!(
                    phi >= dist - 1e-6,
                    "liquid outside the tank at {x:?}: {phi}"
                );
            }
        }
    }
    assert!(outside > 0, "the grid reaches beyond the tank");
}

fn paraview_opens(out: &Path, png: &Path) {
    if !paraview() {
        return;
    }
    let o = |p: &str| out.join(p);
    let (gen_v, gen_c) = surface(&o("gen2d.npz"));
    let (dam_v, dam_c) = surface(&o("dam3d-high-sdf.npz"));
    let low = frame_counts(&o("dam3d-low"));
    let centres: Vec<usize> = (0..low.len())
        .map(|i| npz_len(&o(&format!("patches3d/patches_{i:05}.npz")), "radius"))
        .collect();
    let pairs = o("pairs3d.npz");
    let (k, n) = (npz_i32(&pairs, "k"), npz_i32(&pairs, "n"));
    let sample: i32 = (0..16).map(|b| k[[b, 1]] + n[[b, 1]]).sum();
    let grid_4d = read_grid(&o("dam3d-low-4d.npz")).unwrap().grid;
    let AnyGrid::D4(g4) = grid_4d else {
        panic!("dam3d-low-4d.npz is not 4D")
    };
    let [nx, ny, nz, nt] = g4.dims();
    let particles = json!({"velocity": 3, "density": 1, "pressure": 1});
    let manifest = json!([
        {"file": "drop2d/run_00000/frames.pvd", "points": frame_counts(&o("drop2d/run_00000")),
         "timesteps": frame_counts(&o("drop2d/run_00000")).len(), "arrays": particles},
        {"file": "dam3d-low/frames.pvd", "points": low, "timesteps": low.len(), "arrays": particles},
        {"file": "sdf2d/run_00000/sdf.pvd", "points": nodes(&o("sdf2d/run_00000/sdf_00010.npz")),
         "timesteps": 1, "arrays": {"phi": 1}, "contour": "phi"},
        {"file": "dam3d-low-4d.pvd", "points": nx * ny * nz, "timesteps": nt,
         "arrays": {"phi": 1}, "contour": "phi"},
        {"file": "dam3d-high-sdf.vti", "points": nodes(&o("dam3d-high-sdf.npz")),
         "arrays": {"phi": 1}, "contour": "phi"},
        {"file": "dam3d-high-surface.vtp", "points": dam_v, "cells": dam_c, "surface": true},
        {"file": "defos2d/u_1.vti", "points": nodes(&o("defos2d/u_1.npz")), "arrays": {"u": 3}},
        {"file": "aligned2d/ustar_2.vti", "points": nodes(&o("aligned2d/ustar_2.npz")),
         "arrays": {"ustar": 3}},
        {"file": "defo2d-beta11.vti", "points": nodes(&o("defo2d-beta11.npz")),
         "arrays": {"sdf": 1}, "contour": "sdf"},
        {"file": "gen2d.vti", "points": nodes(&o("gen2d.npz")), "arrays": {"sdf": 1},
         "contour": "sdf"},
        {"file": "gen2d_surface.vtp", "points": gen_v, "cells": gen_c, "surface": true},
        {"file": "pairs3d_sample.vtp", "points": sample, "arrays": {"patch": 1, "role": 1}},
        {"file": "patches3d/points.pvd", "points": low, "timesteps": low.len(),
         "arrays": {"patch_id": 1, "surface_distance": 1}},
        {"file": "patches3d/centres.pvd", "points": centres, "timesteps": low.len(),
         "arrays": {"patch_id": 1, "band": 1}},
        {"file": "up3d/frames.pvd", "points": low.iter().map(|c| 8 * c).collect::<Vec<_>>(),
         "timesteps": low.len(), "arrays": {"velocity": 3, "source": 1}},
    ]);
    let entries = manifest.as_array().unwrap().len();
    let m = out.join("pv-manifest.json");
    std::fs::write(&m, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    let script = repo().join("scripts/pv_verify.py");
    let render = have("xvfb-run", &["--help"]);
    let run = || {
        let mut cmd = if render {
            let mut c = Command::new("xvfb-run");
            c.args(["-a", "pvpython"]);
            c
        } else {
            Command::new("pvpython")
        };
        cmd.arg(&script).arg(&m);
        if render {
            cmd.arg("--png").arg(png);
        }
        cmd.output().unwrap()
    };
    let r = super::retry_xvfb(run);
    let t = text(&r);
    assert!(r.status.success(), "ParaView check failed:\n{t}");
    assert_eq!(t.matches("FILE ").count(), entries, "{t}");
    if render {
        for e in manifest.as_array().unwrap() {
            let f: PathBuf = png.join(format!(
                "{}.png",
                e["file"].as_str().unwrap().replace('/', "_")
            ));
            let bytes = std::fs::metadata(&f)
                .unwrap_or_else(|_| panic!("no preview {}", f.display()))
                .len();
            assert!(bytes > 0, "{}: empty", f.display());
        }
    }
}
