//! ParaView reads what we write: scripts/pv_verify.py opens a .vtp, .vti (scalar and vector)
//! and .pvd series (particles and a 4D grid) and checks point counts, array names and
//! timesteps. Runs when `pvpython` is present; LIQUID_REQUIRE_PARAVIEW=1 (set by .ci/run)
//! makes its absence a failure.
use super::{paraview, workdir};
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
