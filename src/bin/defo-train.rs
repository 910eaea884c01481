//! `defo-train`: Trains the parameter network and deformation network of paper A on a sweep of SDFs and generates SDFs for unseen parameters alpha.

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "defo-train";

/// Trains the parameter network and deformation network of paper A on a sweep of SDFs and generates SDFs for unseen parameters alpha.
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "defo-train", version, after_help = concat!("Example (once built):\n  ", "defo-train fit sweep/ -o model/ && defo-train generate --model model/ --alpha 0.3,0.7 -o out.npz"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(
        TOOL,
        "the parameter and deformation networks",
    ))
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
