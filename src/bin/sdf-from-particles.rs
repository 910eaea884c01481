//! `sdf-from-particles`: Signed distance fields of liquid surfaces from particle frames or whole sequences (2D, 3D and stacked space-time 3D/4D grids), negative inside, in world units.

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "sdf-from-particles";

/// Signed distance fields of liquid surfaces from particle frames or whole sequences (2D, 3D and stacked space-time 3D/4D grids), negative inside, in world units.
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "sdf-from-particles", version, after_help = concat!("Example (once built):\n  ", "sdf-from-particles runs/drop --stack -o drop4d.npz --res 64 --vtk"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(
        TOOL,
        "the particle level set and redistancing",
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
