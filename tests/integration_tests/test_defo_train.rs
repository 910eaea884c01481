//! defo-train through the binaries: a synthetic 2D sweep whose answer is known, end to end.
use super::{run_tool, workdir};
use liquid::io::grid::{read_grid, write_grid};
use liquid::metrics::sdf_l2;
use liquid::Grid;
use std::path::Path;

/// A drop at x = 0.3 + 0.4·α1² (β ≠ α: the parameter network has something to learn) of radius
/// 0.1 + 0.08·α2 over a basin with a bump of height ∝ α1·α2·(1 − α1)·(1 − α2) (zero at every
/// corner: no weighting of the corner deformations makes it, the deformation network can).
fn sample(a: [f64; 2]) -> Grid<2> {
    let n = 48;
    let h = 1.0 / (n - 1) as f64;
    Grid::from_fn([n, n], [0.0; 2], [h; 2], |p| {
        let cx = 0.3 + 0.4 * a[0] * a[0];
        let r = 0.1 + 0.08 * a[1];
        let bump = 0.12 * 16.0 * a[0] * a[1] * (1.0 - a[0]) * (1.0 - a[1]);
        let drop = ((p[0] - cx).powi(2) + (p[1] - 0.6).powi(2)).sqrt() - r;
        let basin = p[1] - (0.2 + bump * (-((p[0] - 0.5) / 0.12).powi(2)).exp());
        drop.min(basin) as f32
    })
    .unwrap()
}

fn write_sweep(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let mut k = 0;
    for i in 0..6 {
        for j in 0..6 {
            let a = [i as f64 / 5.0, j as f64 / 5.0];
            write_grid(&dir.join(format!("sdf_{k:03}.npz")), &sample(a), Some(&a)).unwrap();
            k += 1;
        }
    }
}

/// The synthetic sweep in `d/sdfs`, its end-point deformations in `d/defos` and their aligned
/// form in `d/aligned`.
pub(super) fn write_aligned_sweep(d: &Path) {
    write_sweep(&d.join("sdfs"));
    ok(&run_tool(
        "optical-flow-defo",
        d,
        &[
            "endpoints",
            "--corners-from",
            "sdfs",
            "-o",
            "defos",
            "--res",
            "24",
            "-q",
        ],
    ));
    ok(&run_tool(
        "optical-flow-defo",
        d,
        &["align", "defos", "-o", "aligned", "-q"],
    ));
}

/// `defo-train fit` on [`write_aligned_sweep`]'s sweep into `model` with the given steps.
pub(super) fn fit_args<'a>(
    model: &'a str,
    steps_param: &'a str,
    steps_defo: &'a str,
) -> Vec<&'a str> {
    vec![
        "fit",
        "sdfs",
        "--psi0",
        "sdfs/sdf_000.npz",
        "--aligned",
        "aligned",
        "-o",
        model,
        "--steps-param",
        steps_param,
        "--steps-defo",
        steps_defo,
    ]
}

fn ok(out: &std::process::Output) -> serde_json::Value {
    super::ok_json(out)
}

fn fails(out: &std::process::Output, code: i32, what: &str) {
    super::fails_with("defo-train", out, code, what)
}

#[test]
fn synthetic_sweep_fit_generate_eval() {
    let d = workdir("dt-chain");
    write_aligned_sweep(&d);
    let mut fit = fit_args("model", "400", "300");
    fit.extend(["--json", "-q"]);
    let s = ok(&run_tool("defo-train", &d, &fit));
    assert_eq!(
        (s["train"].as_u64(), s["validation"].as_u64()),
        (Some(32), Some(4))
    );
    // the four corners of the parameter square always train (the end-point deformations were
    // computed from them)
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("model/model.json")).unwrap())
            .unwrap();
    for c in ["sdf_000.npz", "sdf_005.npz", "sdf_030.npz", "sdf_035.npz"] {
        assert!(
            json["train"].as_array().unwrap().iter().any(|n| n == c),
            "{c} is not in the training set"
        );
    }
    for f in [
        "model.safetensors",
        "model.json",
        "psi0.npz",
        "ustar_1.npz",
        "ustar_2.npz",
    ] {
        assert!(d.join("model").join(f).is_file(), "{f}");
    }
    let (r, p, full) = eval_fractions(&d);
    assert_eq!(r["samples"], 4, "the 4 held-out samples");
    assert!(p < 0.5, "parameter network at {p} of the undeformed loss");
    assert!(full < p, "full {full} vs parameter network {p}");
    assert!(r["interpolation_fraction"].as_f64().unwrap() > full);
    assert!(r["fitted_beta"].is_null(), "no β fit unless asked");
    // β fitted per sample from the network's: lower than the network's loss, not below zero
    let r = ok(&run_tool(
        "defo-train",
        &d,
        &[
            "eval",
            "--model",
            "model",
            "sdfs",
            "--fit-beta",
            "20",
            "--json",
        ],
    ));
    let fitted = r["fitted_beta_fraction"].as_f64().unwrap();
    assert!(
        fitted > 0.0 && fitted < p,
        "fitted β {fitted} vs the network's {p}"
    );

    // a generated SDF for a training α matches that sample better than ψ0 does
    let a = "0.6,0.4";
    ok(&run_tool(
        "defo-train",
        &d,
        &[
            "generate", "--model", "model", "--alpha", a, "-o", "gen.npz", "--vtk",
        ],
    ));
    let g = read_grid(&d.join("gen.npz")).unwrap();
    assert_eq!(g.alpha, Some(vec![0.6, 0.4]));
    let g = g.grid.as_dim::<2>().unwrap().clone();
    let truth = sample([0.6, 0.4]);
    let w = Some(0.06);
    assert!(sdf_l2(&g, &truth, w) < 0.5 * sdf_l2(&sample([0.0, 0.0]), &truth, w));
    assert!(d.join("gen.vti").is_file());

    // the batch form: one model generating one SDF after the other (its buffers reused)
    // gives each α what it gives alone
    std::fs::write(d.join("alphas.txt"), "0.1, 0.9\n# comment\n0.6 0.4\n").unwrap();
    ok(&run_tool(
        "defo-train",
        &d,
        &[
            "generate",
            "--model",
            "model",
            "--alphas",
            "alphas.txt",
            "-o",
            "gen",
        ],
    ));
    let second = read_grid(&d.join("gen/sdf_00001.npz")).unwrap();
    assert_eq!(second.alpha, Some(vec![0.6, 0.4]));
    assert_eq!(second.grid.as_dim::<2>().unwrap().data(), g.data());

    // resume continues the steps
    let mut more = fit.to_vec();
    more[9] = "450";
    more.push("--resume");
    let s = ok(&run_tool("defo-train", &d, &more));
    assert_eq!(s["steps_param"], 450);

    // bad input
    let o = |args: &[&str]| run_tool("defo-train", &d, args);
    fails(
        &o(&[
            "generate", "--model", "model", "--alpha", "0.5,1.5", "-o", "x.npz",
        ]),
        2,
        "outside [0, 1]",
    );
    fails(
        &o(&[
            "generate", "--model", "model", "--alpha", "0.5", "-o", "x.npz",
        ]),
        2,
        "1 entries",
    );
    // the batch form checks every α before it makes its directory
    std::fs::write(d.join("bad_alphas.txt"), "0.1, 0.9\n0.5\n").unwrap();
    fails(
        &o(&[
            "generate",
            "--model",
            "model",
            "--alphas",
            "bad_alphas.txt",
            "-o",
            "gen_bad",
        ]),
        2,
        "1 entries",
    );
    assert!(
        !d.join("gen_bad").exists(),
        "no output directory on bad input"
    );
    std::fs::create_dir_all(d.join("odd")).unwrap();
    let small = Grid::<2>::zeros([10, 10], [0.0; 2], [0.1; 2], 1).unwrap();
    write_grid(&d.join("odd/a.npz"), &small, Some(&[0.5, 0.5])).unwrap();
    fails(
        &o(&["eval", "--model", "model", "odd"]),
        1,
        "does not match",
    );
    let json = std::fs::read_to_string(d.join("model/model.json")).unwrap();
    std::fs::create_dir_all(d.join("m3")).unwrap();
    for f in [
        "model.safetensors",
        "psi0.npz",
        "ustar_1.npz",
        "ustar_2.npz",
    ] {
        std::fs::copy(d.join("model").join(f), d.join("m3").join(f)).unwrap();
    }
    std::fs::write(
        d.join("m3/model.json"),
        json.replacen("\"dim\": 2", "\"dim\": 3", 1),
    )
    .unwrap();
    fails(
        &o(&[
            "generate", "--model", "m3", "--alpha", "0.5,0.5", "-o", "x.npz",
        ]),
        1,
        "model.json is 3D",
    );
    assert!(!d.join("x.npz").exists());
}

/// `--refinement smooth` end to end: model.json keeps the mode, the full method beats the
/// parameter network, generation reads w as the model says (the same weights read as constant
/// give another surface), and resuming with the other mode is an error.
#[test]
fn smooth_refinement_trains_generates_and_is_kept_by_the_model() {
    let d = workdir("dt-smooth");
    write_aligned_sweep(&d);
    let fit = |extra: &[&str]| {
        let mut a = fit_args("model", "300", "200");
        a.extend(["--json", "-q"]);
        a.extend_from_slice(extra);
        run_tool("defo-train", &d, &a)
    };
    // smooth is the default for a new model (issue 42: constant's plateaus were what users saw)
    ok(&fit(&[]));
    let path = d.join("model/model.json");
    let json = std::fs::read_to_string(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["refinement"], "smooth");
    let (_, p, full) = eval_fractions(&d);
    assert!(full < p, "full {full} vs parameter network {p}");
    let gen = |o: &str| {
        ok(&run_tool(
            "defo-train",
            &d,
            &[
                "generate", "--model", "model", "--alpha", "0.6,0.4", "-o", o,
            ],
        ));
        read_grid(&d.join(o))
            .unwrap()
            .grid
            .as_dim::<2>()
            .unwrap()
            .clone()
    };
    let smooth = gen("smooth.npz");
    std::fs::write(
        &path,
        json.replacen(
            "\"refinement\": \"smooth\"",
            "\"refinement\": \"constant\"",
            1,
        ),
    )
    .unwrap();
    let constant = gen("constant.npz");
    let differ = smooth
        .data()
        .iter()
        .zip(constant.data())
        .filter(|(a, b)| (*a - *b).abs() > 1e-4)
        .count();
    assert!(differ > 10, "{differ} nodes differ");
    std::fs::write(&path, &json).unwrap();
    let mut more = vec!["--resume", "--refinement", "constant"];
    fails(&fit(&more), 2, "trained with --refinement smooth");
    more.truncate(1);
    ok(&fit(&more));
}

/// A training whose loss turns non-finite stops with an error and writes no model with nulls
/// (it used to exit 0 with a model.json that could not be loaded); non-finite settings are
/// usage errors.
#[test]
fn a_diverging_training_stops_with_an_error() {
    let d = workdir("dt-diverge");
    write_aligned_sweep(&d);
    let fit = |extra: &[&str]| {
        let mut a = fit_args("model", "40", "20");
        a.push("-q");
        a.extend_from_slice(extra);
        run_tool("defo-train", &d, &a)
    };
    fails(&fit(&["--lr", "1e6"]), 1, "training diverged at step");
    assert!(!d.join("model/model.json").exists());
    fails(&fit(&["--gamma1", "nan"]), 2, "--gamma1 a finite number");
    fails(&fit(&["--lr", "inf"]), 2, "--lr a positive number");
    // --defo-res below 4 was silently raised to 4
    fails(
        &fit(&["--defo-res", "0"]),
        2,
        "--defo-res must be at least 4",
    );
    // a 3D ψ0 with this 2D aligned set: the mismatch, not ustar_1.npz, is named (issue 21.9)
    let g = Grid::from_fn([6, 6, 6], [0.0; 3], [0.2; 3], |p| p[0] as f32).unwrap();
    write_grid(&d.join("psi3.npz"), &g, None).unwrap();
    let out = run_tool(
        "defo-train",
        &d,
        &[
            "fit",
            "sdfs",
            "--psi0",
            "psi3.npz",
            "--aligned",
            "aligned",
            "-o",
            "m3",
            "-q",
        ],
    );
    fails(
        &out,
        2,
        "aligned: the aligned deformations are 2D, but --psi0 psi3.npz is 3D",
    );
}

/// `defo-train eval --model model sdfs --json` in `d`: the report and its parameter-network and
/// full-method fractions of the undeformed loss.
fn eval_fractions(d: &std::path::Path) -> (serde_json::Value, f64, f64) {
    let r = ok(&run_tool(
        "defo-train",
        d,
        &["eval", "--model", "model", "sdfs", "--json"],
    ));
    let (p, full) = (
        r["parameter_network_fraction"].as_f64().unwrap(),
        r["full_fraction"].as_f64().unwrap(),
    );
    (r, p, full)
}
