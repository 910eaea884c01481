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
