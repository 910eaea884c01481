//! eval-metrics through the binary: JSON keys, sequences, CSV, bad input.
use super::{run_tool, workdir};
use liquid::io::frame::write_frame;
use liquid::io::sequence::{Meta, SequenceWriter};
use liquid::Particles;

fn cloud(n: usize, shift: f32) -> Particles<3> {
    Particles::at_rest(
        (0..n)
            .map(|i| [i as f32 * 0.1 + shift, (i % 3) as f32 * 0.2, 0.0])
            .collect(),
    )
}

#[test]
fn points_json_has_the_contract_keys_and_known_values() {
    let d = workdir("em-points");
    write_frame(&d.join("a.npz"), &cloud(20, 0.0)).unwrap();
    write_frame(&d.join("b.npz"), &cloud(20, 0.05)).unwrap();
    let out = run_tool("eval-metrics", &d, &["points", "a.npz", "b.npz", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in ["emd", "chamfer", "chamfer_sq", "hausdorff", "n_a", "n_b"] {
        assert!(v.get(k).is_some(), "missing key {k}: {v}");
    }
    // a rigid shift by 0.05 along x: every point's partner is its shifted copy
    assert!((v["emd"].as_f64().unwrap() - 0.0025).abs() < 1e-7, "{v}");
    assert!((v["hausdorff"].as_f64().unwrap() - 0.05).abs() < 1e-6);
    assert_eq!(v["n_a"], 20);
}

#[test]
fn sequences_give_rows_csv_and_a_mean() {
    let d = workdir("em-seq");
    for (name, shift) in [("a", 0.0f32), ("b", 0.02)] {
        let mut w = SequenceWriter::create(
            &d.join(name),
            Meta::new("test", 3, 0.1, 0.1, vec![-1.0; 3], vec![5.0; 3]),
            false,
        )
        .unwrap();
        for k in 0..3 {
            w.write(k, &cloud(10, shift * k as f32)).unwrap();
        }
    }
    let out = run_tool(
        "eval-metrics",
        &d,
        &["points", "a", "b", "--csv", "rows.csv", "--json"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 3);
    let mean = v["mean"]["hausdorff"].as_f64().unwrap();
    assert!((mean - 0.02).abs() < 1e-6, "mean of 0, 0.02, 0.04: {mean}");
    let csv = std::fs::read_to_string(d.join("rows.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    assert!(csv.starts_with("n_a,n_b,emd,"));
    let out = run_tool("eval-metrics", &d, &["sim", "a"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("kinetic_energy"));
}

#[test]
fn bad_input_gives_clear_errors() {
    let d = workdir("em-bad");
    write_frame(&d.join("a.npz"), &cloud(5, 0.0)).unwrap();
    write_frame(
        &d.join("b2.npz"),
        &Particles::<2>::at_rest(vec![[0.0, 0.0]; 5]),
    )
    .unwrap();
    let out = run_tool("eval-metrics", &d, &["points", "a.npz", "b2.npz"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("a.npz is 3D but b2.npz is 2D"));
    let mut w = SequenceWriter::create(
        &d.join("s"),
        Meta::new("test", 3, 0.1, 0.1, vec![0.0; 3], vec![1.0; 3]),
        false,
    )
    .unwrap();
    w.write(0, &cloud(5, 0.0)).unwrap();
    w.write(1, &cloud(5, 0.0)).unwrap();
    let out = run_tool("eval-metrics", &d, &["points", "s", "a.npz"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("s has 2 frames but a.npz has 1"));
    let mut z = liquid::io::npy::NpzOut::create(&d.join("empty.npz"), false).unwrap();
    z.add_f32("pos", &ndarray::Array2::<f32>::zeros((0, 3)))
        .unwrap();
    z.finish().unwrap();
    let out = run_tool("eval-metrics", &d, &["points", "a.npz", "empty.npz"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("empty.npz: frame has no particles"), "{err}");
    let out = run_tool(
        "eval-metrics",
        &d,
        &["points", "a.npz", "a.npz", "--csv", "no/dir/x.csv"],
    );
    assert_eq!(out.status.code(), Some(1));
}

fn patch_file(path: &std::path::Path, vel: f32, with_source: bool) {
    let (b, t, n) = (2usize, 3usize, 8usize);
    let y = ndarray::Array4::from_shape_fn((b, t, n, 3), |(k, f, i, d)| match d {
        0 => i as f32 * 0.2 + vel * f as f32 + k as f32,
        1 => (i % 3) as f32 * 0.25,
        _ => 0.0,
    });
    let mut z = liquid::io::npy::NpzOut::create(path, false).unwrap();
    z.add_f32("y", &y).unwrap();
    z.add_i32("n", &ndarray::Array2::from_elem((b, t), n as i32))
        .unwrap();
    if with_source {
        z.add_i64(
            "source",
            &ndarray::Array3::from_shape_fn((b, t, n), |(_, _, i)| (i / 2) as i64),
        )
        .unwrap();
    }
    z.finish().unwrap();
}

#[test]
fn table1_on_patch_batches_and_latent_frequency() {
    let d = workdir("em-temporal");
    patch_file(&d.join("gt.npz"), 0.01, false);
    patch_file(&d.join("same.npz"), 0.01, true);
    patch_file(&d.join("fast.npz"), 0.013, true);
    let run = |a: &str| -> serde_json::Value {
        let out = run_tool("eval-metrics", &d, &["temporal", a, "gt.npz", "--json"]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let same = run("same.npz");
    assert_eq!(same["l_ev"].as_f64().unwrap(), 0.0);
    assert!(same["l_s"].as_f64().unwrap() < 1e-12);
    assert!(same["l_m"].as_f64().is_some());
    let fast = run("fast.npz");
    // each point 0.003 per frame faster: L_EV = 0.003² (a mean over the points, as in training)
    assert!(
        (fast["l_ev"].as_f64().unwrap() - 9e-6).abs() < 1e-10,
        "{fast}"
    );
    let lat = ndarray::Array3::from_shape_fn((4, 32, 2), |(_, t, _)| {
        (2.0 * std::f32::consts::PI * 5.0 * t as f32 / 32.0).sin()
    });
    liquid::io::npy::write_npy(
        &d.join("lat.npy"),
        &liquid::io::npy::AnyArray::F32(lat.into_dyn()),
    )
    .unwrap();
    let out = run_tool("eval-metrics", &d, &["latent", "lat.npy", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // appendix C's reading: the series normalised by its largest magnitude, Σ x·f(x) over the
    // unnormalised Fourier magnitudes: a unit sine of 5 cycles in T = 32 frames has magnitude
    // T/2 = 16 at x = 5, so 5 · 16 = 80; per dimension the mean frequency is 5
    assert!(
        (v["latent_frequency"].as_f64().unwrap() - 80.0).abs() < 1e-2,
        "{v}"
    );
    assert!(
        (v["mean_frequency_per_dimension"].as_f64().unwrap() - 5.0).abs() < 1e-3,
        "{v}"
    );
    // two dumps: one row each, and fig. 7b's spectra drawn into one plot
    let slow = ndarray::Array3::from_shape_fn((4, 32, 2), |(_, t, _)| {
        (2.0 * std::f32::consts::PI * 2.0 * t as f32 / 32.0).sin()
    });
    liquid::io::npy::write_npy(
        &d.join("slow.npy"),
        &liquid::io::npy::AnyArray::F32(slow.into_dyn()),
    )
    .unwrap();
    let out = run_tool(
        "eval-metrics",
        &d,
        &[
            "latent", "lat.npy", "slow.npy", "--plot", "fig7.png", "--json",
        ],
    );
    let v = super::ok_json(&out);
    let f: Vec<f64> = (0..2)
        .map(|k| v[k]["mean_frequency_per_dimension"].as_f64().unwrap())
        .collect();
    assert!(
        (f[0] - 5.0).abs() < 1e-3 && (f[1] - 2.0).abs() < 1e-3,
        "{v}"
    );
    assert!(v[1]["dump"].as_str().unwrap().ends_with("slow.npy"));
    let png = std::fs::read(d.join("fig7.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // mismatched batches
    let mut z = liquid::io::npy::NpzOut::create(&d.join("bad.npz"), false).unwrap();
    z.add_f32("y", &ndarray::Array4::<f32>::zeros((1, 3, 8, 3)))
        .unwrap();
    z.add_i32("n", &ndarray::Array2::from_elem((1, 3), 8))
        .unwrap();
    z.finish().unwrap();
    let out = run_tool("eval-metrics", &d, &["temporal", "bad.npz", "gt.npz"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("patches, frames and dimension must agree")
    );
    // a real row's source outside 0..n_max (negative, or 1e9) is refused, naming the file
    // (it was clamped to 0, or sized the mingling's groups: issue 21.4, 21.8)
    for (v, what) in [
        (-3i64, "'source' -3 of patch 1, frame 2"),
        (1_000_000_000, "'source' 1000000000"),
    ] {
        let mut src = ndarray::Array3::from_shape_fn((2, 3, 8), |(_, _, i)| (i / 2) as i64);
        src[[1, 2, 5]] = v;
        let y = ndarray::Array4::<f32>::zeros((2, 3, 8, 3));
        let mut z = liquid::io::npy::NpzOut::create(&d.join("badsrc.npz"), false).unwrap();
        z.add_f32("y", &y).unwrap();
        z.add_i32("n", &ndarray::Array2::from_elem((2, 3), 8))
            .unwrap();
        z.add_i64("source", &src).unwrap();
        z.finish().unwrap();
        let out = run_tool("eval-metrics", &d, &["temporal", "badsrc.npz", "gt.npz"]);
        super::fails_with("eval-metrics", &out, 1, what);
        assert!(String::from_utf8_lossy(&out.stderr).contains("badsrc.npz"));
    }
}

#[test]
fn surface_table2_and_plot() {
    let d = workdir("em-surface");
    for (name, speed) in [("gt", 0.02f32), ("gen", 0.02), ("still", 0.0)] {
        let mut w = SequenceWriter::create(
            &d.join(name),
            Meta::new("test", 2, 0.1, 0.1, vec![-1.0; 2], vec![5.0; 2]),
            false,
        )
        .unwrap();
        for t in 0..5 {
            let pts: Vec<[f32; 2]> = (0..10)
                .flat_map(|i| {
                    let x = i as f32 * 0.1 + speed * t as f32;
                    if name == "gt" {
                        vec![[x, 0.0]]
                    } else {
                        vec![[x, 0.01], [x, -0.01]]
                    }
                })
                .collect();
            w.write(t, &Particles::at_rest(pts)).unwrap();
        }
    }
    let out = run_tool("eval-metrics", &d, &["surface", "gen", "gt", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["velocity_error"].as_f64().unwrap() < 1e-6, "{v}");
    let out = run_tool("eval-metrics", &d, &["surface", "still", "gt", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["velocity_error"].as_f64().unwrap() > 1e-3, "{v}");
    // a plot of per-frame curves: a real PNG
    let out = run_tool(
        "eval-metrics",
        &d,
        &["points", "gen", "still", "--plot", "curves.png"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let png = std::fs::read(d.join("curves.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 5000);
}

#[test]
fn sdf_grids_of_different_placement_are_refused() {
    let d = workdir("em-sdf");
    let a =
        liquid::Grid::<2>::from_fn([5, 5], [0.0; 2], [0.1; 2], |p| (p[0] - 0.2) as f32).unwrap();
    let b =
        liquid::Grid::<2>::from_fn([5, 6], [0.0; 2], [0.1; 2], |p| (p[0] - 0.2) as f32).unwrap();
    liquid::io::grid::write_grid(&d.join("a.npz"), &a, None).unwrap();
    liquid::io::grid::write_grid(&d.join("b.npz"), &b, None).unwrap();
    let out = run_tool("eval-metrics", &d, &["sdf", "a.npz", "b.npz"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("a.npz and b.npz are not scalar grids of the same placement"));
    let out = run_tool(
        "eval-metrics",
        &d,
        &["sdf", "a.npz", "a.npz", "--baseline", "b.npz", "--json"],
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("b.npz and a.npz are not scalar grids"));
    let out = run_tool("eval-metrics", &d, &["sdf", "a.npz", "a.npz", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (v["l2"].as_f64(), v["iou"].as_f64()),
        (Some(0.0), Some(1.0))
    );
}
