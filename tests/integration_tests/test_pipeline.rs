//! Both method chains end to end through the binaries, on inputs small enough for seconds:
//! paper A (sweep → SDFs → end-point deformations → alignment → networks → the fig. 4 table) and
//! paper B (a 3D run → training pairs → upsampler → Table 1 → an upsampled sequence → metrics).
use super::{numbers, ok_json, run_tool, workdir};
use std::path::Path;

fn ok(d: &Path, tool: &str, args: &[&str]) -> String {
    let out = run_tool(tool, d, args);
    assert!(
        out.status.success(),
        "{tool} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn paper_a_chain_ends_in_the_ablation_table() {
    let d = workdir("pipeline-a");
    std::fs::write(
        d.join("sweep.json"),
        r#"{"scene": "drop-2d", "spacing": 0.03, "duration": 0.3, "fps": 20,
            "params": [{"name": "drop_x", "steps": 3}, {"name": "drop_size", "steps": 2}]}"#,
    )
    .unwrap();
    for i in 0..6 {
        let i = i.to_string();
        ok(
            &d,
            "sph-sim",
            &[
                "sweep",
                "sweep.json",
                "--index",
                &i,
                "-o",
                "runs",
                "--quiet",
            ],
        );
    }
    ok(
        &d,
        "sdf-from-particles",
        &[
            "runs", "--frames", "5:6", "--res", "32", "-o", "sdfs", "--quiet",
        ],
    );
    ok(
        &d,
        "optical-flow-defo",
        &[
            "endpoints",
            "--corners-from",
            "sdfs",
            "--res",
            "17",
            "-o",
            "defos",
            "--quiet",
        ],
    );
    ok(
        &d,
        "optical-flow-defo",
        &["align", "defos", "-o", "aligned", "--quiet"],
    );
    ok(
        &d,
        "defo-train",
        &[
            "fit",
            "sdfs",
            "--psi0",
            "sdfs/run_00000/sdf_00005.npz",
            "--aligned",
            "aligned",
            "-o",
            "model",
            "--steps-param",
            "20",
            "--steps-defo",
            "10",
            "--val-fraction",
            "0.5",
            "--quiet",
        ],
    );
    // the sweep's parameters travel with the grids into the model: names and physical ranges
    // of the drop-2d preset (drop_x 0.3..0.7 m, drop_size 0.05..0.12 m)
    let model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("model/model.json")).unwrap())
            .unwrap();
    let p = &model["parameters"]["params"];
    assert_eq!(
        (p[0]["name"].as_str(), p[1]["name"].as_str()),
        (Some("drop_x"), Some("drop_size"))
    );
    let near = |v: &serde_json::Value, x: f64| (v.as_f64().unwrap() - x).abs() < 1e-9;
    assert!(near(&p[0]["at_0"], 0.3) && near(&p[0]["at_1"], 0.7), "{p}");
    assert!(
        near(&p[1]["at_0"], 0.05) && near(&p[1]["at_1"], 0.12),
        "{p}"
    );
    assert_eq!(
        model["parameters"]["domain_max"],
        serde_json::json!([1.0, 1.0])
    );
    let table = ok(&d, "defo-train", &["eval", "--model", "model", "sdfs"]);
    assert!(
        table.contains("parameter network") && table.contains("PCA"),
        "{table}"
    );
    let n = numbers(&table);
    assert!(n.len() >= 10 && n.iter().all(|v| v.is_finite()), "{table}");
    ok(
        &d,
        "defo-train",
        &[
            "generate", "--model", "model", "--alpha", "0.5,0.5", "-o", "gen.npz", "--vtk",
            "--quiet",
        ],
    );
    assert!(d.join("gen.npz").is_file() && d.join("gen.vti").is_file());
}

#[test]
fn paper_b_chain_ends_in_table_1_and_an_upsampled_run() {
    let d = workdir("pipeline-b");
    ok(
        &d,
        "sph-sim",
        &[
            "--scene",
            "dam-break-3d",
            "--spacing",
            "0.0095",
            "--duration",
            "0.1",
            "--fps",
            "50",
            "-o",
            "hi",
            "--quiet",
        ],
    );
    ok(
        &d,
        "pc-patch",
        &[
            "pairs",
            "hi",
            "--factor",
            "8",
            "--k-max",
            "64",
            "--n-max",
            "512",
            "--patches-per-frame",
            "4",
            "-o",
            "pairs.npz",
            "--quiet",
        ],
    );
    ok(
        &d,
        "pc-upsample",
        &[
            "fit",
            "pairs.npz",
            "-o",
            "model",
            "--epochs",
            "1",
            "--width-scale",
            "0.125",
            "--quiet",
        ],
    );
    let table = ok(
        &d,
        "pc-upsample",
        &["eval", "--model", "model", "pairs.npz"],
    );
    let row = table
        .lines()
        .find(|l| l.starts_with("| full"))
        .expect("a Table 1 row");
    let n = numbers(row);
    assert_eq!(n.len(), 7, "{table}");
    assert!(n.iter().all(|v| v.is_finite() && *v >= 0.0), "{table}");
    let s = ok_json(&run_tool(
        "pc-upsample",
        &d,
        &[
            "run", "--model", "model", "hi", "-o", "up", "--vtk", "--json", "--quiet",
        ],
    ));
    assert_eq!(
        s["output_points"].as_u64().unwrap(),
        8 * s["input_points"].as_u64().unwrap()
    );
    assert!(d.join("up/frames.pvd").is_file());
    let m = ok_json(&run_tool(
        "eval-metrics",
        &d,
        &[
            "points",
            "up/frame_00002.npz",
            "hi/frame_00002.npz",
            "--json",
        ],
    ));
    assert!(m["emd"].as_f64().is_some_and(|v| v.is_finite()), "{m}");
}
