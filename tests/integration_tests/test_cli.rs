//! Every binary answers --help and --version truthfully and refuses work it cannot do yet.
use super::{fails_with, run_tool, workdir};

const TOOLS: [&str; 7] = [
    "sph-sim",
    "sdf-from-particles",
    "optical-flow-defo",
    "defo-train",
    "pc-patch",
    "pc-upsample",
    "eval-metrics",
];

/// Otherwise valid arguments per tool, for checking a bad common flag.
fn valid_args(tool: &str) -> &'static [&'static str] {
    match tool {
        "sph-sim" => &["--scene", "drop-2d", "-o", "out"],
        "sdf-from-particles" => &["in.npz", "-o", "out.npz"],
        "eval-metrics" => &["points", "a.npz", "b.npz"],
        "optical-flow-defo" => &["flow", "a.npz", "b.npz", "-o", "u.npz"],
        "pc-patch" => &["decompose", "seq", "-o", "patches"],
        "defo-train" => &["eval", "--model", "m", "test"],
        "pc-upsample" => &["eval", "--model", "m", "test.npz"],
        _ => &[],
    }
}

#[test]
fn help_and_version() {
    let d = workdir("help");
    for tool in TOOLS {
        let out = run_tool(tool, &d, &["--help"]);
        assert!(out.status.success(), "{tool} --help failed");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("Example"),
            "{tool} --help has no example:\n{text}"
        );
        assert!(text.contains("--threads") && text.contains("--seed") && text.contains("--quiet"));
        let out = run_tool(tool, &d, &["--version"]);
        assert!(out.status.success());
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            format!("{tool} {}", env!("CARGO_PKG_VERSION"))
        );
    }
}

#[test]
fn usage_errors_exit_2() {
    let d = workdir("usage");
    for tool in TOOLS {
        let out = run_tool(tool, &d, &["--no-such-flag"]);
        assert_eq!(out.status.code(), Some(2), "{tool}");
        let args: Vec<&str> = valid_args(tool)
            .iter()
            .copied()
            .chain(["--threads", "0"])
            .collect();
        let out = run_tool(tool, &d, &args);
        assert_eq!(out.status.code(), Some(2), "{tool} --threads 0");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--threads must be at least 1"),
            "{tool}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// The subcommands a tool's help lists under "Commands:" (help excluded).
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|c| c != "help")
        .collect()
}

/// Every argument and option of every tool and subcommand has a description, and no example
/// line is wrapped (each starts with a tool's name or is a comment).
#[test]
fn every_argument_is_described_and_examples_are_not_wrapped() {
    let d = workdir("help-text");
    let mut bad = Vec::new();
    for tool in TOOLS {
        let top = String::from_utf8_lossy(&run_tool(tool, &d, &["--help"]).stdout).to_string();
        let examples = top
            .lines()
            .skip_while(|l| !l.starts_with("Examples:"))
            .skip(1);
        for l in examples.filter(|l| !l.trim().is_empty()) {
            let first = l.split_whitespace().next().unwrap_or("");
            if !(TOOLS.contains(&first) || first == "#") {
                bad.push(format!("{tool}: wrapped example line '{l}'"));
            }
        }
        let mut cmds = vec![vec![]];
        cmds.extend(subcommands(&top).into_iter().map(|c| vec![c]));
        for cmd in cmds {
            let mut args: Vec<&str> = cmd.iter().map(|s| s.as_str()).collect();
            args.push("-h");
            let out = run_tool(tool, &d, &args);
            assert!(out.status.success(), "{tool} {args:?}");
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            let mut section = false;
            for l in text.lines() {
                if l == "Arguments:" || l == "Options:" {
                    section = true;
                    continue;
                }
                if !l.starts_with(' ') {
                    section = false;
                }
                let t = l.trim_start();
                if section
                    && l.starts_with("  ")
                    && !l.starts_with("   ")
                    && (t.starts_with('-') || t.starts_with('<') || t.starts_with('['))
                {
                    let described = t.split("  ").filter(|s| !s.trim().is_empty()).count() > 1;
                    if !described {
                        bad.push(format!(
                            "{tool} {}: '{}' has no description",
                            cmd.join(" "),
                            t.trim()
                        ));
                    }
                }
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// `-` is standard input for a one-file input (its type told by its bytes) and standard output
/// for a one-file output: the same bytes as through files; `--csv -` prints only the CSV; side
/// outputs of `-o -` and bytes that are no frame are clear errors that write nothing.
#[test]
fn dash_is_standard_input_and_output() {
    use super::run_tool_with_stdin;
    let d = workdir("stdio");
    let ok = |o: &std::process::Output| {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    ok(&run_tool(
        "sph-sim",
        &d,
        &[
            "--scene",
            "dam-break-3d",
            "--spacing",
            "0.0115",
            "--duration",
            "0.04",
            "--fps",
            "50",
            "-o",
            "lo",
            "-q",
        ],
    ));
    let frame = std::fs::read(d.join("lo/frame_00002.npz")).unwrap();
    ok(&run_tool(
        "sdf-from-particles",
        &d,
        &["lo/frame_00002.npz", "-o", "file.npz", "--res", "24", "-q"],
    ));
    let file = std::fs::read(d.join("file.npz")).unwrap();
    // frame file -> stdout, stdin -> file, stdin -> stdout: the same grid bytes
    let o = run_tool(
        "sdf-from-particles",
        &d,
        &["lo/frame_00002.npz", "-o", "-", "--res", "24", "-q"],
    );
    ok(&o);
    assert_eq!(o.stdout, file);
    let o = run_tool_with_stdin(
        "sdf-from-particles",
        &d,
        &["-", "-o", "in.npz", "--res", "24", "-q"],
        &frame,
    );
    ok(&o);
    assert_eq!(std::fs::read(d.join("in.npz")).unwrap(), file);
    let o = run_tool_with_stdin(
        "sdf-from-particles",
        &d,
        &["-", "-o", "-", "--res", "24", "-q"],
        &frame,
    );
    ok(&o);
    assert_eq!(o.stdout, file);
    // a pipe of two tools: the flow of the piped grid onto itself is zero
    let o = run_tool_with_stdin(
        "optical-flow-defo",
        &d,
        &["flow", "-", "file.npz", "-o", "u.npz", "--json", "-q"],
        &file,
    );
    let s = super::ok_json(&o);
    assert_eq!(s["loss_before"].as_f64(), Some(0.0), "{s}");
    // --csv -: the CSV alone on stdout
    let o = run_tool_with_stdin(
        "eval-metrics",
        &d,
        &["points", "lo/frame_00001.npz", "-", "--csv", "-"],
        &frame,
    );
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        text.starts_with("n_a,n_b,emd,") && text.lines().count() == 2,
        "{text}"
    );
    // side outputs of -o -: a usage error before anything is written
    let o = run_tool(
        "sdf-from-particles",
        &d,
        &["lo/frame_00002.npz", "-o", "-", "--vtk"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(o.stdout.is_empty());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--vtk writes files named after the output")
    );
    // bytes that are no frame, and nothing at all
    let o = run_tool_with_stdin(
        "sdf-from-particles",
        &d,
        &["-", "-o", "x.npz"],
        b"garbage\n",
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("-: standard input is not a particle frame")
    );
    let o = run_tool_with_stdin("sdf-from-particles", &d, &["-", "-o", "x.npz"], b"");
    assert!(String::from_utf8_lossy(&o.stderr).contains("-: standard input is empty"));
    assert!(!d.join("x.npz").exists());
}

/// The argument parser's errors are one line that names the tool, with exit code 2.
#[test]
fn parser_errors_are_one_line_naming_the_tool() {
    let d = workdir("parse-errors");
    for tool in TOOLS {
        let out = run_tool(tool, &d, &["--no-such-flag"]);
        assert_eq!(out.status.code(), Some(2), "{tool}");
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(err.trim_end().lines().count(), 1, "{tool}: {err}");
        assert!(
            err.starts_with(&format!(
                "{tool}: error: unexpected argument '--no-such-flag'"
            )),
            "{tool}: {err}"
        );
    }
    let out = run_tool(
        "sph-sim",
        &d,
        &["--scene", "drop-2d", "-o", "x", "--ply=bogus"],
    );
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        err.trim_end().lines().count() == 1 && err.contains("[possible values: binary, ascii]"),
        "{err}"
    );
}

/// One tool's model given to the other is named as such (not "missing field"), and `--vtk` is
/// offered only where a subcommand writes files ParaView opens.
#[test]
fn the_other_tools_model_is_named_and_flags_fit_their_subcommand() {
    let d = workdir("cli-model-kind");
    let fz = concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/fuzz");
    let (umodel, dmodel) = (format!("{fz}/umodel"), format!("{fz}/dmodel"));
    let lo = format!("{fz}/seq");
    let out = run_tool(
        "pc-upsample",
        &d,
        &["run", "--model", &dmodel, &lo, "-o", "up"],
    );
    fails_with("pc-upsample", &out, 1, "a defo-train model");
    assert!(!d.join("up").exists());
    for args in [
        vec![
            "generate", "--model", &umodel, "--alpha", "0.5", "-o", "g.npz",
        ],
        vec!["eval", "--model", &umodel, &lo],
    ] {
        let out = run_tool("defo-train", &d, &args);
        fails_with("defo-train", &out, 1, "a pc-upsample model");
    }
    let help = |args: &[&str]| String::from_utf8(run_tool("defo-train", &d, args).stdout).unwrap();
    assert!(!help(&["serve", "--help"]).contains("--vtk"));
    assert!(!help(&["fit", "--help"]).contains("--vtk"));
    assert!(help(&["generate", "--help"]).contains("--vtk"));
}
