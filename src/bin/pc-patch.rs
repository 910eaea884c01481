//! `pc-patch`: Training pairs of low- and high-resolution point patches (three consecutive frames each) and the temporally coherent patch decomposition of whole sequences (paper B).

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "pc-patch";

/// Training pairs of low- and high-resolution point patches (three consecutive frames each) and the temporally coherent patch decomposition of whole sequences (paper B).
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "pc-patch", version, after_help = concat!("Example (once built):\n  ", "pc-patch pairs runs/hires --lowres runs/lowres -o pairs.npz"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(TOOL, "patch extraction"))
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
