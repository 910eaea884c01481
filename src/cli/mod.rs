//! What the binaries share: common flags, the rayon pool, progress bars and logging on stderr,
//! and the one exit path (0 success or broken pipe, 1 runtime error, 2 usage error).

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// Flags every tool has.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Worker threads for the parallel parts (default: all cores).
    #[arg(long, value_name = "N", global = true, help_heading = "Common")]
    pub threads: Option<usize>,
    /// Seed for every random choice; the same inputs, seed and thread count give the same bytes.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0,
        global = true,
        help_heading = "Common"
    )]
    pub seed: u64,
    /// No progress bars and no summary on stderr (errors are still printed).
    #[arg(long, short = 'q', global = true, help_heading = "Common")]
    pub quiet: bool,
    /// Memory budget (e.g. 8G, 512M): sizes taken from input or flags that would need more
    /// are refused before allocating (default: the available memory).
    #[arg(long, value_name = "SIZE", global = true, help_heading = "Common")]
    pub max_memory: Option<String>,
}

/// The `--vtk` flag of tools that write data.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct VtkArgs {
    /// Also write what ParaView opens: .vtp for points, .vti for grids, .pvd for series.
    #[arg(long, global = true, help_heading = "Common")]
    pub vtk: bool,
}

/// Parses a frame selection `A:B` or `A:B:S` (B exclusive, empty parts default to 0, all, 1).
pub fn parse_frames(s: &str) -> Result<(usize, Option<usize>, usize), String> {
    let parts: Vec<&str> = s.split(':').collect();
    let num = |p: &str| {
        if p.is_empty() {
            Ok(None)
        } else {
            p.parse::<usize>()
                .map(Some)
                .map_err(|_| format!("'{p}' in '{s}' is not a frame number"))
        }
    };
    let (a, b, step) = match parts.as_slice() {
        [a, b] | [a, b, ""] => (num(a)?.unwrap_or(0), num(b)?, 1),
        [a, b, c] => (num(a)?.unwrap_or(0), num(b)?, num(c)?.unwrap_or(1)),
        _ => return Err(format!("'{s}' is not A:B or A:B:S")),
    };
    if step == 0 {
        return Err(format!("'{s}': the step S must be at least 1"));
    }
    if b.is_some_and(|b| b <= a) {
        return Err(format!(
            "'{s}' selects no frame (B is exclusive and must exceed A)"
        ));
    }
    Ok((a, b, step))
}

/// A count flag that must be at least 1 (`--batch`): 0 is refused when the arguments are
/// parsed.
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("'{s}' is not a whole number")),
    }
}

/// An error in how the tool was called (exit code 2), found after argument parsing.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Returns a [`UsageError`] as an `anyhow::Error`.
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

/// Clap's parser for `--model`: a model directory, or the name of a shipped model
/// ([`crate::io::resolve_model`]).
pub fn model_dir(arg: &str) -> Result<std::path::PathBuf, String> {
    Ok(crate::io::resolve_model(Path::new(arg)))
}

/// The usage check every tool makes before it reads or writes anything: no output (`(flag,
/// path)`) is, contains or lies inside an input, so that a run can never overwrite or delete its
/// own input (paths are compared resolved: absolute, through symbolic links). `-` (a pipe) is
/// never compared.
pub fn check_outputs(inputs: &[&Path], outputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    for &(flag, out) in outputs {
        if out.as_os_str() == "-" {
            continue;
        }
        for &input in inputs {
            if input.as_os_str() == "-" {
                continue;
            }
            if let Some(o) = crate::io::outputs::overlap(out, input) {
                return Err(usage(format!(
                    "{}: the output ({flag}) {} {}; choose an output apart from the inputs",
                    out.display(),
                    o.describe(),
                    input.display()
                )));
            }
        }
    }
    Ok(())
}

/// Side outputs named after the output (`OUT.vti`, `OUT_surface.vtp`, ...) need a named output:
/// with `-o -` (standard output) any of `flags` that is set is a usage error, before any work.
pub fn side_outputs_need_a_name(output: &Path, flags: &[(&str, bool)]) -> anyhow::Result<()> {
    if crate::io::is_stdio(output) {
        if let Some((flag, _)) = flags.iter().find(|f| f.1) {
            return Err(usage(format!(
                "{flag} writes files named after the output, which -o - (standard output) does \
                 not have: give -o a file name"
            )));
        }
    }
    Ok(())
}

/// A `--vdb` path must name a `.vdb` file.
pub fn vdb_name(vdb: Option<&Path>) -> anyhow::Result<()> {
    match vdb {
        Some(v) if !crate::io::grid::is_vdb(v) => Err(usage(format!(
            "--vdb {}: the file name must end in .vdb",
            v.display()
        ))),
        _ => Ok(()),
    }
}

static QUIET: AtomicBool = AtomicBool::new(false);

fn multi() -> &'static MultiProgress {
    static MULTI: OnceLock<MultiProgress> = OnceLock::new();
    MULTI.get_or_init(|| {
        let target = if std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        MultiProgress::with_draw_target(target)
    })
}

struct StderrLogger {
    tool: &'static str,
}

impl log::Log for StderrLogger {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Warn || !QUIET.load(Ordering::Relaxed)
    }
    fn log(&self, r: &log::Record) {
        if !self.enabled(r.metadata()) {
            return;
        }
        let line = match r.level() {
            log::Level::Error => format!("{}: error: {}", self.tool, r.args()),
            log::Level::Warn => format!("{}: warning: {}", self.tool, r.args()),
            _ => format!("{}: {}", self.tool, r.args()),
        };
        multi().suspend(|| eprintln!("{line}"));
    }
    fn flush(&self) {}
}

/// Applies the common flags: logger, quiet mode, rayon pool. Call once at the start of `run`.
pub fn setup(tool: &'static str, common: &CommonArgs) -> anyhow::Result<()> {
    QUIET.store(common.quiet, Ordering::Relaxed);
    let logger = Box::leak(Box::new(StderrLogger { tool }));
    if log::set_logger(logger).is_ok() {
        log::set_max_level(log::LevelFilter::Info);
    }
    match &common.max_memory {
        Some(m) => crate::budget::set(
            crate::budget::parse_size(m).map_err(|e| usage(format!("--max-memory: {e}")))?,
            true,
        ),
        None => crate::budget::set(crate::io::available_memory().unwrap_or(u64::MAX), false),
    }
    if let Some(n) = common.threads {
        if n == 0 {
            return Err(usage("--threads must be at least 1"));
        }
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let cap = max_threads(cores);
        let n = if n > cap {
            log::warn!(
                "--threads {n}: this machine has {cores} core(s), and more than {cap} threads \
                 only slow the work down (1000 threads made a 0.7 s job take 2 minutes); using \
                 {cap} (the output is that of --threads {cap})"
            );
            cap
        } else {
            n
        };
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| anyhow::anyhow!("cannot set up {n} worker threads: {e}"))?;
    }
    Ok(())
}

/// The most worker threads `--threads` gets on a machine of `cores` cores: 4 per core, at least
/// 16 (oversubscription beyond that only adds switching and splitting).
pub fn max_threads(cores: usize) -> usize {
    (4 * cores).max(16)
}

/// A progress bar on stderr for `len` steps of `what` ("frames", "epochs"); hidden with
/// `--quiet` or when stderr is not a terminal.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    if QUIET.load(Ordering::Relaxed) {
        return ProgressBar::hidden();
    }
    let bar = multi().add(ProgressBar::new(len));
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} {what} (eta {{eta}}) {{msg}}"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// Whether `--quiet` is in force.
pub fn is_quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// Parses a tool's arguments and runs it through [`main`]. A usage error of the parser is one
/// line, `tool: error: …`, with exit code 2 (help and version print as usual).
pub fn main_with<A: clap::Parser>(
    tool: &str,
    run: impl FnOnce(A) -> anyhow::Result<()>,
) -> ExitCode {
    match A::try_parse() {
        Ok(args) => main(tool, || run(args)),
        Err(e) => parse_error(tool, e),
    }
}

fn parse_error(tool: &str, e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if matches!(
        e.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        e.exit();
    }
    let text = e.render().to_string();
    // the message and its details, without the usage block, tips and the pointer to --help
    let parts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty() && !l.starts_with("tip:"))
        .collect();
    let msg = parts.join(" ");
    let msg = msg.strip_prefix("error: ").unwrap_or(&msg);
    eprintln!("{tool}: error: {msg} (see {tool} --help)");
    ExitCode::from(2)
}

/// Runs `f` with every file it writes all or nothing ([`crate::io::OutputGroup`]): on an error
/// none of its new files appears, on success all do.
pub fn all_or_nothing<T>(f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    let group = crate::io::OutputGroup::begin();
    let t = f()?;
    group.commit()?;
    Ok(t)
}

/// The `main` of a tool binary: parses `Args`, runs `run` through [`main_with`], and adds the
/// unit test that checks the argument definitions (`clap`'s `debug_assert`). With
/// `all_or_nothing`, every command of the tool writes its files through [`all_or_nothing`].
#[macro_export]
macro_rules! tool_main {
    ($tool:expr, $args:ty, $run:path, all_or_nothing) => {
        fn all_or_nothing_run(a: $args) -> anyhow::Result<()> {
            $crate::cli::all_or_nothing(|| $run(a))
        }
        $crate::tool_main!($tool, $args, all_or_nothing_run);
    };
    ($tool:expr, $args:ty, $run:path $(, before = $before:expr)?) => {
        fn main() -> std::process::ExitCode {
            $($before;)?
            $crate::cli::main_with::<$args>($tool, $run)
        }

        #[cfg(test)]
        mod cli_tests {
            use super::*;

            #[test]
            fn cli_is_consistent() {
                <$args as clap::CommandFactory>::command().debug_assert();
            }
        }
    };
}

/// `s` with control characters (from inputs: file names, text in files) written as escapes
/// (`\u{1b}`), so that an error message is one line of plain text on any terminal.
pub fn escape_controls(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// Runs a tool's `run` and turns its result into the exit code: 0 on success or a broken pipe,
/// 2 for a [`UsageError`], 1 for anything else, printed as `tool: error: …` on one line.
pub fn main(tool: &str, run: impl FnOnce() -> anyhow::Result<()>) -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            let broken_pipe = err.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
            });
            if broken_pipe {
                return ExitCode::SUCCESS;
            }
            let msg = crate::io::outputs::unstage(&escape_controls(&format!("{err:#}")));
            multi().suspend(|| eprintln!("{tool}: error: {msg}"));
            if err.chain().any(|c| c.is::<UsageError>()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
