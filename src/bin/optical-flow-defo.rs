//! `optical-flow-defo`: the pre-computed deformations of paper A.

use clap::{Parser, Subcommand};
use liquid::cli::{self, CommonArgs, VtkArgs};
use liquid::defo::flow::FlowParams;
use liquid::defo::run::{self as defo, ApplyOptions, FlowOptions, Method, RunError};
use std::path::PathBuf;

const TOOL: &str = "optical-flow-defo";

/// Pre-computed deformations of paper A (Prantl et al., "Generating liquid simulations with
/// deformation-aware neural networks"): optical flow between SDFs, end-point deformations along
/// the edges of the parameter cube, their alignment (Eq. 7) and their application (Eq. 8–11).
///
/// Grids are NPZ files (docs/FORMATS.md) in 2, 3 or 4 dimensions; deformations are grids with
/// one component per axis in world units, acting as ψ(x) = ψ0(x − u(x)).
#[derive(Debug, Parser)]
#[command(name = "optical-flow-defo", version, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    vtk: VtkArgs,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  optical-flow-defo flow a.npz b.npz -o u.npz --res 20 --vtk
  optical-flow-defo endpoints --psi0 psi0.npz --targets c1.npz,c2.npz -o defos/
  optical-flow-defo endpoints --corners-from sdfs/ -o defos/     # ψ0 and corners by alpha
  optical-flow-defo align defos/ -o aligned/
  optical-flow-defo apply psi0.npz --aligned aligned/ --beta 0.5,1 -o out.npz --vtk";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// A dense deformation u with A(x − u(x)) ≈ B(x) (coarse-to-fine variational optical flow).
    Flow {
        /// Source SDF A.
        a: PathBuf,
        /// Target SDF B (same grid as A).
        b: PathBuf,
        /// Output deformation grid (.npz).
        #[arg(short, long, value_name = "OUT")]
        output: PathBuf,
        #[command(flatten)]
        flow: FlowArgs,
        /// Print the summary (losses, levels, time) as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// End-point deformations u_1 … u_N along the edges of the parameter cube: u_i carries ψ0,
    /// already deformed by u_1 … u_{i−1}, into c_i = φ(e_1 + … + e_i).
    Endpoints {
        /// The initial surface ψ0 = φ(α = 0).
        #[arg(long, value_name = "FILE", required_unless_present = "corners_from")]
        psi0: Option<PathBuf>,
        /// The corner SDFs c_1, …, c_N (comma-separated).
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            required_unless_present = "corners_from",
            conflicts_with = "corners_from"
        )]
        targets: Vec<PathBuf>,
        /// Pick ψ0 (alpha = 0) and the corners c_i = e_1+…+e_i from a directory of SDFs by their 'alpha'; a missing corner is an error.
        #[arg(long, value_name = "DIR", conflicts_with = "psi0")]
        corners_from: Option<PathBuf>,
        /// Output directory (u_i.npz, psi_i.npz, deformations.json).
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        #[command(flatten)]
        flow: FlowArgs,
    },
    /// The aligned deformations u*_i of Eq. 7, in the same order.
    Align {
        /// A directory written by 'endpoints'.
        dir: PathBuf,
        /// Output directory (ustar_i.npz, deformations.json).
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
    },
    /// ψ = ψ0(x − v_fin(x)) for weights β (Eq. 8–11), optionally refined by w (Eq. 20–21).
    Apply {
        /// The initial surface ψ0.
        psi0: PathBuf,
        /// Aligned deformations (from 'align').
        #[arg(long, value_name = "DIR", required_unless_present = "sequential")]
        aligned: Option<PathBuf>,
        /// Instead: apply end-point deformations one after the other (Eq. 6, the naive method).
        #[arg(long, value_name = "DIR", conflicts_with_all = ["aligned", "save_vfin"])]
        sequential: Option<PathBuf>,
        /// Weights β_1, …, β_N (comma-separated).
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            required = true,
            allow_hyphen_values = true
        )]
        beta: Vec<f32>,
        /// A refinement deformation w, piecewise constant per node region (Eq. 21).
        #[arg(long, value_name = "FILE")]
        refine: Option<PathBuf>,
        /// Also write the assembled deformation v_fin.
        #[arg(long, value_name = "FILE")]
        save_vfin: Option<PathBuf>,
        /// Also write the result as OpenVDB level sets (grid "surface"): a 3D grid to FILE.vdb, a
        /// space-time grid as FILE.0001.vdb, … (one per time node). An -o ending in .vdb writes
        /// only that.
        #[arg(long, value_name = "FILE.vdb")]
        vdb: Option<PathBuf>,
        /// Output SDF (.npz).
        #[arg(short, long, value_name = "OUT")]
        output: PathBuf,
    },
}

#[derive(Debug, Clone, clap::Args)]
struct FlowArgs {
    /// Deformation nodes along the longest axis, other axes alike (default: the SDF's).
    #[arg(long, value_name = "N", help_heading = "Flow")]
    res: Option<usize>,
    /// Smoothness weight λ_s of the regulariser.
    #[arg(long, value_name = "W", default_value_t = FlowParams::default().smoothness, help_heading = "Flow")]
    smoothness: f32,
    /// Weight λ_e pulling u towards zero where the data says nothing.
    #[arg(long, value_name = "W", default_value_t = FlowParams::default().damping, help_heading = "Flow")]
    damping: f32,
    /// Width of the tanh compression of the SDFs, in cells of each pyramid level.
    #[arg(long, value_name = "CELLS", default_value_t = FlowParams::default().band, help_heading = "Flow")]
    band: f32,
    /// Pyramid levels (default: halve down to 8 nodes per axis).
    #[arg(long, value_name = "N", help_heading = "Flow")]
    levels: Option<usize>,
    /// Warps (re-linearisations) per level.
    #[arg(long, value_name = "N", default_value_t = FlowParams::default().warps, help_heading = "Flow")]
    warps: usize,
    /// Conjugate-gradient iterations per solve.
    #[arg(long, value_name = "N", default_value_t = FlowParams::default().cg_iters, help_heading = "Flow")]
    cg_iters: usize,
    /// Relative residual at which each conjugate-gradient solve stops.
    #[arg(long, value_name = "TOL", default_value_t = FlowParams::default().cg_tol, help_heading = "Flow")]
    cg_tol: f64,
    /// Let u sample outside the domain (default: u is limited so that x − u(x) stays inside,
    /// and no surface is pulled in from outside the data).
    #[arg(long, help_heading = "Flow")]
    free_sides: bool,
    /// Width w of tanh(φ/w) for the reported losses (world units).
    #[arg(long, value_name = "W", default_value_t = 0.05, help_heading = "Flow")]
    tanh_width: f64,
}

impl FlowArgs {
    fn options(&self, vtk: bool) -> anyhow::Result<FlowOptions> {
        let params = FlowParams {
            smoothness: self.smoothness,
            damping: self.damping,
            band: self.band,
            levels: self.levels,
            warps: self.warps,
            cg_iters: self.cg_iters,
            cg_tol: self.cg_tol,
            walls: !self.free_sides,
            ..FlowParams::default()
        };
        params.validate().map_err(|e| cli::usage(e.to_string()))?;
        if self.res.is_some_and(|n| n < 2) || !(self.tanh_width > 0.0) {
            return Err(cli::usage("--res must be ≥ 2 and --tanh-width positive"));
        }
        Ok(FlowOptions {
            params,
            res: self.res,
            tanh_width: self.tanh_width,
            vtk,
        })
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    let vtk = args.vtk.vtk;
    let usage = |e: RunError| match e {
        RunError::Usage(m) => cli::usage(m),
        other => other.into(),
    };
    match args.cmd {
        Cmd::Flow {
            a,
            b,
            output,
            flow,
            json,
        } => {
            cli::check_outputs(&[&a, &b], &[("-o", &output)])?;
            cli::side_outputs_need_a_name(&output, &[("--vtk", vtk)])?;
            let s = defo::flow(&a, &b, &output, &flow.options(vtk)?).map_err(usage)?;
            log::info!(
                "u on {:?} nodes: tanh loss {:.4e} -> {:.4e} ({:.1}% of before) in {:.2} s -> {}",
                s.defo_dims,
                s.loss_before,
                s.loss_after,
                100.0 * s.loss_after / s.loss_before.max(f64::MIN_POSITIVE),
                s.seconds,
                output.display()
            );
            if json {
                println!("{}", serde_json::to_string(&s)?);
            }
        }
        Cmd::Endpoints {
            psi0,
            targets,
            corners_from,
            output,
            flow,
        } => {
            let mut inputs: Vec<&std::path::Path> = targets.iter().map(|t| t.as_path()).collect();
            inputs.extend(psi0.as_deref());
            inputs.extend(corners_from.as_deref());
            cli::check_outputs(&inputs, &[("-o", &output)])?;
            let opts = flow.options(vtk)?;
            let (psi0, targets) = match corners_from {
                Some(dir) => defo::corners_from(&dir).map_err(usage)?,
                None => (psi0.expect("clap requires --psi0"), targets),
            };
            let s = defo::endpoints(&psi0, &targets, &output, &opts).map_err(usage)?;
            log::info!(
                "{} end-point deformations in {:.2} s -> {}",
                s.files.len(),
                s.seconds,
                output.display()
            );
        }
        Cmd::Align { dir, output } => {
            cli::check_outputs(&[&dir], &[("-o", &output)])?;
            let files = defo::align_dir(&dir, &output, vtk).map_err(usage)?;
            log::info!(
                "{} aligned deformations -> {}",
                files.len(),
                output.display()
            );
        }
        Cmd::Apply {
            psi0,
            aligned,
            sequential,
            beta,
            refine,
            save_vfin,
            vdb,
            output,
        } => {
            let mut inputs = vec![psi0.as_path()];
            inputs.extend(aligned.as_deref());
            inputs.extend(sequential.as_deref());
            inputs.extend(refine.as_deref());
            let mut outs = vec![("-o", output.as_path())];
            outs.extend(save_vfin.as_deref().map(|p| ("--save-vfin", p)));
            outs.extend(vdb.as_deref().map(|p| ("--vdb", p)));
            cli::vdb_name(vdb.as_deref())?;
            cli::check_outputs(&inputs, &outs)?;
            cli::side_outputs_need_a_name(&output, &[("--vtk", vtk)])?;
            if beta.iter().any(|b| !b.is_finite()) {
                return Err(cli::usage("--beta values must be finite numbers"));
            }
            let (method, dir) = match (aligned, sequential) {
                (Some(d), None) => (Method::Aligned, d),
                (None, Some(d)) => (Method::Sequential, d),
                _ => return Err(cli::usage("give one of --aligned and --sequential")),
            };
            let opts = ApplyOptions {
                method,
                beta,
                refine,
                save_vfin,
                vtk,
                vdb,
            };
            let s = defo::apply(&psi0, &dir, &output, &opts).map_err(usage)?;
            log::info!(
                "{} deformations applied to {:?} nodes in {:.1} ms -> {}",
                s.deformations,
                s.dims,
                1e3 * s.seconds,
                output.display()
            );
        }
    }
    Ok(())
}

// a failed command leaves none of its new files (a grid written, its mesh failed: neither)
liquid::tool_main!(TOOL, Args, run, all_or_nothing);
