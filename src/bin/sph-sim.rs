//! `sph-sim`: An IISPH liquid simulator (dam break, drop into a basin, parameter sweeps) in 2D and 3D that writes particle sequences (frame_%05d.npz + meta.json, with --vtk .vtp/.pvd).

use clap::Parser;
use liquid::cli::{self, CommonArgs};
use std::process::ExitCode;

const TOOL: &str = "sph-sim";

/// An IISPH liquid simulator (dam break, drop into a basin, parameter sweeps) in 2D and 3D that writes particle sequences (frame_%05d.npz + meta.json, with --vtk .vtp/.pvd).
///
/// STATUS: not built yet in this version. Running it exits with an error (code 1) that names
/// the missing capability; nothing is written.
#[derive(Debug, Parser)]
#[command(name = "sph-sim", version, after_help = concat!("Example (once built):\n  ", "sph-sim --scene dam-break --dim 2 --spacing 0.02 --frames 100 -o runs/dam --vtk"))]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    Err(cli::not_built_yet(TOOL, "the IISPH liquid solver"))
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
