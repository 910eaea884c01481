//! Shared helpers for the integration tests.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod test_cli;
mod test_defo_train;
mod test_demo;
mod test_eval_metrics;
mod test_formats;
mod test_fuzz;
mod test_guarantees;
mod test_numpy_interop;
mod test_optical_flow;
mod test_paraview;
mod test_pc_patch;
mod test_pc_upsample;
mod test_pipeline;
mod test_reliability;
mod test_sdf;
mod test_serve;
mod test_sph_sim;
mod test_vdb;

/// A test's own directory under the system's temp dir: removed when the test passes (the demo
/// test alone writes 1.4 GB, and left behind, runs filled CI's disk), kept when it fails so
/// its files can be looked at.
pub struct WorkDir(PathBuf);

impl std::ops::Deref for WorkDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for WorkDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for WorkDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl WorkDir {
    /// The directory, kept after this value is gone (a fixture that tests share).
    pub fn keep(self) -> PathBuf {
        let p = self.0.clone();
        std::mem::forget(self);
        p
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh, empty directory for one test (see [`WorkDir`]).
pub fn workdir(name: &str) -> WorkDir {
    let d = std::env::temp_dir().join(format!("liquid-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    WorkDir(d)
}

/// Runs `run` (a command under xvfb-run) again while it fails with Xvfb's "bad X server
/// connection" (the virtual display came up too late, not our files), up to five times in all,
/// waiting longer each time (on a loaded machine three tries within seconds all failed).
pub fn retry_xvfb(run: impl Fn() -> Output) -> Output {
    let mut r = run();
    for wait in [2, 4, 8, 16] {
        let err =
            String::from_utf8_lossy(&r.stderr).to_string() + &String::from_utf8_lossy(&r.stdout);
        if r.status.success() || !err.contains("bad X server connection") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_secs(wait));
        r = run();
    }
    r
}

/// Path of a built binary of this package.
pub fn bin(tool: &str) -> PathBuf {
    let exe = match tool {
        "sph-sim" => env!("CARGO_BIN_EXE_sph-sim"),
        "sdf-from-particles" => env!("CARGO_BIN_EXE_sdf-from-particles"),
        "optical-flow-defo" => env!("CARGO_BIN_EXE_optical-flow-defo"),
        "defo-train" => env!("CARGO_BIN_EXE_defo-train"),
        "pc-patch" => env!("CARGO_BIN_EXE_pc-patch"),
        "pc-upsample" => env!("CARGO_BIN_EXE_pc-upsample"),
        "eval-metrics" => env!("CARGO_BIN_EXE_eval-metrics"),
        other => panic!("unknown tool {other}"),
    };
    PathBuf::from(exe)
}

/// Runs a tool in `dir` with `args`.
pub fn run_tool(tool: &str, dir: &Path, args: &[&str]) -> Output {
    Command::new(bin(tool))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("tool starts")
}

/// Runs a tool in `dir` with `args`, `stdin` on its standard input.
pub fn run_tool_with_stdin(tool: &str, dir: &Path, args: &[&str], stdin: &[u8]) -> Output {
    use std::io::Write;
    let mut child = Command::new(bin(tool))
        .current_dir(dir)
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("tool starts");
    let mut pipe = child.stdin.take().expect("stdin");
    let data = stdin.to_vec();
    let writer = std::thread::spawn(move || {
        let _ = pipe.write_all(&data); // a tool may exit before reading it all
    });
    let out = child.wait_with_output().expect("tool runs");
    writer.join().unwrap();
    out
}

/// Asserts success and returns stdout parsed as JSON (Null when it is not JSON).
pub fn ok_json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
}

/// Asserts a one-line `TOOL: error: …` naming `what`, with exit code `code`.
pub fn fails_with(tool: &str, out: &Output, code: i32, what: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{err}");
    assert!(
        err.starts_with(&format!("{tool}: error: ")) && err.contains(what),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        !err.contains("os error"),
        "the OS error is printed twice: {err}"
    );
}

/// ffprobe's `width,height,frames` of a video's first stream (frames counted by decoding).
pub fn probe_video(mp4: &Path) -> String {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args([
            "-show_entries",
            "stream=width,height,nb_read_frames",
            "-of",
            "csv=p=0",
        ])
        .arg(mp4)
        .output()
        .expect("ffprobe starts");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// Whether an external program is required (env var set to 1) rather than optional.
pub fn required(var: &str) -> bool {
    std::env::var(var).is_ok_and(|v| v == "1")
}

/// The numbers in a printed table's text (words split at whitespace, '|' and '%').
pub fn numbers(text: &str) -> Vec<f64> {
    text.split(|c: char| c.is_whitespace() || c == '|' || c == '%')
        .filter_map(|w| w.parse::<f64>().ok())
        .collect()
}

/// Whether ParaView's `pvpython` is there to check our VTK files; its absence fails the test
/// under LIQUID_REQUIRE_PARAVIEW=1 (as .ci/run sets) and skips the check otherwise.
pub fn paraview() -> bool {
    if have("pvpython", &["--version"]) {
        return true;
    }
    assert!(
        !required("LIQUID_REQUIRE_PARAVIEW"),
        "pvpython is required (LIQUID_REQUIRE_PARAVIEW=1)"
    );
    eprintln!("skipping the ParaView check: pvpython not found");
    false
}

/// Whether `program` can be started.
pub fn have(program: &str, probe: &[&str]) -> bool {
    Command::new(program)
        .args(probe)
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The 0.5·k ramp both interop sides compute.
pub fn ramp_f32(n: usize) -> Vec<f32> {
    (0..n).map(|k| 0.5 * k as f32).collect()
}

/// Every file under `dir` with its bytes, and every directory (as `NAME/`, no bytes): a
/// leftover directory, even an empty one, shows.
pub fn snapshot(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(dir).unwrap().display().to_string();
            if p.is_dir() {
                out.insert(format!("{rel}/"), Vec::new());
                stack.push(p);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}
