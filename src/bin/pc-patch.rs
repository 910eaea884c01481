//! `pc-patch`: the patch data of paper B.

use clap::{Parser, Subcommand};
use liquid::cli::{self, CommonArgs, VtkArgs};
use liquid::points::patch::run::{
    self as patch, DecomposeOptions, PairOptions, RunError, SurfaceOptions,
};
use std::path::PathBuf;

const TOOL: &str = "pc-patch";

/// The patch data of paper B (Prantl et al., "Tranquil Clouds"): training pairs of low- and
/// high-resolution point patches over three consecutive frames, and the temporally coherent
/// patch decomposition of whole sequences for inference.
///
/// Inputs are sequences (a directory of frame_%05d.npz with meta.json, as sph-sim writes them);
/// particles are followed over time by their 'id'. A patch is every point within the radius R
/// of a centre particle, in patch coordinates (x − c)/R and (v − v_c)·Δt/R.
#[derive(Debug, Parser)]
#[command(name = "pc-patch", version, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    vtk: VtkArgs,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  pc-patch pairs runs/hi --factor 8 --k-max 1280 --n-max 10240 -o pairs.npz    # synthetic low-res
  pc-patch pairs runs/hi --lowres runs/lo -o pairs.npz --vtk                  # a real low-res run
  pc-patch decompose runs/lo -o patches/ --vtk         # then open patches/points.pvd
  pc-patch surface -o blobs/ --vtk                     # Table 2: blobs/lo, blobs/truth";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Training pairs (docs/FORMATS.md "Patch batches"): for centres near the surface at frame t,
    /// the low-res input and the high-res target within R, the same particles at t − 1, t, t + 1.
    Pairs {
        /// The high-resolution sequence.
        hires: PathBuf,
        /// A low-resolution run of the same scene (same frames); default: a Poisson-disk
        /// down-sampling of the high-res points by --factor after one smoothing pass.
        #[arg(long, value_name = "SEQ")]
        lowres: Option<PathBuf>,
        /// Output batch (.npz); with --vtk also OUT_sample.vtp (16 patches, world coordinates).
        #[arg(short, long, value_name = "OUT")]
        output: PathBuf,
        /// Up-sampling factor r: high-res points per low-res point (default 8 in 3D, 9 in 2D).
        #[arg(long, value_name = "R")]
        factor: Option<f32>,
        #[command(flatten)]
        patch: PatchArgs,
        /// Input points per patch, padded with -2 (default 1280 in 3D, 100 in 2D). Larger
        /// patches keep a seeded subset of the same particles in all three frames, with a warning.
        #[arg(long, value_name = "K")]
        k_max: Option<usize>,
        /// Target points per patch (default 10240 in 3D, 900 in 2D), likewise.
        #[arg(long, value_name = "N")]
        n_max: Option<usize>,
        /// Patch centres per frame (Poisson-disk, at least R apart).
        #[arg(long, value_name = "N", default_value_t = 16)]
        patches_per_frame: usize,
        /// Smoothing before down-sampling: move each point this fraction towards the mean of
        /// its neighbours within one low-res spacing (0: none).
        #[arg(long, value_name = "L", default_value_t = 0.5)]
        smooth: f32,
    },
    /// The temporally coherent decomposition of a whole sequence: per frame patches_%05d.npz
    /// (centres, radius, members, the owner of every point) and patches.json.
    Decompose {
        /// The (low-resolution) sequence.
        seq: PathBuf,
        /// Output directory.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        #[command(flatten)]
        patch: PatchArgs,
        /// Minimum distance between new centres (default: the radius).
        #[arg(long, value_name = "W")]
        stride: Option<f32>,
        /// Cover only the surface band; interior points stay outside every patch (owner -1)
        /// and are passed through by pc-upsample.
        #[arg(long)]
        surface_only: bool,
    },
    /// Paper B's Table 2 data: a procedural animated closed surface (three star-shaped blobs
    /// that move, spin and deform; docs/pc-patch.md), sampled once at t = 0 and carried along
    /// with the animation: OUT/lo (the sparse input, --spacing apart) and OUT/truth (the dense
    /// ground truth, --spacing / --truth-factor apart), ids aligned over time, exact velocities.
    Surface {
        /// Output directory (gets lo/ and truth/).
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Frames (paper: 100).
        #[arg(long, value_name = "N", default_value_t = 100)]
        frames: usize,
        /// Frames per second.
        #[arg(long, value_name = "F", default_value_t = 50.0)]
        fps: f64,
        /// Spacing of the input samples (world units; the blobs' radius is 0.14).
        #[arg(long, value_name = "H", default_value_t = 0.015)]
        spacing: f64,
        /// The ground truth is this many times denser in spacing.
        #[arg(long, value_name = "K", default_value_t = 2.0)]
        truth_factor: f64,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// What both subcommands share.
#[derive(Debug, Clone, clap::Args)]
struct PatchArgs {
    /// Patch radius in world units (default: --radius-cells (low-res) particle spacings).
    #[arg(long, value_name = "W", allow_hyphen_values = true)]
    radius: Option<f32>,
    /// Patch radius in (low-res) particle spacings (paper: 3).
    #[arg(
        long,
        value_name = "N",
        default_value_t = 3.0,
        allow_hyphen_values = true
    )]
    radius_cells: f32,
    /// Width of the surface band the centres come from, in (low-res) particle spacings.
    #[arg(
        long,
        value_name = "N",
        default_value_t = 1.0,
        allow_hyphen_values = true
    )]
    band: f32,
    /// Frames A:B:S of the sequences (B exclusive).
    #[arg(long, value_name = "A:B:S", value_parser = cli::parse_frames)]
    frames: Option<(usize, Option<usize>, usize)>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

impl PatchArgs {
    fn check(&self) -> anyhow::Result<()> {
        if self.radius.is_some_and(|r| !(r > 0.0))
            || !(self.radius_cells > 0.0)
            || !(self.band > 0.0)
        {
            return Err(cli::usage(
                "--radius, --radius-cells and --band must be positive",
            ));
        }
        Ok(())
    }

    fn frames(&self) -> (usize, Option<usize>, usize) {
        self.frames.unwrap_or((0, None, 1))
    }
}

fn emit<T: serde::Serialize>(json: bool, s: &T) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
    }
    Ok(())
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    let usage = |e: RunError| match e {
        RunError::Usage(m) => cli::usage(m),
        other => other.into(),
    };
    let (vtk, seed) = (args.vtk.vtk, args.common.seed);
    match args.cmd {
        Cmd::Pairs {
            hires,
            lowres,
            output,
            factor,
            k_max,
            n_max,
            patch: pa,
            patches_per_frame,
            smooth,
        } => {
            let mut inputs = vec![hires.as_path()];
            inputs.extend(lowres.as_deref());
            cli::check_outputs(&inputs, &[("-o", &output)])?;
            cli::side_outputs_need_a_name(&output, &[("--vtk", vtk)])?;
            pa.check()?;
            let o = PairOptions {
                factor,
                radius: pa.radius,
                radius_cells: pa.radius_cells,
                k_max,
                n_max,
                per_frame: patches_per_frame,
                band_cells: pa.band,
                smooth,
                frames: pa.frames(),
                seed,
                vtk,
            };
            let s = patch::pairs(&hires, lowres.as_deref(), &output, &o).map_err(usage)?;
            log::info!(
                "{} pairs from {} centre frames (r = {}, R = {:.4}, mean k {:.0}, mean n {:.0}, point ratio {:.2}, target motion per frame {:.3} R median, {:.3} R 95th percentile) in {:.2} s -> {}",
                s.patches,
                s.centre_frames,
                s.factor,
                s.radius,
                s.mean_k,
                s.mean_n,
                s.point_ratio,
                s.motion_median,
                s.motion_p95,
                s.seconds,
                output.display()
            );
            emit(pa.json, &s)?;
        }
        Cmd::Decompose {
            seq,
            output,
            patch: pa,
            stride,
            surface_only,
        } => {
            cli::check_outputs(&[&seq], &[("-o", &output)])?;
            pa.check()?;
            if stride.is_some_and(|s| !(s > 0.0)) {
                return Err(cli::usage("--stride must be positive"));
            }
            let o = DecomposeOptions {
                radius: pa.radius,
                radius_cells: pa.radius_cells,
                stride,
                band_cells: pa.band,
                surface_only,
                frames: pa.frames(),
                seed,
                vtk,
            };
            let s = patch::decompose(&seq, &output, &o).map_err(usage)?;
            log::info!(
                "{} frames, {:.1} patches per frame, {:.1}% of centres persisted, {} points uncovered, in {:.2} s -> {}",
                s.frames,
                s.mean_patches,
                100.0 * s.persistence,
                s.uncovered,
                s.seconds,
                output.display()
            );
            emit(pa.json, &s)?;
        }
        Cmd::Surface {
            output,
            frames,
            fps,
            spacing,
            truth_factor,
            json,
        } => {
            if frames == 0 || frames > 100_000 {
                return Err(cli::usage("--frames must be 1 to 100000"));
            }
            for (flag, v) in [
                ("--fps", fps),
                ("--spacing", spacing),
                ("--truth-factor", truth_factor),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(cli::usage(format!("{flag} must be a positive number")));
                }
            }
            if truth_factor < 1.0 {
                return Err(cli::usage(
                    "--truth-factor below 1 makes the truth sparser than the input",
                ));
            }
            let o = SurfaceOptions {
                frames,
                fps,
                spacing,
                truth_factor,
                seed,
                vtk,
            };
            let s = patch::surface(&output, &o).map_err(usage)?;
            log::info!(
                "{} frames of {} input and {} ground-truth samples (spacing {} and {}) in {:.2} s -> {}",
                s.frames,
                s.input_points,
                s.truth_points,
                s.spacing,
                s.truth_spacing,
                s.seconds,
                output.display()
            );
            emit(json, &s)?;
        }
    }
    Ok(())
}

// a failed command leaves none of its new files (a grid written, its mesh failed: neither)
liquid::tool_main!(TOOL, Args, run, all_or_nothing);
