//! `pc-upsample`: Trains and runs the temporally coherent point-cloud super-resolution network of paper B on patch batches and whole sequences.

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "pc-upsample";

/// Trains and runs the temporally coherent point-cloud super-resolution network of paper B on patch batches and whole sequences.
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "pc-upsample", version, after_help = concat!("Example (once built):\n  ", "pc-upsample run --model model/ runs/lowres -o runs/upsampled --vtk"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(
        TOOL,
        "the point super-resolution network",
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
