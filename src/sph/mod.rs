//! SPH liquid simulation: kernels, scenes, the IISPH solver, and the driver that turns a scene
//! into a sequence of frames at exact output times.

pub mod emit;
pub mod iisph;
pub mod kernel;
pub mod scene;
pub mod sweep;

pub use iisph::{Iisph, Method, SolverError, SolverParams, StepStats};
pub use scene::{preset, Scene, SceneError, PRESETS};

use crate::io::sequence::{list_frames, Meta, Sequence, SequenceWriter, SolverState};
use crate::io::IoError;
use crate::particles::Particles;
use std::path::Path;

/// Solver options that are not part of the scene.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// The pressure solver.
    pub method: Method,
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
            method: Method::Iisph,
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
    /// Mean divergence-solve iterations per step (DFSPH; 0 for IISPH).
    pub mean_divergence_iterations: f64,
    /// Mean over steps of the solver's final mean density error (fraction).
    pub mean_density_error: f64,
    pub max_density_error: f64,
    pub seconds: f64,
    /// What emitters and sinks did in this run (since the resume point when resumed).
    pub flow: emit::FlowCounts,
    /// Fluid particles at the end.
    pub final_fluid: usize,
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
        method: o.method,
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

/// Where a resumed run continues: frame `k` as written, and the solver state saved with it
/// (without one the continuation is close to, not the bytes of, an uninterrupted run).
pub struct Start<const D: usize> {
    pub k: usize,
    pub frame: Particles<D>,
    pub state: Option<SolverState>,
}

/// Simulates `scene`, calling `out(k, frame, state)` for every output frame from `first` on.
/// `start` is the state to continue from (resume) or `None` to sample the scene.
pub fn simulate<const D: usize>(
    scene: &Scene,
    opts: &SimOptions,
    start: Option<Start<D>>,
    obs: &mut dyn Observer,
    out: &mut FrameOut<'_, D>,
) -> Result<RunSummary, SimError> {
    simulate_sampled(scene, scene.sample::<D>()?, opts, start, obs, out)
}

/// What receives each frame and the solver state after it.
pub type FrameOut<'a, const D: usize> =
    dyn FnMut(usize, &Particles<D>, &SolverState) -> Result<(), IoError> + 'a;

/// The frame's particles in the order of `order` (the solver's internal order when it was
/// saved); `None` unless `order` is a permutation of the frame's ids.
fn in_saved_order<const D: usize>(p: Particles<D>, order: &[i64]) -> Option<Particles<D>> {
    let id = p.id.as_ref()?;
    if order.len() != id.len() {
        return None;
    }
    let at: std::collections::HashMap<i64, usize> =
        id.iter().enumerate().map(|(i, &v)| (v, i)).collect();
    let mut seen = vec![false; id.len()];
    let mut idx = Vec::with_capacity(order.len());
    for v in order {
        let i = *at.get(v)?;
        if std::mem::replace(&mut seen[i], true) {
            return None;
        }
        idx.push(i);
    }
    let pick = |v: &Option<Vec<f32>>| v.as_ref().map(|v| idx.iter().map(|&i| v[i]).collect());
    Some(Particles {
        pos: idx.iter().map(|&i| p.pos[i]).collect(),
        vel: idx.iter().map(|&i| p.vel[i]).collect(),
        rho: pick(&p.rho),
        p: pick(&p.p),
        id: Some(order.to_vec()),
        source: None,
        branch: None,
        patch: None,
    })
}

fn simulate_sampled<const D: usize>(
    scene: &Scene,
    sampled: scene::Sampled<D>,
    opts: &SimOptions,
    start: Option<Start<D>>,
    obs: &mut dyn Observer,
    out: &mut FrameOut<'_, D>,
) -> Result<RunSummary, SimError> {
    let prm = solver_params::<D>(scene, opts);
    let (first, mut solver, mut flow) = match start {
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
            (0, s, emit::Flow::new(scene, n as i64))
        }
        Some(Start { k, frame, state }) => {
            let n = frame.len();
            let id = frame.id.clone().unwrap_or_else(|| (0..n as i64).collect());
            let press = frame.p.clone().unwrap_or_else(|| vec![0.0; n]);
            let next_free = id.iter().max().map_or(0, |m| m + 1);
            let mut flow = emit::Flow::new(scene, next_free);
            let (time, steps) = match &state {
                Some(st) => {
                    flow.next_id = st.next_id.unwrap_or(next_free);
                    for (l, &v) in flow.layers.iter_mut().zip(&st.layers) {
                        *l = v as u64;
                    }
                    for &[id, e, layer, site] in &st.kinematic {
                        flow.kinematic
                            .insert(id, (e as usize, layer as u64, site as usize));
                    }
                    (st.time, st.steps)
                }
                None => (k as f64 / scene.fps, 0),
            };
            if state.is_none() {
                // an older state-less run: the layers due by now count as emitted
                let t = time;
                for (l, e) in flow.layers.iter_mut().zip(&scene.emitters) {
                    let tau = 2.0 * scene.particle_radius / e.speed;
                    *l = if t >= e.start {
                        ((t - e.start) / tau).floor() as u64 + 1
                    } else {
                        0
                    };
                }
            }
            let s = Iisph::new(prm, frame.pos, frame.vel, id, press, sampled.boundary, time)
                .with_steps(steps);
            (k + 1, s, flow)
        }
    };
    let mut sum = RunSummary {
        fluid: solver.len(),
        boundary: solver.num_boundary(),
        ..Default::default()
    };
    let clock = std::time::Instant::now();
    let state = |s: &Iisph<D>, f: &emit::Flow<D>, k: usize| {
        let mut kinematic: Vec<[i64; 4]> = f
            .kinematic
            .iter()
            .map(|(&id, &(e, l, j))| [id, e as i64, l as i64, j as i64])
            .collect();
        kinematic.sort_unstable();
        SolverState {
            frame: k,
            time: s.time(),
            steps: s.steps(),
            order: s.ids().to_vec(),
            next_id: Some(f.next_id),
            layers: f.layers.iter().map(|&l| l as i64).collect(),
            kinematic,
        }
    };
    if first == 0 {
        flow.apply(&mut solver);
        let f = solver.frame();
        out(0, &f, &state(&solver, &flow, 0))?;
        obs.frame(0);
        sum.frames_written += 1;
    }
    let n_frames = frame_count(scene);
    let (mut it_sum, mut div_sum, mut err_sum) = (0usize, 0usize, 0f64);
    for k in first.max(1)..n_frames {
        let t_frame = k as f64 / scene.fps;
        while solver.time() < t_frame - 1e-12 {
            let st = solver
                .step(t_frame - solver.time())
                .map_err(|e| SimError::Solver(e, (k - 1) as f64 / scene.fps))?;
            sum.steps += 1;
            it_sum += st.iterations;
            div_sum += st.divergence_iterations;
            err_sum += st.density_error as f64;
            sum.max_density_error = sum.max_density_error.max(st.density_error as f64);
            flow.apply(&mut solver);
            obs.step(solver.time(), &st);
        }
        let f = solver.frame();
        out(k, &f, &state(&solver, &flow, k))?;
        obs.frame(k);
        sum.frames_written += 1;
    }
    sum.flow = flow.counts;
    sum.final_fluid = solver.len();
    sum.seconds = clock.elapsed().as_secs_f64();
    sum.mean_iterations = it_sum as f64 / sum.steps.max(1) as f64;
    sum.mean_divergence_iterations = div_sum as f64 / sum.steps.max(1) as f64;
    sum.mean_density_error = err_sum / sum.steps.max(1) as f64;
    Ok(sum)
}

/// The scene's geometry beside the frames (with `--vtk`).
pub const GEOMETRY_FILE: &str = "geometry.vtp";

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
    let start = if output.resume {
        resume_point::<D>(scene, dir)?
    } else {
        None
    };
    if start.is_none() {
        crate::io::sequence::remove_sequence_files(dir)?;
    }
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
    if output.vtk {
        // the tank, obstacles, emitters and sinks beside the liquid in ParaView
        crate::io::create_dir_all(dir)?;
        let (mesh, kind) = scene.geometry();
        crate::io::vtk::write_labelled_mesh_vtp(
            &dir.join(GEOMETRY_FILE),
            &mesh,
            &[("kind", kind)],
        )?;
        meta.scene.insert(
            "geometry".into(),
            serde_json::json!({"file": GEOMETRY_FILE, "kind": scene::GEOMETRY_KINDS}),
        );
    }
    let mut w = SequenceWriter::create(dir, meta, output.vtk)?.with_ply(output.ply);
    if let Some(s) = &start {
        w.resume_from(s.k)?;
    }
    // the state after the frame: a kill between the two leaves the state of the frame before,
    // from which the rerun rewrites the same frame
    let mut out = |k: usize, p: &Particles<D>, st: &SolverState| {
        w.write(k, p)?;
        crate::io::sequence::write_solver_state(dir, st)
    };
    simulate_sampled::<D>(scene, sampled, opts, start, obs, &mut out)
}

/// Where `--resume` continues the run in `dir`: `None` (start afresh) when there is nothing to
/// continue (no directory, or no meta.json and no frames); an error when what is there cannot
/// be continued (frames without meta.json, a gap, another scene, a longer stored run).
fn resume_point<const D: usize>(scene: &Scene, dir: &Path) -> Result<Option<Start<D>>, SimError> {
    let refuse = |why: String| {
        Err(SimError::Resume(format!(
            "{}: {why}; remove it or drop --resume",
            dir.display()
        )))
    };
    let has_meta = dir.join("meta.json").is_file();
    let frames = match list_frames(dir) {
        Ok(f) => f,
        Err(IoError::Format { ref msg, .. })
            if msg.starts_with("no frame_") || msg == "no such directory" =>
        {
            Vec::new()
        }
        Err(e) => return refuse(format!("cannot resume: {}", error_text(&e))),
    };
    if !has_meta {
        if frames.is_empty() {
            return Ok(None);
        }
        let n = frames.len();
        return refuse(format!(
            "has {n} frame file{} but no meta.json, so no run of this scene to continue",
            if n == 1 { "" } else { "s" }
        ));
    }
    let seq = Sequence::open(dir)?;
    // the same scene, except that a resumed run may be longer
    let stored = seq
        .meta()
        .scene
        .get("scene")
        .cloned()
        .and_then(|v| serde_json::from_value::<Scene>(v).ok());
    let Some(stored) = stored else {
        return refuse("the run there was not made by sph-sim".into());
    };
    if (Scene {
        duration: scene.duration,
        ..stored.clone()
    }) != *scene
    {
        return refuse("the run there was made with a different scene or spacing".into());
    }
    if stored.duration > scene.duration {
        return refuse(format!(
            "the run there is longer ({} s, {} frames) than --duration {} s ({} frames)",
            stored.duration,
            frame_count(&stored),
            scene.duration,
            frame_count(scene)
        ));
    }
    if frames.is_empty() {
        return Ok(None);
    }
    let last = frames.len() - 1;
    let state = crate::io::sequence::read_solver_state(dir)?;
    let state_path = dir.join(crate::io::sequence::SOLVER_STATE);
    let (k, state) = match state {
        Some(st) if st.frame <= last => (st.frame, Some(st)),
        Some(st) => {
            return refuse(format!(
                "{} is of frame {}, but the last frame is {last}",
                state_path.display(),
                st.frame
            ))
        }
        None => {
            log::warn!(
                "{}: no {}: continuing from frame {last} close to, not exactly as, an uninterrupted run",
                dir.display(),
                crate::io::sequence::SOLVER_STATE
            );
            (last, None)
        }
    };
    let Some(frame) = seq.read(k)?.into_dim::<D>() else {
        return refuse("the frame dimension differs from the scene's".into());
    };
    let frame = match &state {
        Some(st) => match in_saved_order(frame, &st.order) {
            Some(f) => f,
            None => {
                return refuse(format!(
                    "{} does not hold the ids of {}",
                    state_path.display(),
                    crate::io::sequence::frame_name(k)
                ))
            }
        },
        None => frame,
    };
    Ok(Some(Start { k, frame, state }))
}

/// An I/O error's message without its path (the caller names the directory).
fn error_text(e: &IoError) -> String {
    match e {
        IoError::Format { msg, .. } => msg.clone(),
        other => other.to_string(),
    }
}
