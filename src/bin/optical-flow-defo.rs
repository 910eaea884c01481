//! `optical-flow-defo`: Pre-computed deformations of paper A: optical flow between SDFs, end-point deformations along the parameter cube, their alignment (Eq. 7) and their application (Eq. 8-11).

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "optical-flow-defo";

/// Pre-computed deformations of paper A: optical flow between SDFs, end-point deformations along the parameter cube, their alignment (Eq. 7) and their application (Eq. 8-11).
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "optical-flow-defo", version, after_help = concat!("Example (once built):\n  ", "optical-flow-defo flow a.npz b.npz -o u.npz"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(
        TOOL,
        "the optical-flow deformation solver",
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
