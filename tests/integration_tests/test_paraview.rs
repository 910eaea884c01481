//! ParaView reads what we write: scripts/pv_verify.py opens a .vtp, .vti (scalar and vector)
//! and .pvd series (particles and a 4D grid) and checks point counts, array names and
//! timesteps. Runs when `pvpython` is present; LIQUID_REQUIRE_PARAVIEW=1 (set by .ci/run)
//! makes its absence a failure.
use super::{paraview, run_tool, workdir};
use liquid::io::grid::write_grid_vtk;
use liquid::io::sequence::{Meta, SequenceWriter};
use liquid::{AnyGrid, Grid, Particles};
use std::process::Command;

#[test]
fn paraview_opens_our_vtk_files() {
    if !paraview() {
        return;
    }
    let d = workdir("paraview");
    let mut w = SequenceWriter::create(
        &d.join("run"),
        Meta::new("test", 3, 0.05, 0.1, vec![0.0; 3], vec![1.0; 3]),
        true,
    )
    .unwrap();
    for i in 0..3 {
        let n = 10 + 5 * i;
        let mut p = Particles::<3>::at_rest(
            (0..n)
                .map(|k| [k as f32 * 0.1, 0.2 * i as f32, 0.5])
                .collect(),
        );
        p.rho = Some(vec![1000.0; n]);
        w.write(i, &p).unwrap();
    }
    let phi = Grid::<3>::from_fn([8, 7, 6], [-1.0; 3], [0.3; 3], |p| {
        ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.8) as f32
    })
    .unwrap();
    write_grid_vtk(&d.join("sdf"), &AnyGrid::D3(phi), "phi").unwrap();
    let u2 = Grid::<2>::from_fn_comps([9, 4], [0.0; 2], [0.5; 2], 2, |p, o| {
        o[0] = p[1] as f32;
        o[1] = -p[0] as f32;
    })
    .unwrap();
    write_grid_vtk(&d.join("u2"), &AnyGrid::D2(u2), "u").unwrap();
    let g4 = Grid::<4>::zeros([5, 4, 3, 6], [0.0; 4], [0.2; 4], 4).unwrap();
    write_grid_vtk(&d.join("u4"), &AnyGrid::D4(g4), "u").unwrap();
    let manifest = r#"[
      {"file": "run/frame_00000.vtp", "points": 10, "cells": 10, "arrays": {"velocity": 3, "density": 1}},
      {"file": "run/frames.pvd", "points": [10, 15, 20], "timesteps": 3, "arrays": {"velocity": 3}},
      {"file": "sdf.vti", "points": 336, "arrays": {"phi": 1}, "contour": "phi"},
      {"file": "u2.vti", "points": 36, "arrays": {"u": 3}},
      {"file": "u4.pvd", "points": 60, "timesteps": 6, "arrays": {"u": 3, "u_t": 1}}
    ]"#;
    std::fs::write(d.join("manifest.json"), manifest).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/pv_verify.py");
    let out = Command::new("pvpython")
        .arg(script)
        .arg(d.join("manifest.json"))
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "ParaView check failed:\n{text}");
    assert_eq!(text.matches("FILE ").count(), 5, "{text}");
}

/// What ParaView's and VTK's own writers make, in every setting (scripts/pv_writer_variants.py:
/// ascii, binary and appended raw / base64 data; no, zlib and LZ4 compression; UInt32 and
/// UInt64 headers; .vtu; SaveData's defaults; legacy 5.1 with METADATA; a .pvd series; .vti),
/// imported by `sph-sim import` and read back value by value.
#[test]
fn paraviews_own_writers_import_in_every_setting() {
    if !paraview() {
        return;
    }
    let d = workdir("paraview-writers");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/pv_writer_variants.py");
    let out = Command::new("pvpython")
        .arg(script)
        .arg(d.join("pv"))
        .output()
        .unwrap();
    super::ok_json(&out);
    let mut files: Vec<String> = std::fs::read_dir(d.join("pv"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|f| {
            f.ends_with(".vtp") && !f.starts_with("step_")
                || f.ends_with(".vtu")
                || f.ends_with(".vtk")
        })
        .collect();
    files.sort();
    assert_eq!(files.len(), 24 + 1 + 2 + 2, "{files:?}");
    let check = |frame: &std::path::Path, shift: f32| {
        let liquid::particles::Cloud::D3(p) = liquid::io::frame::read_frame(frame).unwrap() else {
            panic!("not 3D")
        };
        assert_eq!(p.len(), 50);
        for k in 0..50 {
            let kf = k as f32;
            let x = [
                0.01 * kf + shift,
                0.02 * (k % 7) as f32,
                0.5 + 0.001 * kf * kf,
            ];
            for a in 0..3 {
                assert!((p.pos[k][a] - x[a]).abs() < 1e-6, "{frame:?} point {k}");
            }
            assert_eq!(p.vel[k], [kf, -kf, 0.5 * kf], "{frame:?}");
            assert_eq!(p.rho.as_ref().unwrap()[k], 1000.0 + kf, "{frame:?}");
            assert_eq!(p.id.as_ref().unwrap()[k], 3 * k as i64 + 1, "{frame:?}");
        }
    };
    for f in &files {
        let seq = format!("seq-{f}");
        let input = format!("pv/{f}");
        let out = run_tool(
            "sph-sim",
            &d,
            &[
                "import",
                &input,
                "--fps",
                "50",
                "--spacing",
                "0.01",
                "-o",
                &seq,
                "--quiet",
            ],
        );
        assert!(
            out.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        check(&d.join(&seq).join("frame_00000.npz"), 0.0);
    }
    // a .pvd series: its timesteps give the order and the frame rate
    let out = run_tool(
        "sph-sim",
        &d,
        &[
            "import",
            "pv/series.pvd",
            "--spacing",
            "0.01",
            "-o",
            "series",
            "--quiet",
        ],
    );
    super::ok_json(&out);
    for s in 0..3 {
        check(&d.join(format!("series/frame_{s:05}.npz")), 0.1 * s as f32);
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("series/meta.json")).unwrap()).unwrap();
    assert_eq!(meta["dt_frame"].as_f64(), Some(1.0));
    // ParaView's image data: the compressed and appended files hold the ascii file's values
    let ascii = liquid::io::vtk::read_vti(&d.join("pv/w_ascii.vti")).unwrap();
    assert_eq!(ascii.dims, [7, 5, 4]);
    assert_eq!(ascii.arrays[0].name, "RTData");
    assert_eq!(ascii.arrays[0].data.len(), 140);
    for f in ["w_zlib.vti", "w_lz4.vti"] {
        let v = liquid::io::vtk::read_vti(&d.join("pv").join(f)).unwrap();
        assert_eq!(
            (v.dims, v.origin, v.spacing),
            (ascii.dims, ascii.origin, ascii.spacing)
        );
        // ascii keeps 6 significant digits
        for (a, b) in v.arrays[0]
            .data
            .to_f64()
            .iter()
            .zip(ascii.arrays[0].data.to_f64())
        {
            assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{f}: {a} vs {b}");
        }
    }
}

/// scripts/video.py's surface panels (what `make video-4d` renders from paper A's 4D model): a
/// 4D model's generated surfaces for two α (`defo-train generate --mesh`, one surface per time
/// node) side by side, one video frame per time node, not blank.
#[test]
fn video_renders_generated_surfaces_over_time() {
    let have_ffmpeg = super::have("ffprobe", &["-version"]);
    if !paraview() || !have_ffmpeg {
        assert!(
            !super::required("LIQUID_REQUIRE_FFMPEG"),
            "ffmpeg is required (LIQUID_REQUIRE_FFMPEG=1)"
        );
        eprintln!("skipping the surface video: pvpython or ffprobe not found");
        return;
    }
    let d = workdir("video-surfaces");
    let model = super::test_serve::model();
    let mut panels = Vec::new();
    for (k, a) in ["0.1,0.9", "0.9,0.1"].iter().enumerate() {
        let out = run_tool(
            "defo-train",
            &d,
            &[
                "generate",
                "--model",
                model.to_str().unwrap(),
                "--alpha",
                a,
                "-o",
                &format!("g{k}.npz"),
                "--mesh",
                "-q",
            ],
        );
        super::ok_json(&out);
        panels.push(format!(
            "alpha {a}={}",
            d.join(format!("g{k}_surface.pvd")).display()
        ));
    }
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/video.py");
    let mp4 = d.join("v.mp4");
    // its own X server numbers (from 240: the demo test's make video starts xvfb-run at 99 at
    // the same time), and tries again while Xvfb comes up too late
    let render = || {
        let mut cmd = if std::env::var_os("DISPLAY").is_some() {
            Command::new("pvpython")
        } else {
            let mut c = Command::new("xvfb-run");
            c.args(["-a", "-n", "240", "pvpython"]);
            c
        };
        cmd.arg(&script)
            .arg(&mp4)
            .args(["--fps", "5", "--box", "0,0,0,1,1,1"])
            .args(&panels)
            .output()
            .unwrap()
    };
    let out = super::retry_xvfb(render);
    assert!(
        out.status.success(),
        "video.py: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // the model's 6 time nodes, two 480 × 360 panels
    assert_eq!(super::probe_video(&mp4), "960,360,6");
}
