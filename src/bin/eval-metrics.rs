//! `eval-metrics`: Every number the papers report (EMD, Chamfer, temporal metrics, SDF losses, simulation statistics) for any pair of outputs, as a table, JSON, CSV or plot.

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "eval-metrics";

/// Every number the papers report (EMD, Chamfer, temporal metrics, SDF losses, simulation statistics) for any pair of outputs, as a table, JSON, CSV or plot.
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "eval-metrics", version, after_help = concat!("Example (once built):\n  ", "eval-metrics points generated.npz truth.npz --json"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(TOOL, "the metrics"))
}

fn main() -> ExitCode {
    let args = Args::parse();
    cli::main(TOOL, || run(args))
}

#[cfg(test)]
mod tests {
    #[test]
    fn cli_is_consistent() {
        use clap::CommandFactory;
        super::Args::command().debug_assert();
    }
}
