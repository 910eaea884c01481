//! optical-flow-defo through the binary: flow, endpoints, align, apply, and bad input.
use super::{run_tool, workdir};
use liquid::io::grid::{read_grid, write_grid};
use liquid::metrics::sdf_l2;
use liquid::Grid;
use std::path::Path;

fn disc(c: [f64; 2], r: f64) -> Grid<2> {
    Grid::from_fn([41, 41], [0.0; 2], [0.025; 2], |p| {
        (((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() - r) as f32
    })
    .unwrap()
}

fn read2(p: &Path) -> Grid<2> {
    read_grid(p).unwrap().grid.as_dim::<2>().unwrap().clone()
}

fn ok(out: &std::process::Output) {
    super::ok_json(out);
}

/// A one-line error naming `what`, exit code 1.
fn fails(out: &std::process::Output, what: &str) {
    super::fails_with("optical-flow-defo", out, 1, what)
}

#[test]
fn flow_endpoints_align_apply_chain() {
    let d = workdir("ofd-chain");
    // ψ0 a small disc on the left; c1 the same disc moved right; c2 the moved disc grown.
    write_grid(
        &d.join("psi0.npz"),
        &disc([0.3, 0.5], 0.12),
        Some(&[0.0, 0.0]),
    )
    .unwrap();
    write_grid(
        &d.join("c1.npz"),
        &disc([0.6, 0.5], 0.12),
        Some(&[1.0, 0.0]),
    )
    .unwrap();
    write_grid(&d.join("c2.npz"), &disc([0.6, 0.5], 0.2), Some(&[1.0, 1.0])).unwrap();
    // the corner SDFs as a directory (an output inside it would be refused)
    std::fs::create_dir_all(d.join("corners")).unwrap();
    for f in ["psi0.npz", "c1.npz", "c2.npz"] {
        std::fs::copy(d.join(f), d.join("corners").join(f)).unwrap();
    }

    let out = run_tool(
        "optical-flow-defo",
        &d,
        &[
            "flow", "psi0.npz", "c1.npz", "-o", "u.npz", "--res", "21", "--vtk", "--json",
        ],
    );
    ok(&out);
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(s["loss_after"].as_f64().unwrap() < 0.1 * s["loss_before"].as_f64().unwrap());
    assert_eq!(s["defo_dims"], serde_json::json!([21, 21]));
    let u = read2(&d.join("u.npz"));
    assert_eq!((u.dims(), u.ncomp()), ([21, 21], 2));
    let mut v = [0f32; 2];
    u.sample_into([0.6, 0.5], &mut v);
    assert!((v[0] - 0.3).abs() < 0.03 && v[1].abs() < 0.03, "{v:?}");
    assert!(d.join("u.vti").is_file());

    let out = run_tool(
        "optical-flow-defo",
        &d,
        &[
            "endpoints",
            "--corners-from",
            "corners",
            "-o",
            "defos",
            "--res",
            "21",
            "-q",
        ],
    );
    ok(&out);
    for f in [
        "u_1.npz",
        "u_2.npz",
        "psi_1.npz",
        "psi_2.npz",
        "deformations.json",
    ] {
        assert!(d.join("defos").join(f).is_file(), "{f}");
    }
    ok(&run_tool(
        "optical-flow-defo",
        &d,
        &["align", "defos", "-o", "aligned", "--vtk"],
    ));
    assert!(d.join("aligned/ustar_1.vti").is_file());

    // β = (1, 1) reaches c2; β = (0.5, 1) is the grown disc half-way.
    let w = Some(0.05);
    ok(&run_tool(
        "optical-flow-defo",
        &d,
        &[
            "apply",
            "psi0.npz",
            "--aligned",
            "aligned",
            "--beta",
            "1,1",
            "-o",
            "full.npz",
        ],
    ));
    let c2 = disc([0.6, 0.5], 0.2);
    let before = sdf_l2(&disc([0.3, 0.5], 0.12), &c2, w);
    let full = sdf_l2(&read2(&d.join("full.npz")), &c2, w);
    assert!(full < 0.15 * before, "{full} vs {before}");

    ok(&run_tool(
        "optical-flow-defo",
        &d,
        &[
            "apply",
            "psi0.npz",
            "--aligned",
            "aligned",
            "--beta",
            "0.5,1",
            "-o",
            "half.npz",
            "--save-vfin",
            "vfin.npz",
            "--vtk",
        ],
    ));
    let half_target = disc([0.45, 0.5], 0.2);
    let naive_out = run_tool(
        "optical-flow-defo",
        &d,
        &[
            "apply",
            "psi0.npz",
            "--sequential",
            "defos",
            "--beta",
            "0.5,1",
            "-o",
            "naive.npz",
        ],
    );
    ok(&naive_out);
    let aligned_loss = sdf_l2(&read2(&d.join("half.npz")), &half_target, w);
    let naive_loss = sdf_l2(&read2(&d.join("naive.npz")), &half_target, w);
    assert!(
        aligned_loss < 0.5 * naive_loss,
        "aligned {aligned_loss} vs sequential {naive_loss}"
    );
    assert!(d.join("vfin.npz").is_file() && d.join("half.vti").is_file());
}

#[test]
fn bad_input_is_refused_with_one_line_and_no_output() {
    let d = workdir("ofd-bad");
    write_grid(&d.join("a.npz"), &disc([0.5, 0.5], 0.2), None).unwrap();
    let b = Grid::from_fn([33, 33], [0.0; 2], [1.0 / 32.0; 2], |p| (p[0] - 0.5) as f32).unwrap();
    write_grid(&d.join("b.npz"), &b, None).unwrap();
    let b3 = Grid::<3>::zeros([5, 5, 5], [0.0; 3], [0.25; 3], 1).unwrap();
    write_grid(&d.join("b3.npz"), &b3, None).unwrap();
    let o = |args: &[&str]| run_tool("optical-flow-defo", &d, args);

    fails(
        &o(&["flow", "a.npz", "b.npz", "-o", "u.npz"]),
        "different grid sizes",
    );
    fails(&o(&["flow", "a.npz", "b3.npz", "-o", "u.npz"]), "b3.npz");
    fails(
        &o(&["flow", "a.npz", "missing.npz", "-o", "u.npz"]),
        "missing.npz",
    );
    std::fs::write(
        d.join("trunc.npz"),
        &std::fs::read(d.join("a.npz")).unwrap()[..100],
    )
    .unwrap();
    fails(
        &o(&["flow", "a.npz", "trunc.npz", "-o", "u.npz"]),
        "trunc.npz",
    );
    assert!(!d.join("u.npz").exists());

    // apply: not an aligned set, a missing set, β count, a scalar refinement field.
    ok(&o(&[
        "endpoints",
        "--psi0",
        "a.npz",
        "--targets",
        "a.npz",
        "-o",
        "defos",
        "-q",
    ]));
    fails(
        &o(&[
            "apply",
            "a.npz",
            "--aligned",
            "defos",
            "--beta",
            "1",
            "-o",
            "x.npz",
        ]),
        "align",
    );
    fails(
        &o(&[
            "apply",
            "a.npz",
            "--aligned",
            "nope",
            "--beta",
            "1",
            "-o",
            "x.npz",
        ]),
        "nope",
    );
    fails(&o(&["align", "nope", "-o", "al"]), "nope");
    ok(&o(&["align", "defos", "-o", "al"]));
    fails(
        &o(&[
            "apply",
            "a.npz",
            "--aligned",
            "al",
            "--beta",
            "1,1",
            "-o",
            "x.npz",
        ]),
        "2 weights",
    );
    fails(
        &o(&[
            "apply",
            "a.npz",
            "--aligned",
            "al",
            "--beta",
            "1",
            "--refine",
            "a.npz",
            "-o",
            "x.npz",
        ]),
        "2 components",
    );
    assert!(!d.join("x.npz").exists());
    let out = o(&[
        "apply",
        "a.npz",
        "--aligned",
        "al",
        "--beta",
        "nan",
        "-o",
        "x.npz",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let out = o(&["flow", "a.npz", "a.npz", "-o", "u.npz", "--res", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(!d.join("x.npz").exists() && !d.join("u.npz").exists());
}

/// `--corners-from` refuses a directory without every corner (naming the nearest grid), and
/// `endpoints` reports how much of each corner's loss its deformation removed, warning with the
/// cause when psi0 lacks the liquid a corner has.
#[test]
fn endpoints_needs_every_corner_and_says_when_psi0_lacks_liquid() {
    let d = workdir("ofd-corners");
    let put = |dir: &str, name: &str, g: &Grid<2>, alpha: [f64; 2]| {
        std::fs::create_dir_all(d.join(dir)).unwrap();
        write_grid(&d.join(dir).join(name), g, Some(&alpha)).unwrap();
    };
    // four runs along alpha_x = 0 only (the README's old trap): c_1 = (1, 0) is missing
    for (i, a1) in [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0].iter().enumerate() {
        put(
            "edge",
            &format!("run_{i}.npz"),
            &disc([0.3, 0.5], 0.1 + 0.1 * a1),
            [0.0, *a1],
        );
    }
    let out = run_tool(
        "optical-flow-defo",
        &d,
        &[
            "endpoints",
            "--corners-from",
            "edge",
            "-o",
            "defos",
            "--res",
            "21",
        ],
    );
    fails(
        &out,
        "edge: no grid at alpha = [1.0, 0.0] (corner c_1; the nearest is edge/run_0.npz",
    );
    assert!(!d.join("defos").exists());

    // a 2 x 2 drop-2d sweep as 2D+t SDFs: psi0 the smallest drop (the README's old trap) makes
    // u_2 remove little, and endpoints says why; the size range reversed, it does not warn
    for (name, range) in [("small", "[0, 1]"), ("large", "[1, 0]")] {
        let sweep = d.join(format!("{name}.json"));
        std::fs::write(&sweep, format!(r#"{{"scene": "drop-2d", "spacing": 0.02, "duration": 0.6, "fps": 20,
            "params": [{{"name": "drop_x", "steps": 2}}, {{"name": "drop_size", "steps": 2, "range": {range}}}]}}"#)).unwrap();
        for i in 0..4 {
            let idx = i.to_string();
            ok(&run_tool(
                "sph-sim",
                &d,
                &[
                    "sweep",
                    &format!("{name}.json"),
                    "--index",
                    &idx,
                    "-o",
                    &format!("runs-{name}"),
                    "-q",
                ],
            ));
        }
        ok(&run_tool(
            "sdf-from-particles",
            &d,
            &[
                &format!("runs-{name}"),
                "--stack",
                "--res",
                "40",
                "-o",
                &format!("sdfs-{name}"),
                "-q",
            ],
        ));
        let out = run_tool(
            "optical-flow-defo",
            &d,
            &[
                "endpoints",
                "--corners-from",
                &format!("sdfs-{name}"),
                "-o",
                &format!("defos-{name}"),
                "--res",
                "41",
            ],
        );
        ok(&out);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("u_1: tanh loss against") && err.contains("% removed)"),
            "{err}"
        );
        let warned =
            err.contains("warning: u_2 removed only") && err.contains("cannot create liquid");
        assert_eq!(warned, name == "small", "{name}: {err}");
        assert!(!err.contains("warning: u_1"), "{err}");
    }
}

/// A 2D+t SDF (a stacked 2D sequence) is marked as space-time in its NPZ and written for
/// ParaView as a series of 2D slices (not one 3D image with time as z), and so are the
/// deformations and surfaces derived from it.
#[test]
fn space_time_grids_of_2d_runs_are_series_of_2d_slices() {
    let d = workdir("ofd-2dt");
    std::fs::write(
        d.join("sweep.json"),
        r#"{"scene": "drop-2d", "spacing": 0.03, "duration": 0.3, "fps": 20,
            "params": [{"name": "drop_x", "steps": 2}, {"name": "drop_size", "steps": 2, "range": [1, 0]}]}"#,
    )
    .unwrap();
    for i in ["0", "1", "2", "3"] {
        let o = run_tool(
            "sph-sim",
            &d,
            &["sweep", "sweep.json", "--index", i, "-o", "runs", "-q"],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "runs", "--stack", "--res", "24", "-o", "sdfs", "--vtk", "-q",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = read_grid(&d.join("sdfs/run_00000.npz")).unwrap();
    assert!(f.time_axis);
    let liquid::grid::AnyGrid::D3(g) = &f.grid else {
        panic!("2D+t is a 3D grid")
    };
    let nt = g.dims()[2];
    let check_series = |pvd: &str| {
        let entries = liquid::io::vtk::read_pvd(&d.join(pvd)).unwrap();
        assert_eq!(entries.len(), nt, "{pvd}");
        for (k, (t, vti)) in entries.iter().enumerate() {
            assert!((t - (g.origin()[2] + k as f64 * g.spacing()[2])).abs() < 1e-9);
            let v = liquid::io::vtk::read_vti(vti).unwrap();
            assert_eq!(v.dims, [g.dims()[0], g.dims()[1], 1], "{pvd}: a 2D slice");
        }
    };
    check_series("sdfs/run_00000.pvd");
    let o = run_tool(
        "optical-flow-defo",
        &d,
        &[
            "endpoints",
            "--corners-from",
            "sdfs",
            "-o",
            "defos",
            "--res",
            "13",
            "--vtk",
            "-q",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(read_grid(&d.join("defos/psi_1.npz")).unwrap().time_axis);
    check_series("defos/psi_1.pvd");
    // a plain 3D grid stays one image
    let o = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "runs/run_00000/frame_00002.npz",
            "-o",
            "one.npz",
            "--vtk",
            "-q",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!read_grid(&d.join("one.npz")).unwrap().time_axis);
    assert!(d.join("one.vti").is_file());
}
