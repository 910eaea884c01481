//! SPH liquid simulation: kernels, scenes, the IISPH solver, and the driver that turns a scene
//! into a sequence of frames at exact output times.

pub mod iisph;
pub mod kernel;
pub mod scene;
pub mod sweep;

pub use iisph::{Iisph, SolverError, SolverParams, StepStats};
pub use scene::{preset, Scene, SceneError, PRESETS};

use crate::io::sequence::{list_frames, Meta, Sequence, SequenceWriter};
use crate::io::IoError;
use crate::particles::Particles;
use std::path::Path;

/// Solver options that are not part of the scene.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Mean density error to iterate down to, as a fraction (0.001 = 0.1%).
    pub max_density_error: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    pub omega: f64,
    /// CFL factor λ (Δt = λ·2r/v_max).
    pub cfl: f64,
    pub dt_min: f64,
    pub dt_max: f64,
    /// Speed bound (m/s) above which the run counts as blown up.
    pub max_speed: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            max_density_error: 0.001,
            min_iterations: 2,
            max_iterations: 100,
            omega: 0.5,
            cfl: 0.4,
            dt_min: 1e-5,
            dt_max: 5e-3,
            max_speed: 100.0,
        }
    }
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("{0} (frames up to t = {1:.5} s are kept)")]
    Solver(SolverError, f64),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}")]
    Resume(String),
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub fluid: usize,
    pub boundary: usize,
    pub frames_written: usize,
    pub steps: u64,
    pub mean_iterations: f64,
    /// Mean over steps of the solver's final mean density error (fraction).
    pub mean_density_error: f64,
    pub max_density_error: f64,
    pub seconds: f64,
}

impl RunSummary {
    pub fn ms_per_step(&self) -> f64 {
        1e3 * self.seconds / self.steps.max(1) as f64
    }
}

/// Number of output frames of a scene: t = 0, 1/fps, … ≤ duration.
pub fn frame_count(scene: &Scene) -> usize {
    (scene.duration * scene.fps + 1e-9).floor() as usize + 1
}

pub(crate) fn solver_params<const D: usize>(scene: &Scene, o: &SimOptions) -> SolverParams<D> {
    let g = scene.gravity();
    SolverParams {
        r: scene.particle_radius as f32,
        rho0: scene.rho0 as f32,
        nu: scene.viscosity as f32,
        xsph: scene.xsph as f32,
        gravity: std::array::from_fn(|a| g[a] as f32),
        max_density_error: o.max_density_error as f32,
        min_iterations: o.min_iterations,
        max_iterations: o.max_iterations,
        omega: o.omega as f32,
        cfl: o.cfl as f32,
        dt_min: o.dt_min as f32,
        dt_max: o.dt_max as f32,
        v_limit: o.max_speed as f32,
        domain: (
            std::array::from_fn(|a| scene.domain.min[a] as f32),
            std::array::from_fn(|a| scene.domain.max[a] as f32),
        ),
    }
}

/// Progress reports of a run.
pub trait Observer {
    /// After each step (simulated time, step statistics).
    fn step(&mut self, _time: f64, _stats: &StepStats) {}
    /// After frame `k` has been written.
    fn frame(&mut self, _k: usize) {}
}

impl Observer for () {}

/// Simulates `scene`, calling `out(k, frame)` for every output frame from `first` on.
/// `start` is the state to continue from (resume) or `None` to sample the scene.
pub fn simulate<const D: usize>(
    scene: &Scene,
    opts: &SimOptions,
    start: Option<(usize, Particles<D>)>,
    obs: &mut dyn Observer,
    out: &mut dyn FnMut(usize, &Particles<D>) -> Result<(), IoError>,
) -> Result<RunSummary, SimError> {
    simulate_sampled(scene, scene.sample::<D>()?, opts, start, obs, out)
}

fn simulate_sampled<const D: usize>(
    scene: &Scene,
    sampled: scene::Sampled<D>,
    opts: &SimOptions,
    start: Option<(usize, Particles<D>)>,
    obs: &mut dyn Observer,
    out: &mut dyn FnMut(usize, &Particles<D>) -> Result<(), IoError>,
) -> Result<RunSummary, SimError> {
    let prm = solver_params::<D>(scene, opts);
    let (first, mut solver) = match start {
        None => {
            let n = sampled.pos.len();
            let s = Iisph::new(
                prm,
                sampled.pos,
                sampled.vel,
                (0..n as i64).collect(),
                vec![0.0; n],
                sampled.boundary,
                0.0,
            );
            (0, s)
        }
        Some((k, p)) => {
            let n = p.len();
            let id = p.id.clone().unwrap_or_else(|| (0..n as i64).collect());
            let press = p.p.clone().unwrap_or_else(|| vec![0.0; n]);
            let s = Iisph::new(
                prm,
                p.pos,
                p.vel,
                id,
                press,
                sampled.boundary,
                k as f64 / scene.fps,
            );
            (k + 1, s)
        }
    };
    let mut sum = RunSummary {
        fluid: solver.len(),
        boundary: solver.num_boundary(),
        ..Default::default()
    };
    let clock = std::time::Instant::now();
    if first == 0 {
        out(0, &solver.frame())?;
        obs.frame(0);
        sum.frames_written += 1;
    }
    let n_frames = frame_count(scene);
    let (mut it_sum, mut err_sum) = (0usize, 0f64);
    for k in first.max(1)..n_frames {
        let t_frame = k as f64 / scene.fps;
        while solver.time() < t_frame - 1e-12 {
            let st = solver
                .step(t_frame - solver.time())
                .map_err(|e| SimError::Solver(e, (k - 1) as f64 / scene.fps))?;
            sum.steps += 1;
            it_sum += st.iterations;
            err_sum += st.density_error as f64;
            sum.max_density_error = sum.max_density_error.max(st.density_error as f64);
            obs.step(solver.time(), &st);
        }
        out(k, &solver.frame())?;
        obs.frame(k);
        sum.frames_written += 1;
    }
    sum.seconds = clock.elapsed().as_secs_f64();
    sum.mean_iterations = it_sum as f64 / sum.steps.max(1) as f64;
    sum.mean_density_error = err_sum / sum.steps.max(1) as f64;
    Ok(sum)
}

/// Output choices for [`run_to_dir`].
#[derive(Debug, Clone, Copy, Default)]
pub struct OutputOptions {
    pub vtk: bool,
    pub ply: Option<crate::io::ply::PlyEncoding>,
    /// Continue the run already in the directory from its last frame.
    pub resume: bool,
}

/// Runs `scene` into the sequence directory `dir` (frames + meta.json, optionally .vtp/.pvd and
/// .ply). With `resume`, continues from the last frame in `dir`, which must have been made with
/// the same scene.
pub fn run_to_dir(
    scene: &Scene,
    opts: &SimOptions,
    dir: &Path,
    output: OutputOptions,
    obs: &mut dyn Observer,
) -> Result<RunSummary, SimError> {
    scene.validate()?;
    match scene.dim {
        2 => run_dim::<2>(scene, opts, dir, output, obs),
        _ => run_dim::<3>(scene, opts, dir, output, obs),
    }
}

fn scene_json(scene: &Scene) -> serde_json::Value {
    serde_json::to_value(scene).expect("scenes serialise")
}

fn run_dim<const D: usize>(
    scene: &Scene,
    opts: &SimOptions,
    dir: &Path,
    output: OutputOptions,
    obs: &mut dyn Observer,
) -> Result<RunSummary, SimError> {
    // sample first: an invalid scene fails before anything is written
    let sampled = scene.sample::<D>()?;
    let start = if output.resume && dir.join("meta.json").is_file() && list_frames(dir).is_ok() {
        let seq = Sequence::open(dir)?;
        // the same scene, except that a resumed run may be longer
        let stored = seq
            .meta()
            .scene
            .get("scene")
            .cloned()
            .and_then(|v| serde_json::from_value::<Scene>(v).ok());
        if stored
            .map(|s| Scene {
                duration: scene.duration,
                ..s
            })
            .as_ref()
            != Some(scene)
        {
            return Err(SimError::Resume(format!(
                "{}: the run there was made with a different scene or spacing; remove it or drop --resume",
                dir.display()
            )));
        }
        let k = seq.len() - 1;
        match seq.read(k)?.into_dim::<D>() {
            Some(p) => Some((k, p)),
            None => {
                return Err(SimError::Resume(format!(
                    "{}: frame dimension differs from the scene",
                    dir.display()
                )))
            }
        }
    } else {
        crate::io::sequence::remove_sequence_files(dir)?;
        None
    };
    let r = scene.particle_radius;
    let mut meta = Meta::new(
        "sph-sim",
        scene.dim,
        1.0 / scene.fps,
        2.0 * r,
        scene.domain.min.clone(),
        scene.domain.max.clone(),
    );
    meta.alpha = scene.alpha.clone();
    meta.scene.insert("scene".into(), scene_json(scene));
    let mut w = SequenceWriter::create(dir, meta, output.vtk)?.with_ply(output.ply);
    if let Some((k, _)) = &start {
        w.resume_from(*k)?;
    }
    let mut out = |k: usize, p: &Particles<D>| w.write(k, p).map(|_| ());
    simulate_sampled::<D>(scene, sampled, opts, start, obs, &mut out)
}
