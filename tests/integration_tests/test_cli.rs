//! Every binary answers --help and --version truthfully and refuses work it cannot do yet.
use super::{run_tool, workdir};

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
