//! `pc-upsample`: the temporally coherent point super-resolution network of paper B.

use clap::{Parser, Subcommand};
use liquid::cli::{self, CommonArgs};
use liquid::points::patch::run::{DecomposeOptions, RunError as PatchRunError};
use liquid::points::upsample::loss::{LossTerms, Matching};
use liquid::points::upsample::run::{self as up, FitOptions, RunError, RunOptions};
use liquid::points::upsample::Variant;
use std::path::PathBuf;

const TOOL: &str = "pc-upsample";

/// The network allocates and frees activation buffers of tens of MB per op; glibc hands them
/// back to the kernel each time and the next op faults them in again (40% of an inference
/// batch, BENCHMARKS.md). mimalloc keeps them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The temporally coherent point super-resolution network of paper B (Prantl et al., "Tranquil
/// Clouds", appendix B): four masked set-abstraction levels, feature propagation, r branches,
/// trained with the EMD loss L_S, the temporal losses L_EV and L_EA and the mingling loss L_M on
/// frames t − 1, t, t + 1 with shared weights (Siamese).
///
/// `fit` trains on pc-patch pairs, `eval` prints Table 1's terms on held-out pairs, `run`
/// upsamples whole sequences through the temporally coherent patch decomposition of pc-patch.
#[derive(Debug, Parser)]
#[command(name = "pc-upsample", version, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  pc-upsample fit pairs.npz --val val.npz -o model/ --epochs 10
  pc-upsample fit pairs.npz -o model-pw/ --variant previous-work     # Table 1's baseline
  pc-upsample eval --model model/ test.npz                            # Table 1's terms
  pc-upsample run --model model/ runs/lo -o runs/up --vtk             # then open runs/up/frames.pvd
  pc-upsample run --model liquid-3d runs/lo -o runs/up --vtk          # the shipped 3D model
  # fig. 7's latent codes of 100 patch-centre trajectories, and their temporal frequency
  pc-upsample latent --model model/ runs/lo --frames 0:50 -o latent.npy
  eval-metrics latent latent.npy
  # split by frames (one line per job, e.g. a SLURM array task), the same output as one process:
  pc-patch decompose runs/lo -o runs/lo-patches --radius 0.05
  pc-upsample run --model model/ runs/lo --patches runs/lo-patches --part --frames 0:50 -o runs/up";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Train on patch pairs (docs/FORMATS.md "Patch batches", 3 frames per patch); writes
    /// model.safetensors and model.json after every epoch.
    Fit {
        /// Training pairs (pc-patch pairs); several files are concatenated in order (same
        /// k_max, n_max and frame interval).
        #[arg(required = true)]
        pairs: Vec<PathBuf>,
        /// Validation pairs, evaluated after every epoch.
        #[arg(long, value_name = "NPZ")]
        val: Option<PathBuf>,
        /// Model directory.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        #[arg(long, value_name = "E", default_value_t = 5)]
        epochs: usize,
        /// Patches per step (each run on its three frames).
        #[arg(long, value_name = "B", default_value_t = 4, value_parser = cli::at_least_one)]
        batch: usize,
        #[arg(long, value_name = "LR", default_value_t = 1e-3)]
        lr: f64,
        /// Learning-rate decay: lr / (1 + decay·step).
        #[arg(long, value_name = "D", default_value_t = 0.003)]
        decay: f64,
        /// Up-sampling factor r (default: n_max / k_max of the pairs).
        #[arg(long, value_name = "R")]
        factor: Option<usize>,
        /// full: masking and the temporal and mingling losses; previous-work: zero padding, fixed
        /// output size r·k_max, spatial loss only (Table 1's baseline).
        #[arg(long, value_enum, default_value_t = Variant::Full)]
        variant: Variant,
        /// Weight γ of L_EV (default 10 in 2D, 5 in 3D).
        #[arg(long, value_name = "W")]
        gamma: Option<f32>,
        /// Weight μ of L_EA (default 10 in 2D, 5 in 3D).
        #[arg(long, value_name = "W")]
        mu: Option<f32>,
        /// Weight ν of L_M.
        #[arg(long, value_name = "W", default_value_t = 0.001)]
        nu: f32,
        /// The EMD matching of the losses: bisect (a bijection, fast), auction (a bijection,
        /// slow on coinciding outputs), eval (exact on small patches, what `eval` reports),
        /// approx (the original's soft approxmatch, O(ñ·n)).
        #[arg(long, value_enum, default_value_t = Matching::Bisect)]
        matching: Matching,
        /// Multiply every layer width (default 1: appendix B's network; with --resume, the
        /// model's, and another value is an error).
        #[arg(long, value_name = "S")]
        width_scale: Option<f32>,
        /// Stop after this many steps.
        #[arg(long, value_name = "N")]
        max_steps: Option<usize>,
        /// Continue the model in --output (weights and epoch count; Adam restarts).
        #[arg(long)]
        resume: bool,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Table 1's terms (L_S, L_N, L_M, L_2V, L_2A, L_EV, L_EA) on held-out pairs.
    Eval {
        /// The model directory, or a shipped model's name (liquid-3d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// Held-out pairs.
        pairs: PathBuf,
        #[arg(long, value_name = "B", default_value_t = 8, value_parser = cli::at_least_one)]
        batch: usize,
        /// Also write the generated patches (a patch batch with y = the outputs, n = ñ and
        /// `source`, for `eval-metrics temporal GEN PAIRS`).
        #[arg(long, value_name = "NPZ")]
        save: Option<PathBuf>,
        /// Also draw the model's training curves (training L; validation L_S, L_EV, L_EA, L_M per
        /// epoch) into this PNG.
        #[arg(long, value_name = "PNG")]
        plot: Option<PathBuf>,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Dump the latent code at the centre of patches that follow S particles over T frames
    /// (appendix C): a float32 NPY [S, T, L] (L = 4 levels × 64) for `eval-metrics latent`.
    Latent {
        /// The model directory, or a shipped model's name (liquid-3d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// The low-resolution sequence.
        seq: PathBuf,
        /// Output .npy file.
        #[arg(short, long, value_name = "NPY")]
        output: PathBuf,
        /// Trajectories S: particles of the first frame present in every frame, those in the
        /// surface band first (as the decomposition's centres), in seeded random order.
        #[arg(long, value_name = "S", default_value_t = 100)]
        sequences: usize,
        /// Frames A:B:S (B exclusive); T is their count (paper: 50).
        #[arg(long, value_name = "A:B:S", value_parser = cli::parse_frames)]
        frames: Option<(usize, Option<usize>, usize)>,
        /// Put the T frames in one random order (appendix C's control: what the measure gives
        /// for temporally incoherent codes).
        #[arg(long)]
        shuffle_frames: bool,
        /// Patches per network call.
        #[arg(long, value_name = "B", default_value_t = 16, value_parser = cli::at_least_one)]
        batch: usize,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Upsample a whole sequence: frames of the generated points with `pos`, `vel` (`rho`, `p`:
    /// the input's fields averaged at each point; colour by these) and `source`, `branch` (the
    /// input point each was generated from and which of its r outputs: its identity over time).
    Run {
        /// The model directory, or a shipped model's name (liquid-3d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// The low-resolution sequence.
        seq: PathBuf,
        /// Output sequence directory.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Patch radius in world units (default: the training data's).
        #[arg(long, value_name = "W", conflicts_with = "patches")]
        radius: Option<f32>,
        /// Minimum distance between new patch centres (default: the radius).
        #[arg(long, value_name = "W", conflicts_with = "patches")]
        stride: Option<f32>,
        /// Width of the surface band patch centres come from, in particle spacings.
        #[arg(
            long,
            value_name = "N",
            default_value_t = 1.0,
            conflicts_with = "patches"
        )]
        band: f32,
        /// Upsample only the surface band; interior points become a regular sub-cell pattern of
        /// r points (r = m^D), or pass through.
        #[arg(long, conflicts_with = "patches")]
        surface_only: bool,
        /// Use this decomposition of the whole sequence (`pc-patch decompose SEQ -o DIR`)
        /// instead of computing one over the frames this run reads; its radius, stride and band
        /// apply.
        #[arg(long, value_name = "DIR")]
        patches: Option<PathBuf>,
        /// One part of a run split by frames (needs --patches and --frames A:B): the frames go
        /// into OUT beside the other parts' under the decomposition's frame numbers, each
        /// written as it is done, and meta.json / frames.pvd describe the whole sequence; once
        /// every part has run, OUT is what one process without --frames would have written.
        #[arg(long, requires = "frames")]
        part: bool,
        /// Frames A:B:S (B exclusive; with --patches a range A:B of the decomposition's frames).
        #[arg(long, value_name = "A:B:S", value_parser = cli::parse_frames)]
        frames: Option<(usize, Option<usize>, usize)>,
        /// Patches per network call.
        #[arg(long, value_name = "B", default_value_t = 8, value_parser = cli::at_least_one)]
        batch: usize,
        /// Sweeps of the relaxation that separates generated points closer than --relax-dist
        /// output spacings (0: none; see docs/pc-upsample.md).
        #[arg(long, value_name = "N", default_value_t = 10)]
        relax_iters: usize,
        /// The distance, in output spacings, below which the relaxation moves two points apart.
        #[arg(long, value_name = "F", default_value_t = 0.5)]
        relax_dist: f32,
        /// How points are handed between patches: seamless (every patch containing a point
        /// contributes, weighted by the point's place in it and the patch's age; the default)
        /// or switch (the paper: the owning patch alone, outputs jump at hand-overs).
        #[arg(long, value_enum, default_value = "seamless")]
        transitions: liquid::points::upsample::blend::Transitions,
        /// Frames over which a patch fades in after its birth and out before its death
        /// (seamless transitions; 0: at once).
        #[arg(long, value_name = "K", default_value_t = 6)]
        fade: usize,
        /// Steady outputs: each output point follows the liquid's local motion (moved, turned
        /// and stretched with its source's neighbourhood) and moves toward the network's answer
        /// only where it is more than TAU output spacings from it, or has left the liquid (more
        /// than 1.25 input spacings from every input point); 0: the network's answer every
        /// frame (docs/pc-upsample.md "Seamless and steady"). A --part restarts it.
        #[arg(long, value_name = "TAU", default_value_t = 2.0)]
        steady: f32,
        /// The fraction of the excess beyond --steady followed per frame, in (0, 1].
        #[arg(long, value_name = "F", default_value_t = 0.5)]
        steady_rate: f32,
        /// The longest correction toward the network's answer per frame, in output spacings
        /// (> 0; `inf`: no limit): a point whose answer moved far glides there over several
        /// frames instead of jumping (a jump: more than 0.5 spacings against the liquid). A
        /// point that has left the liquid moves at least back to 1.25 input spacings from it.
        #[arg(long, value_name = "S", default_value_t = 0.25)]
        steady_step: f32,
        /// Also write .vtp frames and frames.pvd.
        #[arg(long)]
        vtk: bool,
        /// Also write .ply frames: --ply (binary little-endian) or --ply=ascii.
        #[arg(long, value_name = "ENCODING", num_args = 0..=1, require_equals = true, default_missing_value = "binary")]
        ply: Option<liquid::io::ply::PlyEncoding>,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn emit<T: serde::Serialize>(json: bool, s: &T) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
    }
    Ok(())
}

/// Table 1's header (with the patch count) and one row.
fn table(label: &str, patches: usize, t: &LossTerms) -> String {
    format!(
        "| {patches} patches | L_S | L_N | L_M | L_2V | L_2A | L_EV | L_EA |\n|---|---|---|---|---|---|---|---|\n| {label} | {:.4} | {:.4} | {:.3} | {:.3e} | {:.3e} | {:.3e} | {:.3e} |",
        t.l_s, t.l_n, t.l_m, t.l_2v, t.l_2a, t.l_ev, t.l_ea
    )
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    // every command but those that keep their progress (fit's checkpoints, a part's finished
    // frames) writes its files all or nothing
    let whole = !matches!(args.cmd, Cmd::Fit { .. } | Cmd::Run { part: true, .. });
    let outputs = whole.then(liquid::io::OutputGroup::begin);
    let usage = |e: RunError| match e {
        RunError::Usage(m) | RunError::Patch(PatchRunError::Usage(m)) => cli::usage(m),
        other => other.into(),
    };
    let seed = args.common.seed;
    match args.cmd {
        Cmd::Fit {
            pairs,
            val,
            output,
            epochs,
            batch,
            lr,
            decay,
            factor,
            variant,
            gamma,
            mu,
            nu,
            matching,
            width_scale,
            max_steps,
            resume,
            json,
        } => {
            let mut inputs: Vec<&std::path::Path> = pairs.iter().map(|p| p.as_path()).collect();
            inputs.extend(val.as_deref());
            cli::check_outputs(&inputs, &[("-o", &output)])?;
            let o = FitOptions {
                epochs,
                batch,
                lr,
                decay,
                factor,
                variant,
                gamma,
                mu,
                nu,
                matching,
                width_scale,
                max_steps,
                seed,
                resume,
                val,
            };
            let s = up::fit(&pairs, &output, &o).map_err(usage)?;
            let t = s.train.unwrap_or_default();
            log::info!(
                "{} steps ({} epochs, {} patches, {} parameters) in {:.1} s ({:.3} s/step): L {:.4}, L_S {:.4}, L_EV {:.3e}, L_EA {:.3e}, L_M {:.3}{} -> {}",
                s.steps,
                s.epochs,
                s.patches,
                s.parameters,
                s.seconds,
                s.seconds_per_step,
                t.total,
                t.l_s,
                t.l_ev,
                t.l_ea,
                t.l_m,
                s.val.map_or(String::new(), |v| format!(", validation L {:.4}", v.total)),
                output.display()
            );
            emit(json, &s)?;
        }
        Cmd::Eval {
            model,
            pairs,
            batch,
            save,
            plot,
            json,
        } => {
            let outs: Vec<(&str, &std::path::Path)> = [("--save", &save), ("--plot", &plot)]
                .into_iter()
                .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
                .collect();
            cli::check_outputs(&[&model, &pairs], &outs)?;
            let r =
                up::eval(&model, &pairs, batch, save.as_deref(), plot.as_deref()).map_err(usage)?;
            if json {
                emit(true, &r)?;
            } else {
                let label = match r.variant {
                    Variant::Full => "full",
                    Variant::PreviousWork => "previous work",
                };
                println!("{}", table(label, r.patches, &r.terms));
            }
        }
        Cmd::Latent {
            model,
            seq,
            output,
            sequences,
            frames,
            shuffle_frames,
            batch,
            json,
        } => {
            cli::check_outputs(&[&model, &seq], &[("-o", &output)])?;
            let o = up::LatentOptions {
                sequences,
                frames: frames.unwrap_or((0, None, 1)),
                shuffle: shuffle_frames,
                seed,
                batch,
            };
            let s = up::latent(&model, &seq, &output, &o).map_err(usage)?;
            log::info!(
                "latent codes of {} trajectories ({} starting in the surface band) × {} frames × {} features in {:.2} s -> {}",
                s.sequences,
                s.surface_centres,
                s.frames,
                s.features,
                s.seconds,
                output.display()
            );
            emit(json, &s)?;
        }
        Cmd::Run {
            model,
            seq,
            output,
            radius,
            stride,
            band,
            surface_only,
            patches,
            part,
            frames,
            batch,
            relax_iters,
            relax_dist,
            transitions,
            fade,
            steady,
            steady_rate,
            steady_step,
            vtk,
            ply,
            json,
        } => {
            let mut inputs: Vec<&std::path::Path> = vec![&model, &seq];
            inputs.extend(patches.as_deref());
            cli::check_outputs(&inputs, &[("-o", &output)])?;
            if radius.is_some_and(|r| !(r > 0.0))
                || stride.is_some_and(|s| !(s > 0.0))
                || !(band > 0.0)
            {
                return Err(cli::usage("--radius, --stride and --band must be positive"));
            }
            if !(relax_dist.is_finite() && relax_dist >= 0.0) {
                return Err(cli::usage("--relax-dist must be a number ≥ 0"));
            }
            if !(steady.is_finite()
                && steady >= 0.0
                && steady_rate > 0.0
                && steady_rate <= 1.0
                && steady_step > 0.0)
            {
                return Err(cli::usage(
                    "--steady must be a number ≥ 0, --steady-rate in (0, 1] and --steady-step > 0",
                ));
            }
            let o = RunOptions {
                decompose: DecomposeOptions {
                    radius,
                    radius_cells: 3.0,
                    stride,
                    band_cells: band,
                    surface_only,
                    frames: frames.unwrap_or((0, None, 1)),
                    seed,
                    vtk: false,
                },
                patches,
                part,
                batch,
                relax_iters,
                relax_dist,
                vtk,
                ply,
                transitions,
                fade,
                steady,
                steady_rate,
                steady_step,
            };
            let s = up::run(&model, &seq, &output, &o).map_err(usage)?;
            // a model applied at another spacing says so, with the radius it used
            let scaled = if (s.model_scale - 1.0).abs() > 1e-6 {
                format!(
                    "; the model scaled {:.2}x to this spacing, patch radius {:.4}",
                    s.model_scale, s.radius
                )
            } else {
                String::new()
            };
            log::info!(
                "{} frames: {} → {} points ({:.1} patches per frame{scaled}, {} passed through, {} projected back into the tank, {} moved apart), {:.2} s ({:.2} s network, {:.0} points/s) -> {}",
                s.frames,
                s.input_points,
                s.output_points,
                s.mean_patches,
                s.passed_through,
                s.projected,
                s.relaxed,
                s.seconds,
                s.network_seconds,
                s.points_per_second,
                output.display()
            );
            emit(json, &s)?;
        }
    }
    if let Some(g) = outputs {
        g.commit()?;
    }
    Ok(())
}

liquid::tool_main!(TOOL, Args, run, before = liquid::nn::keep_freed_memory());
