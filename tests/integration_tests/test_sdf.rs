//! sdf-from-particles: analytic shapes, stacking, and bad input.
use super::{run_tool, workdir};
use liquid::io::frame::write_frame;
use liquid::io::grid::read_grid;
use liquid::io::sequence::{Meta, SequenceWriter};
use liquid::sdf::{interface_points, sdf_from_particles, LevelSetParams, Placement};
use liquid::{AnyGrid, Grid, Particles};

/// Lattice points of spacing `s` inside the ball of radius `r0` around `c`, jittered by ±5% of s.
fn ball<const D: usize>(c: [f32; D], r0: f32, s: f32) -> Vec<[f32; D]> {
    liquid::testutil::lattice_ball(c, r0, s, 0.5, 3)
}

fn check_ball<const D: usize>() {
    let (s, r0) = (0.02f32, 0.3f32);
    let c = [0.5f32; D];
    let pos = ball(c, r0, s);
    let at = Placement::<D>::new([0.0; D], [1.0; D], Some(50), None).unwrap(); // dx = s
    let g = sdf_from_particles(&pos, &LevelSetParams::new(s as f64), &at, None).unwrap();
    let dx = at.spacing as f32;
    // zero level set within half a cell of the true radius, everywhere
    let pts = interface_points(&g);
    assert!(pts.len() > 50);
    let worst = pts
        .iter()
        .map(|p| ((0..D).map(|a| (p[a] - c[a]).powi(2)).sum::<f32>().sqrt() - r0).abs())
        .fold(0.0, f32::max);
    assert!(
        worst <= 0.5 * dx,
        "{D}D: zero level set off the radius by {:.2} cells",
        worst / dx
    );
    // sign and distance: φ ≈ |x − c| − r0; |∇φ| ≈ 1 in the band 1 to 3 cells off the surface
    for lin in 0..g.num_nodes() {
        let idx = g.unlinear(lin);
        let p = g.position(idx);
        let d = (0..D)
            .map(|a| (p[a] as f32 - c[a]).powi(2))
            .sum::<f32>()
            .sqrt()
            - r0;
        let v = g.get(idx, 0);
        if d.abs() > dx {
            assert_eq!(v < 0.0, d < 0.0, "{D}D: wrong sign at {p:?}");
        }
        if d.abs() > 5.0 * dx && d + r0 > 8.0 * dx {
            // far field (coarse closest-point sweeps, interpolated), away from the kink at the
            // centre where the interpolated cone is blunted: within a cell
            assert!(
                (v - d).abs() <= dx,
                "{D}D: far φ = {v}, distance {d} at {p:?}"
            );
        }
        let interior = (0..D).all(|a| idx[a] > 0 && idx[a] + 1 < g.dims()[a]);
        if interior && d.abs() >= dx && d.abs() <= 3.0 * dx {
            let grad = g.gradient_at(idx, 0);
            let n = grad.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((n - 1.0).abs() <= 0.05, "{D}D: |∇φ| = {n} at {p:?}");
            assert!(
                (v - d).abs() <= 0.5 * dx,
                "{D}D: φ = {v}, distance {d} at {p:?}"
            );
        }
    }
}

#[test]
fn disk_and_sphere_are_recovered() {
    check_ball::<2>();
    check_ball::<3>();
}

#[test]
fn box_centre_is_the_distance_to_the_nearest_face() {
    let s = 0.02f32;
    let (lo, hi) = ([0.2f32, 0.3, 0.25], [0.6f32, 0.5, 0.75]);
    let n: [usize; 3] = std::array::from_fn(|a| ((hi[a] - lo[a]) / s).round() as usize);
    let mut pos = Vec::new();
    for i in 0..n[0] {
        for j in 0..n[1] {
            for k in 0..n[2] {
                pos.push([
                    lo[0] + (i as f32 + 0.5) * s,
                    lo[1] + (j as f32 + 0.5) * s,
                    lo[2] + (k as f32 + 0.5) * s,
                ]);
            }
        }
    }
    let at = Placement::<3>::new([0.0; 3], [0.8, 0.8, 1.0], None, Some(0.02)).unwrap();
    let g = sdf_from_particles(&pos, &LevelSetParams::new(s as f64), &at, None).unwrap();
    let centre = [0.4, 0.4, 0.5];
    let v = g.sample(centre);
    assert!(
        (v + 0.1).abs() <= 0.02,
        "φ(centre) = {v}, expected −0.1 (nearest faces at y = 0.3 and 0.5)"
    );
}

fn ball_frame(d: &std::path::Path, name: &str, c: [f32; 3], r: f32) -> std::path::PathBuf {
    let p = d.join(name);
    write_frame(&p, &Particles::at_rest(ball(c, r, 0.05))).unwrap();
    p
}

#[test]
fn stacking_slices_equal_the_frames_and_metadata_is_right() {
    let d = workdir("sdf-stack");
    let dir = d.join("run");
    let mut meta = Meta::new("test", 3, 0.1, 0.05, vec![0.0; 3], vec![1.0; 3]);
    meta.alpha = Some(vec![0.25, 0.5]);
    let mut w = SequenceWriter::create(&dir, meta, false).unwrap();
    for k in 0..4 {
        w.write(
            k,
            &Particles::at_rest(ball([0.3 + 0.1 * k as f32, 0.5, 0.5], 0.2, 0.05)),
        )
        .unwrap();
    }
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &["run", "--stack", "--res", "20", "-o", "st.npz", "-q"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &["run", "--res", "20", "-o", "frames", "--vtk", "-q"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let st = read_grid(&d.join("st.npz")).unwrap();
    assert_eq!(st.alpha, Some(vec![0.25, 0.5]));
    let AnyGrid::D4(g4) = st.grid else {
        panic!("4D grid expected")
    };
    // the domain [0, 1]³ plus two particle spacings (0.05) beyond each wall, 20 cells
    assert_eq!(g4.dims(), [21, 21, 21, 4]);
    let near = |a: [f64; 4], b: [f64; 4]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
    assert!(
        near(g4.origin(), [-0.1, -0.1, -0.1, 0.0]),
        "{:?}",
        g4.origin()
    );
    assert!(
        near(g4.spacing(), [0.06, 0.06, 0.06, 0.1]),
        "{:?}",
        g4.spacing()
    );
    for k in 0..4 {
        let AnyGrid::D3(f) = read_grid(&d.join(format!("frames/sdf_{k:05}.npz")))
            .unwrap()
            .grid
        else {
            panic!()
        };
        let n3 = f.num_nodes();
        assert_eq!(&g4.data()[k * n3..(k + 1) * n3], f.data(), "slice {k}");
    }
    assert_eq!(
        liquid::io::vtk::read_pvd(&d.join("frames/sdf.pvd"))
            .unwrap()
            .len(),
        4
    );
    // frames 1:4:2 and a temporal down-sampling to 2 nodes
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "run", "--stack", "--frames", "0:4:2", "--res", "20", "-o", "st2.npz", "-q",
        ],
    );
    assert!(out.status.success());
    let AnyGrid::D4(g) = read_grid(&d.join("st2.npz")).unwrap().grid else {
        panic!()
    };
    assert_eq!((g.dims()[3], g.spacing()[3]), (2, 0.2));
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "run", "--stack", "--res-t", "3", "--res", "20", "-o", "st3.npz", "-q",
        ],
    );
    assert!(out.status.success());
    let AnyGrid::D4(g) = read_grid(&d.join("st3.npz")).unwrap().grid else {
        panic!()
    };
    assert_eq!(g.dims()[3], 3);
    assert!((g.spacing()[3] - 0.15).abs() < 1e-12);
}

#[test]
fn single_frame_mesh_and_vtk() {
    let d = workdir("sdf-mesh");
    ball_frame(&d, "b.npz", [0.0, 0.0, 0.0], 0.5);
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "b.npz",
            "-o",
            "b_sdf.npz",
            "--res",
            "32",
            "--mesh",
            "b.ply",
            "--vtk",
            "-q",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(d.join("b_sdf.vti").is_file());
    let text = std::fs::read(d.join("b.ply")).unwrap();
    assert!(text.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    let v = liquid::io::vtk::read_vti(&d.join("b_sdf.vti")).unwrap();
    assert_eq!(v.arrays[0].name, "phi");
}

#[test]
fn mesh_vertices_sharp_moves_the_vertices_and_keeps_the_triangles() {
    let d = workdir("sdf-mesh-sharp");
    ball_frame(&d, "b.npz", [0.0, 0.0, 0.0], 0.5);
    let mesh = |name: &str, how: &str| {
        let out = run_tool(
            "sdf-from-particles",
            &d,
            &[
                "b.npz",
                "-o",
                "s.npz",
                "--res",
                "32",
                "--mesh",
                name,
                "--mesh-vertices",
                how,
                "-q",
            ],
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::read(d.join(name)).unwrap()
    };
    let (mean, sharp) = (mesh("mean.ply", "mean"), mesh("sharp.ply", "sharp"));
    // the same header, vertex count and faces (binary: the same length), other vertex bytes
    assert_eq!(mean.len(), sharp.len());
    assert_ne!(mean, sharp);
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &["b.npz", "-o", "t.npz", "--mesh-vertices", "sharp", "-q"],
    );
    assert!(!out.status.success() && !d.join("t.npz").exists());
}

#[test]
fn bad_input_gives_clear_errors() {
    let d = workdir("sdf-bad");
    ball_frame(&d, "b.npz", [0.5, 0.5, 0.5], 0.2);
    let cases: &[(&[&str], i32, &str)] = &[
        (
            &["b.npz", "-o", "x.npz", "--bounds", "5,5,5,6,6,6"],
            1,
            "contain none of the particles",
        ),
        (
            &["b.npz", "-o", "x.npz", "--bounds", "0,0,1,1"],
            2,
            "--bounds needs 6 numbers for 3D data",
        ),
        (&["missing.npz", "-o", "x.npz"], 1, "missing.npz"),
        (
            &["b.npz", "-o", "x.npz", "--stack"],
            2,
            "--stack needs a sequence directory",
        ),
        (
            &["b.npz", "-o", "x.npz", "--mesh", "m.obj"],
            2,
            "unknown mesh type '.obj'",
        ),
        // sizes from flags are checked against the memory budget before allocating (21.4)
        (
            &["b.npz", "-o", "x.npz", "--res", "100000"],
            2,
            "PiB; the memory budget is",
        ),
        (
            &["b.npz", "-o", "x.npz", "--res", "64", "--max-memory", "1M"],
            2,
            "needs about 4.190 MiB; the memory budget is 1 MiB (--max-memory)",
        ),
        (
            &["b.npz", "-o", "x.npz", "--supersample", "100000"],
            2,
            "supersampled 100000×",
        ),
        (
            &["b.npz", "-o", "x.npz", "--max-memory", "lots"],
            2,
            "--max-memory: 'lots' is not a size",
        ),
        // a kernel as wide as the world took hours (issue 21.6)
        (
            &["b.npz", "-o", "x.npz", "--kernel-radius", "1e6"],
            2,
            "--kernel-radius in [1, 16]",
        ),
        // accepted though meaningless (issue 21.8)
        (
            &["b.npz", "-o", "x.npz", "--band=-1"],
            2,
            "--band must be a positive width",
        ),
    ];
    for (args, code, msg) in cases {
        let out = run_tool("sdf-from-particles", &d, args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(*code), "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
    }
    // empty cloud and NaN positions are refused by the frame reader, naming the file
    let mut z = liquid::io::npy::NpzOut::create(&d.join("empty.npz"), false).unwrap();
    z.add_f32("pos", &ndarray::Array2::<f32>::zeros((0, 3)))
        .unwrap();
    z.finish().unwrap();
    let out = run_tool("sdf-from-particles", &d, &["empty.npz", "-o", "x.npz"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("empty.npz: frame has no particles"));
    let mut a = ndarray::Array2::<f32>::zeros((3, 2));
    a[[1, 0]] = f32::NAN;
    let mut z = liquid::io::npy::NpzOut::create(&d.join("nan.npz"), false).unwrap();
    z.add_f32("pos", &a).unwrap();
    z.finish().unwrap();
    let out = run_tool("sdf-from-particles", &d, &["nan.npz", "-o", "x.npz"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("nan.npz: 'pos' of particle 1 is not finite")
    );
    // a 2D frame inside a 3D sequence
    let dir = d.join("run");
    let mut w = SequenceWriter::create(
        &dir,
        Meta::new("test", 3, 0.1, 0.05, vec![0.0; 3], vec![1.0; 3]),
        false,
    )
    .unwrap();
    w.write(0, &Particles::at_rest(ball([0.5, 0.5, 0.5], 0.2, 0.05)))
        .unwrap();
    write_frame(
        &dir.join("frame_00001.npz"),
        &Particles::<2>::at_rest(vec![[0.5, 0.5]; 4]),
    )
    .unwrap();
    let out = run_tool("sdf-from-particles", &d, &["run", "--stack", "-o", "x.npz"]);
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("frame_00001.npz: frame is 2D but meta.json says dim = 3"));
    assert!(!d.join("x.npz").exists(), "a failed run left an output");
    let _ = Grid::<2>::zeros([2, 2], [0.0; 2], [1.0; 2], 1);
}

/// `--sparse` writes a narrow band whose values are the dense run's within the band, readable by
/// every grid reader (densified), and the same mesh.
#[test]
fn sparse_narrow_band_matches_the_dense_run() {
    let d = workdir("sdf-sparse");
    ball_frame(&d, "b.npz", [0.0, 0.0, 0.0], 0.5);
    let common = ["b.npz", "--res", "48", "-q"];
    for (out, mesh, extra) in [
        ("dense.npz", "dense.ply", None),
        ("band.npz", "band.ply", Some("--sparse")),
    ] {
        let mut args: Vec<&str> = common.to_vec();
        args.extend(["-o", out, "--mesh", mesh]);
        args.extend(extra);
        let o = run_tool("sdf-from-particles", &d, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let z = liquid::io::npy::NpzIn::open(&d.join("band.npz")).unwrap();
    assert!(z.has("block_values") && !z.has("values"));
    let sparse = match liquid::io::grid::read_sparse_grid(&d.join("band.npz")).unwrap() {
        liquid::io::grid::AnySparse::D3(g) => g,
        _ => panic!("a 3D frame gives a 3D band"),
    };
    let dense = read_grid(&d.join("dense.npz")).unwrap().grid;
    let banded = read_grid(&d.join("band.npz")).unwrap().grid;
    let (AnyGrid::D3(dense), AnyGrid::D3(banded)) = (dense, banded) else {
        panic!("3D grids")
    };
    assert_eq!(dense.dims(), banded.dims());
    let h = dense.spacing()[0] as f32;
    let bg = sparse.background();
    assert!((bg - 4.0 * h).abs() < 1e-6 * h);
    let mut in_band = 0;
    for (a, b) in dense.data().iter().zip(banded.data()) {
        assert_eq!(*a < 0.0, *b < 0.0);
        if a.abs() < 3.5 * h {
            in_band += 1;
            assert!((a - b).abs() < 1e-2 * h, "dense {a}, band {b}");
        } else if a.abs() > 4.5 * h {
            assert_eq!(b.abs(), bg);
        }
    }
    assert!(in_band > 1000);
    // the same mesh, byte for byte apart from the vertex order
    let size = |p: &str| std::fs::metadata(d.join(p)).unwrap().len();
    assert_eq!(size("dense.ply"), size("band.ply"));
    // single frames only, and not with --stack or --supersample
    for (args, msg) in [
        (
            &["b.npz", "-o", "x.npz", "--sparse", "--supersample", "2"][..],
            "cannot be used with",
        ),
        (
            &["b.npz", "-o", "x.npz", "--sparse", "--stack"][..],
            "cannot be used with",
        ),
    ] {
        let o = run_tool("sdf-from-particles", &d, args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(msg), "{err}");
    }
    // a truncated narrow band names the file
    let bytes = std::fs::read(d.join("band.npz")).unwrap();
    std::fs::write(d.join("cut.npz"), &bytes[..bytes.len() / 2]).unwrap();
    let e = read_grid(&d.join("cut.npz")).unwrap_err().to_string();
    assert!(e.contains("cut.npz"), "{e}");
}
