//! docs/GUARANTEES.md, through the binaries: no tool writes over, into or around its own input
//! (a usage error before anything is read or written), and file outputs leave no temporary
//! file behind when the target is in the way.
use super::{fails_with, run_tool, snapshot, workdir};

#[test]
fn an_output_that_is_inside_or_around_an_input_is_a_usage_error() {
    let d = workdir("guard-overlap");
    // the inputs need not be valid: the check comes before anything is read
    for f in [
        "f.npz",
        "a.npz",
        "b.npz",
        "psi0.npz",
        "pairs.npz",
        "alphas.txt",
        "seq/frame_00000.npz",
        "seq/meta.json",
        "set/deformations.json",
        "set/u_1.npz",
        "model/model.json",
        "model/psi0.npz",
        "data/run_00000/sdf_00010.npz",
        "aligned/deformations.json",
        "scene/scene.json",
    ] {
        let p = d.join(f);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, format!("input {f}")).unwrap();
    }
    std::fs::create_dir_all(d.join("runs/run_00001")).unwrap();
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/testdata/demo_drop2d_sweep.json"
        ),
        d.join("runs/run_00001/sweep.json"),
    )
    .unwrap();
    let before = snapshot(&d);
    // (tool, arguments split at spaces, what the message names)
    let cases: &[(&str, &str, &str)] = &[
        (
            "sph-sim",
            "--scene-file scene/scene.json -o scene",
            "contains",
        ),
        (
            "sph-sim",
            "sweep runs/run_00001/sweep.json -o runs",
            "contains",
        ),
        (
            "sph-sim",
            "sweep runs/run_00001/sweep.json --index 1 -o runs",
            "contains",
        ),
        ("sdf-from-particles", "f.npz -o f.npz", "is the input"),
        (
            "sdf-from-particles",
            "f.npz -o ./x/../f.npz",
            "is the input",
        ),
        (
            "sdf-from-particles",
            "f.npz -o g.npz --mesh f.npz",
            "--mesh",
        ),
        (
            "sdf-from-particles",
            "seq -o seq/frame_00000.npz",
            "lies inside",
        ),
        ("sdf-from-particles", "seq -o .", "contains"),
        (
            "optical-flow-defo",
            "flow a.npz b.npz -o a.npz",
            "is the input",
        ),
        (
            "optical-flow-defo",
            "flow a.npz b.npz -o b.npz",
            "is the input",
        ),
        (
            "optical-flow-defo",
            "endpoints --psi0 psi0.npz --targets a.npz -o .",
            "contains",
        ),
        (
            "optical-flow-defo",
            "endpoints --corners-from data -o data/defos",
            "lies inside",
        ),
        ("optical-flow-defo", "align set -o set", "is the input"),
        (
            "optical-flow-defo",
            "apply psi0.npz --aligned set --beta 1 -o psi0.npz",
            "is the input",
        ),
        (
            "optical-flow-defo",
            "apply psi0.npz --aligned set --beta 1 -o out.npz --save-vfin set/u_1.npz",
            "--save-vfin",
        ),
        (
            "defo-train",
            "generate --model model --alpha 0.5 -o model/psi0.npz",
            "lies inside",
        ),
        (
            "defo-train",
            "generate --model model --alphas alphas.txt -o model",
            "is the input",
        ),
        (
            "defo-train",
            "fit data --psi0 psi0.npz --aligned aligned -o data/model",
            "lies inside",
        ),
        (
            "defo-train",
            "fit data --psi0 psi0.npz --aligned aligned -o aligned",
            "is the input",
        ),
        (
            "pc-patch",
            "pairs seq -o seq/frame_00000.npz",
            "lies inside",
        ),
        ("pc-patch", "decompose seq -o seq", "is the input"),
        (
            "pc-upsample",
            "run --model model seq -o seq",
            "is the input",
        ),
        (
            "pc-upsample",
            "run --model model seq -o model",
            "is the input",
        ),
        (
            "pc-upsample",
            "eval --model model pairs.npz --save pairs.npz",
            "is the input",
        ),
        (
            "pc-upsample",
            "eval --model model pairs.npz --plot model/curves.png",
            "lies inside",
        ),
        ("pc-upsample", "fit pairs.npz -o pairs.npz", "is the input"),
        (
            "eval-metrics",
            "--csv a.npz points a.npz b.npz",
            "is the input",
        ),
        ("eval-metrics", "--plot seq/plot.png sim seq", "lies inside"),
    ];
    for (tool, args, what) in cases {
        let args: Vec<&str> = args.split_whitespace().collect();
        let out = run_tool(tool, &d, &args);
        fails_with(tool, &out, 2, what);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("the output ("), "{tool} {args:?}: {err}");
        assert_eq!(snapshot(&d), before, "{tool} {args:?} changed its inputs");
    }
    // beside an input is fine: the check is not a blanket refusal
    let out = run_tool("sdf-from-particles", &d, &["f.npz", "-o", "g.npz"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("f.npz"), "{err}");
    assert!(!d.join("g.npz").exists());
}

#[test]
fn a_directory_in_the_way_of_a_file_output_leaves_no_temporary_file() {
    let d = workdir("guard-tmp");
    let p: Vec<[f32; 3]> = (0..216)
        .map(|i| [(i % 6) as f32, ((i / 6) % 6) as f32, (i / 36) as f32])
        .map(|c| [0.3 + 0.04 * c[0], 0.3 + 0.04 * c[1], 0.3 + 0.04 * c[2]])
        .collect();
    liquid::io::frame::write_frame(&d.join("f.npz"), &liquid::Particles::<3>::at_rest(p)).unwrap();
    std::fs::create_dir_all(d.join("out.npz")).unwrap();
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &["f.npz", "-o", "out.npz", "--res", "16", "--spacing", "0.04"],
    );
    fails_with("sdf-from-particles", &out, 1, "out.npz: is a directory");
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    assert_eq!(std::fs::read_dir(d.join("out.npz")).unwrap().count(), 0);
}

/// Both trainings give the same weights, byte for byte, on every run with the same inputs,
/// seed and `--threads` (issue 21.10: `defo-train fit --threads 2` differed on every run —
/// rayon's fold/reduce trees change with work stealing; every reduction is now over fixed
/// parts in a fixed order, `liquid::par`).
#[test]
fn trainings_are_byte_identical_for_equal_inputs_seed_and_threads() {
    let d = workdir("guard-determinism");
    super::test_defo_train::write_aligned_sweep(&d);
    let weights = |tool: &str, args: &[&str], model: &str| {
        let out = run_tool(tool, &d, args);
        assert!(
            out.status.success(),
            "{tool}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::read(d.join(model).join("model.safetensors")).unwrap()
    };
    for threads in ["1", "2", "3"] {
        let fit = |model: &str| {
            let mut a = super::test_defo_train::fit_args(model, "30", "30");
            a.extend(["--threads", threads, "-q"]);
            weights("defo-train", &a, model)
        };
        let a = fit("m_a");
        for run in 0..2 {
            assert!(
                a == fit("m_b"),
                "defo-train fit --threads {threads}, run {run}"
            );
        }
    }
    write_ball_pairs(&d);
    for threads in ["1", "2", "3"] {
        let fit = |model: &str| {
            weights(
                "pc-upsample",
                &[
                    "fit",
                    "pairs.npz",
                    "-o",
                    model,
                    "--epochs",
                    "1",
                    "--batch",
                    "4",
                    "--width-scale",
                    "0.125",
                    "--threads",
                    threads,
                    "-q",
                ],
                model,
            )
        };
        let a = fit("p_a");
        assert!(a == fit("p_b"), "pc-upsample fit --threads {threads}");
    }
}

/// Sizes taken from a model.json or a flag are checked before anything is allocated from them
/// (issue 21.4): a width of 10^13 in a model was an allocation abort, `--factor 1000000` a
/// training that never started.
#[test]
fn sizes_from_models_and_flags_are_checked_before_allocating() {
    let d = workdir("guard-sizes");
    super::test_defo_train::write_aligned_sweep(&d);
    let ok = |tool: &str, args: &[&str]| {
        let out = run_tool(tool, &d, args);
        assert!(
            out.status.success(),
            "{tool}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let mut a = super::test_defo_train::fit_args("dm", "5", "5");
    a.push("-q");
    ok("defo-train", &a);
    write_ball_pairs(&d);
    ok(
        "pc-upsample",
        &[
            "fit",
            "pairs.npz",
            "-o",
            "pm",
            "--epochs",
            "1",
            "--width-scale",
            "0.125",
            "-q",
        ],
    );
    let edit = |model: &str, f: &dyn Fn(&mut serde_json::Value)| {
        let p = d.join(model).join("model.json");
        let mut j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut j);
        std::fs::write(&p, serde_json::to_string(&j).unwrap()).unwrap();
    };
    let huge = serde_json::json!(10_000_000_000_000u64);
    edit("pm", &|j| j["net"]["levels"][0]["widths"][1] = huge.clone());
    let out = run_tool("pc-upsample", &d, &["eval", "--model", "pm", "pairs.npz"]);
    fails_with(
        "pc-upsample",
        &out,
        1,
        "pm/model.json: its network has at least 1.300e14 weights, but pm/model.safetensors holds at most 20447",
    );
    edit("dm", &|j| j["net"]["hidden_param"] = huge.clone());
    let out = run_tool(
        "defo-train",
        &d,
        &[
            "generate", "--model", "dm", "--alpha", "0.5,0.5", "-o", "g.npz",
        ],
    );
    fails_with(
        "defo-train",
        &out,
        1,
        "dm/model.json: its network has at least",
    );
    edit("dm", &|j| {
        j["net"]["hidden_param"] = serde_json::json!(8);
        j["net"]["base"] = serde_json::json!([u64::MAX, 3]);
    });
    let out = run_tool(
        "defo-train",
        &d,
        &[
            "generate", "--model", "dm", "--alpha", "0.5,0.5", "-o", "g.npz",
        ],
    );
    fails_with(
        "defo-train",
        &out,
        1,
        "dm/model.json: net: the refinement field would have",
    );
    assert!(!d.join("g.npz").exists());
    let out = run_tool(
        "pc-upsample",
        &d,
        &[
            "fit",
            "pairs.npz",
            "-o",
            "pf",
            "--factor",
            "1000000",
            "--epochs",
            "1",
            "-q",
        ],
    );
    fails_with(
        "pc-upsample",
        &out,
        2,
        "at r = 1000000 (--batch, --factor) needs at least",
    );
    assert!(!d.join("pf").exists());
}

/// A directory given where a file is expected is an error saying so (reading it gave "No such
/// device", the memory map's error).
#[test]
fn a_directory_where_a_file_is_expected_is_named_as_such() {
    let d = workdir("guard-dir");
    std::fs::create_dir_all(d.join("runs")).unwrap();
    for (tool, args) in [
        ("eval-metrics", &["temporal", "runs", "runs"][..]),
        ("sph-sim", &["--scene-file", "runs", "-o", "out"][..]),
        (
            "defo-train",
            &["generate", "--model", "m", "--alphas", "runs", "-o", "g"][..],
        ),
    ] {
        let out = run_tool(tool, &d, args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("runs: is a directory, not a file"),
            "{tool}: {err}"
        );
    }
}

/// pc-patch pairs of a moving ball (4 frames, spacing 0.02) in
/// `d/pairs.npz` (r = 8), for pc-upsample trainings.
fn write_ball_pairs(d: &std::path::Path) {
    super::test_pc_patch::write_moving_ball(&d.join("hi"), 4, 0.02, 0.02);
    let args = "pairs hi --factor 8 --k-max 96 --n-max 768 -o pairs.npz -q";
    let out = run_tool("pc-patch", d, &args.split(' ').collect::<Vec<_>>());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
