//! `sph-sim`: an IISPH liquid simulator writing particle sequences.

use anyhow::Context;
use clap::{Args as ClapArgs, Parser, Subcommand};
use liquid::cli::{self, CommonArgs, VtkArgs};
use liquid::sph::{self, sweep::Sweep, OutputOptions, Scene, SimOptions, StepStats};
use std::path::PathBuf;

const TOOL: &str = "sph-sim";

/// An IISPH liquid simulator (Ihmsen et al. 2014, Akinci et al. 2012 boundaries) in 2D and 3D.
///
/// Runs a built-in scene (see `sph-sim scenes`) or a JSON scene file and writes a sequence
/// directory: frame_%05d.npz (pos, vel, rho, p, id) at exact times k/fps plus meta.json; with
/// --vtk also .vtp frames and frames.pvd for ParaView, with --ply PLY frames (binary, or --ply=ascii). Scene
/// parameters are normalised α ∈ [0, 1] (`--param drop_x=0.3`), mapped to the documented
/// physical ranges. A run that blows up stops with the time and the cause, keeping its frames.
#[derive(Debug, Parser)]
#[command(name = "sph-sim", version, args_conflicts_with_subcommands = true, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    solver: SolverArgs,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  sph-sim --scene dam-break-2d --spacing 0.002 --duration 0.5 --fps 100 -o runs/db2d
  sph-sim --scene drop-3d --param drop_x=0.3 --param drop_size=0.7 --spacing 0.02 -o runs/drop
  sph-sim --scene-file my_scene.json -o runs/mine --vtk
  sph-sim sweep sweep.json --index 17 -o runs/sweep
  sph-sim scenes
  # another solver's particle files (SPlisHSPlasH, DualSPHysics, ParaView) as a sequence
  sph-sim import vtk/ParticleData_Fluid_*.vtk --fps 25 --spacing 0.02 -o runs/imported
  sph-sim import paraview/series.pvd --spacing 0.02 -o runs/from-paraview";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run entry --index of a parameter sweep (all entries, one after the other, without it)
    /// into OUT/run_%05d.
    Sweep {
        /// The sweep file (preset, spacing, duration, fps, parameter grid).
        sweep: PathBuf,
        /// The entry to run (0-based; entries enumerate the grid, first parameter slowest).
        #[arg(long)]
        index: Option<usize>,
        #[command(flatten)]
        out: OutArgs,
        #[command(flatten)]
        solver: SolverArgs,
    },
    /// List the built-in scenes and their parameters.
    Scenes,
    /// Convert another solver's particle files (one per frame: .vtk legacy, .vtp, .vtu, or
    /// .npz/.npy/.ply; or one .pvd series of them) into a sequence directory; frames in the
    /// order of the number in their names (a .pvd: of its timesteps); velocity, density,
    /// pressure and id taken from arrays of the usual names. XML files as ParaView writes them
    /// by default (zlib or LZ4 compressed, appended raw or base64 data) are read.
    Import {
        /// The frame files (a shell glob is fine: they are put in numeric order), or one .pvd.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Frames per second of the series (1 / time between frames); a .pvd with evenly
        /// spaced timesteps gives it.
        #[arg(long)]
        fps: Option<f64>,
        /// The particle spacing (rest distance) of the simulation, in its length unit.
        #[arg(long)]
        spacing: f64,
        /// The dimension: 3, or 2 for clouds in the z = const plane (x and y are kept).
        #[arg(long, default_value_t = 3)]
        dim: usize,
        /// Output sequence directory.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Also write .vtp frames and frames.pvd.
        #[arg(long)]
        vtk: bool,
    },
}

#[derive(Debug, ClapArgs)]
struct OutArgs {
    /// Output sequence directory.
    #[arg(short, long, value_name = "DIR")]
    output: Option<PathBuf>,
    #[command(flatten)]
    vtk: VtkArgs,
    /// Also write each frame as .ply: --ply (binary little-endian) or --ply=ascii.
    #[arg(long, value_name = "ENCODING", num_args = 0..=1, require_equals = true, default_missing_value = "binary")]
    ply: Option<liquid::io::ply::PlyEncoding>,
    /// Continue the run in OUT from its last complete frame, giving the bytes of an
    /// uninterrupted run (a longer --duration extends it; nothing in OUT: a fresh run).
    #[arg(long)]
    resume: bool,
}

#[derive(Debug, ClapArgs)]
struct RunArgs {
    /// Built-in scene (see `sph-sim scenes`).
    #[arg(long, conflicts_with = "scene_file", help_heading = "Scene")]
    scene: Option<String>,
    /// JSON scene file (schema: docs/sph-sim.md).
    #[arg(long, value_name = "FILE", help_heading = "Scene")]
    scene_file: Option<PathBuf>,
    /// Scene parameter as NAME=ALPHA with ALPHA in [0, 1] (repeatable).
    #[arg(long = "param", value_name = "NAME=ALPHA", value_parser = parse_param, help_heading = "Scene")]
    params: Vec<(String, f64)>,
    /// Particle spacing 2r in metres (default: the preset's).
    #[arg(long, value_name = "M", help_heading = "Scene")]
    spacing: Option<f64>,
    /// Simulated time in seconds (default: the scene's).
    #[arg(long, value_name = "S", help_heading = "Scene")]
    duration: Option<f64>,
    /// Output frames per second (default: the scene's).
    #[arg(long, help_heading = "Scene")]
    fps: Option<f64>,
    /// Spacing of the wall and obstacle samples in particle radii r, 0.5 to 2 (default: the
    /// scene's, 2; 1.3 samples the walls about as densely as SPlisHSPlasH's Poisson disks).
    #[arg(long, value_name = "R", help_heading = "Scene")]
    boundary_spacing: Option<f64>,
    #[command(flatten)]
    out: OutArgs,
}

#[derive(Debug, Clone, ClapArgs)]
struct SolverArgs {
    /// Pressure solver: `iisph` (implicit incompressible SPH) or `dfsph` (divergence-free SPH:
    /// a divergence solve each step beside the density solve; docs/sph-sim.md).
    #[arg(long, value_enum, default_value_t = sph::Method::Iisph, help_heading = "Solver")]
    solver: sph::Method,
    /// Iterate the pressure solve until the mean density error is below this many percent.
    #[arg(
        long,
        default_value_t = 0.1,
        value_name = "PERCENT",
        help_heading = "Solver"
    )]
    max_density_error: f64,
    /// CFL factor λ in Δt = λ·2r/v_max.
    #[arg(long, default_value_t = 0.4, help_heading = "Solver")]
    cfl: f64,
    /// Largest time step (s).
    #[arg(
        long,
        default_value_t = 5e-3,
        value_name = "S",
        help_heading = "Solver"
    )]
    dt_max: f64,
    /// Maximum pressure iterations per step.
    #[arg(long, default_value_t = 100, help_heading = "Solver")]
    max_iterations: usize,
    /// A particle faster than this (m/s) means the run blew up.
    #[arg(
        long,
        default_value_t = 100.0,
        value_name = "M/S",
        help_heading = "Solver"
    )]
    max_speed: f64,
}

fn parse_param(s: &str) -> Result<(String, f64), String> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| format!("'{s}' is not NAME=ALPHA"))?;
    let v: f64 = v
        .trim()
        .parse()
        .map_err(|_| format!("'{v}' in '{s}' is not a number"))?;
    Ok((k.trim().to_string(), v))
}

impl SolverArgs {
    fn options(&self) -> anyhow::Result<SimOptions> {
        if !(self.max_density_error > 0.0
            && self.cfl > 0.0
            && self.dt_max > 0.0
            && self.max_speed > 0.0)
        {
            return Err(cli::usage(
                "--max-density-error, --cfl, --dt-max and --max-speed must be positive",
            ));
        }
        let mut o = SimOptions {
            method: self.solver,
            max_density_error: self.max_density_error / 100.0,
            cfl: self.cfl,
            dt_max: self.dt_max,
            max_speed: self.max_speed,
            ..Default::default()
        };
        o.max_iterations = self.max_iterations.max(o.min_iterations);
        o.dt_min = o.dt_min.min(self.dt_max);
        Ok(o)
    }
}

/// Progress bar over frames with time, speed, iterations and density error.
struct Progress {
    bar: indicatif::ProgressBar,
    steps: u64,
    clock: std::time::Instant,
}

impl sph::Observer for Progress {
    fn step(&mut self, time: f64, st: &StepStats) {
        self.steps += 1;
        if self.steps.is_multiple_of(10) {
            let sps = self.steps as f64 / self.clock.elapsed().as_secs_f64().max(1e-9);
            self.bar.set_message(format!(
                "t={time:.3}s {sps:.0} steps/s {} it, err {:.3}%",
                st.iterations,
                100.0 * st.density_error
            ));
        }
    }
    fn frame(&mut self, k: usize) {
        self.bar.set_position(k as u64 + 1);
    }
}

/// Runs one scene; `file` is the scene file it came from, named in the scene's errors.
fn run_one(
    scene: &Scene,
    opts: &SimOptions,
    out: &OutArgs,
    file: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let dir = out
        .output
        .as_ref()
        .ok_or_else(|| cli::usage("an output directory is required: -o DIR"))?;
    let mut obs = Progress {
        bar: cli::progress(sph::frame_count(scene) as u64, "frames"),
        steps: 0,
        clock: std::time::Instant::now(),
    };
    let output = OutputOptions {
        vtk: out.vtk.vtk,
        ply: out.ply,
        resume: out.resume,
    };
    let s = sph::run_to_dir(scene, opts, dir, output, &mut obs).map_err(|e| match (e, file) {
        (sph::SimError::Scene(e), Some(f)) => anyhow::anyhow!("{}: {e}", f.display()),
        (e, _) => e.into(),
    })?;
    obs.bar.finish_and_clear();
    log::info!(
        "{}: {} fluid + {} boundary particles, {} frames, {} steps ({:.1} ms/step), {:.2} iterations/step, mean density error {:.4}%",
        dir.display(), s.fluid, s.boundary, s.frames_written, s.steps, s.ms_per_step(), s.mean_iterations, 100.0 * s.mean_density_error
    );
    if opts.method == sph::Method::Dfsph {
        log::info!(
            "{}: {:.2} divergence-solve iterations/step",
            dir.display(),
            s.mean_divergence_iterations
        );
    }
    if s.flow != Default::default() {
        log::info!(
            "{}: emitters added {} particles ({} sites blocked), sinks removed {}; {} fluid particles at the end",
            dir.display(), s.flow.emitted, s.flow.blocked, s.flow.removed, s.final_fluid
        );
    }
    Ok(())
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    match args.cmd {
        Some(Cmd::Scenes) => {
            for p in sph::PRESETS {
                println!("{:<20} {} (default spacing {} m)", p.name, p.doc, p.spacing);
                for q in p.params {
                    println!(
                        "    --param {}=ALPHA   {}: α 0 → {}, α 1 → {} (default α = {})",
                        q.name, q.doc, q.lo, q.hi, q.default_alpha
                    );
                }
            }
            Ok(())
        }
        Some(Cmd::Import {
            files,
            fps,
            spacing,
            dim,
            output,
            vtk,
        }) => {
            let inputs: Vec<&std::path::Path> = files.iter().map(|f| f.as_path()).collect();
            cli::check_outputs(&inputs, &[("-o", &output)])?;
            let is_pvd = files
                .iter()
                .any(|f| f.extension().is_some_and(|e| e.eq_ignore_ascii_case("pvd")));
            if fps.is_none() && !is_pvd {
                return Err(cli::usage(
                    "--fps is needed (only a .pvd series says when its frames are)",
                ));
            }
            if !(fps.is_none_or(|f| f > 0.0 && f.is_finite())
                && spacing > 0.0
                && spacing.is_finite())
            {
                return Err(cli::usage("--fps and --spacing must be positive"));
            }
            if dim != 2 && dim != 3 {
                return Err(cli::usage("--dim must be 2 or 3"));
            }
            let bar = cli::progress(files.len() as u64, "frames");
            let s = cli::all_or_nothing(|| {
                Ok(liquid::io::import::import_series(
                    &files,
                    &output,
                    dim,
                    fps.map(|f| 1.0 / f),
                    spacing,
                    vtk,
                    |k| bar.set_position(k as u64),
                )?)
            })?;
            bar.finish_and_clear();
            log::info!(
                "{} frames ({} particles in the first, {:.6} s apart) -> {}",
                s.frames,
                s.particles_first,
                s.dt,
                output.display()
            );
            Ok(())
        }
        Some(Cmd::Sweep {
            sweep,
            index,
            out,
            solver,
        }) => {
            let base = out
                .output
                .clone()
                .ok_or_else(|| cli::usage("an output directory is required: -o DIR"))?;
            let sw: Sweep = liquid::io::read_json(&sweep)?;
            let n = sw.count().with_context(|| sweep.display().to_string())?;
            // the runs are written into OUT/run_%05d: none of them may be or hold the sweep file
            let holder = liquid::io::outputs::entry_holding(&base, &sweep);
            if let Some(i) = holder.as_deref().and_then(|h| h.strip_prefix("run_")) {
                if let Ok(i) = i.parse::<usize>() {
                    if i < n && index.is_none_or(|j| j == i) {
                        cli::check_outputs(&[&sweep], &[("-o", &base.join(Sweep::run_name(i)))])?;
                    }
                }
            }
            let opts = solver.options()?;
            let indices: Vec<usize> = match index {
                Some(i) => vec![i],
                None => (0..n).collect(),
            };
            for i in indices {
                let scene = sw.scene(i).with_context(|| sweep.display().to_string())?;
                // a scene the sweep makes wrong is the sweep file's error
                scene
                    .validate()
                    .with_context(|| format!("{} (entry {i})", sweep.display()))?;
                liquid::io::create_dir_all(&base)?;
                let o = OutArgs {
                    output: Some(base.join(Sweep::run_name(i))),
                    vtk: out.vtk,
                    ply: out.ply,
                    resume: out.resume,
                };
                let entry = std::path::PathBuf::from(format!("{} (entry {i})", sweep.display()));
                run_one(&scene, &opts, &o, Some(&entry))?;
            }
            Ok(())
        }
        None => {
            let r = args.run;
            if let (Some(f), Some(o)) = (&r.scene_file, &r.out.output) {
                cli::check_outputs(&[f], &[("-o", o)])?;
            }
            let mut scene =
                match (&r.scene, &r.scene_file) {
                    (Some(name), None) => sph::preset(name)?.scene(&r.params, r.spacing)?,
                    (None, Some(f)) => {
                        if !r.params.is_empty() {
                            return Err(cli::usage("--param applies to built-in scenes only"));
                        }
                        let mut s: Scene = liquid::io::read_json(f)?;
                        if let Some(sp) = r.spacing {
                            s.particle_radius = sp / 2.0;
                        }
                        s
                    }
                    _ => return Err(cli::usage(
                        "give a scene: --scene NAME (see `sph-sim scenes`) or --scene-file FILE",
                    )),
                };
            if let Some(d) = r.duration {
                scene.duration = d;
            }
            if let Some(f) = r.fps {
                scene.fps = f;
            }
            if let Some(b) = r.boundary_spacing {
                scene.boundary_spacing = b;
            }
            if let Some(f) = &r.scene_file {
                scene.validate().with_context(|| f.display().to_string())?;
            }
            run_one(
                &scene,
                &args.solver.options()?,
                &r.out,
                r.scene_file.as_deref(),
            )
        }
    }
}

liquid::tool_main!(TOOL, Args, run);
