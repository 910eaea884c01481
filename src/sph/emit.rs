//! Inflow and outflow: the scene's emitters add layers of particles at the spacing, its sinks
//! remove the particles that reach them. Applied after every solver step (and once at t = 0).
//!
//! Emitter `e` emits layer k at t_k = start + k·τ, τ = spacing / speed: one particle per site of
//! the inlet's lattice (the cross-section in whole spacings), placed where a particle emitted at
//! t_k would be now, `center + normal · speed · (t − t_k)`. For three layers' travel the emitted
//! particles are kinematic (position and velocity prescribed each step, so the pressure solve
//! cannot push them back through the inlet and the layers keep their spacing); then they are
//! released into the flow. The inflow is therefore exactly ρ0 · spacing^D per site per τ. A site
//! that another particle is closer to than half a spacing is skipped for that layer (counted as
//! blocked), so that emission never makes overlapping particles.

use super::scene::{Emitter, Scene};
use super::Iisph;
use crate::spatial::CellGrid;
use std::collections::HashMap;

/// Layers an emitted particle stays kinematic for.
pub const KINEMATIC_LAYERS: f64 = 3.0;

struct Inlet<const D: usize> {
    axis: usize,
    sign: f64,
    plane: f64,
    speed: f64,
    start: f64,
    end: f64,
    period: f64,
    /// Cross-section sites (the `axis` coordinate unused).
    sites: Vec<[f64; D]>,
}

impl<const D: usize> Inlet<D> {
    fn new(e: &Emitter, spacing: f64) -> Self {
        let axis = e.normal.iter().position(|&c| c != 0.0).unwrap_or(0);
        let cross: Vec<usize> = (0..D).filter(|&a| a != axis).collect();
        let counts: Vec<usize> = e
            .size
            .iter()
            .map(|w| ((w / spacing) + 1e-9).floor().max(1.0) as usize)
            .collect();
        let total: usize = counts.iter().product();
        let mut sites = Vec::with_capacity(total);
        for lin in 0..total {
            let mut l = lin;
            let mut x = [0.0; D];
            x[axis] = e.center[axis];
            for (j, &a) in cross.iter().enumerate() {
                let k = l % counts[j];
                l /= counts[j];
                let width = counts[j] as f64 * spacing;
                x[a] = e.center[a] - 0.5 * width + (k as f64 + 0.5) * spacing;
            }
            sites.push(x);
        }
        Inlet {
            axis,
            sign: e.normal[axis].signum(),
            plane: e.center[axis],
            speed: e.speed,
            start: e.start,
            end: e.end.unwrap_or(f64::INFINITY),
            period: spacing / e.speed,
            sites,
        }
    }

    fn layer_time(&self, k: u64) -> f64 {
        self.start + k as f64 * self.period
    }

    /// Position and velocity of site `j` of a layer emitted at `t_k`, at time `t`.
    fn state(&self, j: usize, t_k: f64, t: f64) -> ([f32; D], [f32; D]) {
        let mut x = self.sites[j];
        x[self.axis] = self.plane + self.sign * self.speed * (t - t_k);
        let mut v = [0f32; D];
        v[self.axis] = (self.sign * self.speed) as f32;
        (std::array::from_fn(|a| x[a] as f32), v)
    }
}

/// What the inflow and outflow did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FlowCounts {
    pub emitted: u64,
    pub removed: u64,
    pub blocked: u64,
}

/// The scene's emitters and sinks with their state: layers emitted per emitter, the particles
/// still kinematic (id → emitter, layer, site) and the next free id (ids are never reused).
pub struct Flow<const D: usize> {
    inlets: Vec<Inlet<D>>,
    sinks: Vec<([f32; D], [f32; D])>,
    spacing: f64,
    /// Layers emitted per emitter.
    pub layers: Vec<u64>,
    /// Kinematic particles: id → (emitter, layer, site).
    pub kinematic: HashMap<i64, (usize, u64, usize)>,
    pub next_id: i64,
    pub counts: FlowCounts,
}

impl<const D: usize> Flow<D> {
    /// The flow of `scene` before anything was emitted, ids from `next_id` on.
    pub fn new(scene: &Scene, next_id: i64) -> Self {
        let spacing = 2.0 * scene.particle_radius;
        let inlets: Vec<Inlet<D>> = scene
            .emitters
            .iter()
            .map(|e| Inlet::new(e, spacing))
            .collect();
        Flow {
            layers: vec![0; inlets.len()],
            inlets,
            sinks: scene
                .sinks
                .iter()
                .map(|b| {
                    (
                        std::array::from_fn(|a| b.min[a] as f32),
                        std::array::from_fn(|a| b.max[a] as f32),
                    )
                })
                .collect(),
            spacing,
            kinematic: HashMap::new(),
            next_id,
            counts: FlowCounts::default(),
        }
    }

    /// Whether the scene has emitters or sinks at all.
    pub fn is_active(&self) -> bool {
        !self.inlets.is_empty() || !self.sinks.is_empty()
    }

    /// Sites of every inlet (the inflow per layer period).
    pub fn sites(&self) -> Vec<usize> {
        self.inlets.iter().map(|i| i.sites.len()).collect()
    }

    /// After a step to the solver's time: moves the kinematic particles (releasing those that
    /// travelled three layers), emits every layer due by now, removes what reached a sink.
    pub fn apply(&mut self, solver: &mut Iisph<D>) {
        if !self.is_active() {
            return;
        }
        let t = solver.time();
        let zone = KINEMATIC_LAYERS;
        let inlets = &self.inlets;
        self.kinematic.retain(|_, &mut (e, k, _)| {
            let inlet = &inlets[e];
            t - inlet.layer_time(k) < zone * inlet.period
        });
        let kin = &self.kinematic;
        solver.prescribe(|id| {
            kin.get(&id).map(|&(e, k, j)| {
                let inlet = &inlets[e];
                inlet.state(j, inlet.layer_time(k), t)
            })
        });
        self.emit(solver, t);
        if !self.sinks.is_empty() {
            let sinks = &self.sinks;
            let kin = &self.kinematic;
            let removed = solver.retain(|x, id| {
                kin.contains_key(&id)
                    || !sinks
                        .iter()
                        .any(|(lo, hi)| (0..D).all(|a| x[a] >= lo[a] && x[a] <= hi[a]))
            });
            self.counts.removed += removed as u64;
        }
    }

    fn emit(&mut self, solver: &mut Iisph<D>, t: f64) {
        let half = 0.5 * self.spacing as f32;
        for e in 0..self.inlets.len() {
            let inlet = &self.inlets[e];
            let mut due = Vec::new();
            loop {
                let k = self.layers[e] + due.len() as u64;
                let t_k = inlet.layer_time(k);
                if t_k > t + 1e-9 * inlet.period || t_k >= inlet.end {
                    break;
                }
                due.push(k);
            }
            if due.is_empty() {
                continue;
            }
            // free sites: no particle closer than half a spacing (the kinematic ones move
            // with the layers and keep their distance)
            let pos = solver.positions().to_vec();
            let grid = CellGrid::build(self.spacing as f32, &pos);
            let (mut new_pos, mut new_vel, mut new_id) = (Vec::new(), Vec::new(), Vec::new());
            for &k in &due {
                let t_k = inlet.layer_time(k);
                for j in 0..inlet.sites.len() {
                    let (x, v) = inlet.state(j, t_k, t);
                    let mut blocked = new_pos.iter().any(|p: &[f32; D]| {
                        (0..D).map(|a| (p[a] - x[a]).powi(2)).sum::<f32>() < half * half
                    });
                    grid.for_each_neighbor(&pos, x, half, |_, _, _| blocked = true);
                    if blocked {
                        self.counts.blocked += 1;
                        continue;
                    }
                    self.kinematic.insert(self.next_id, (e, k, j));
                    new_pos.push(x);
                    new_vel.push(v);
                    new_id.push(self.next_id);
                    self.next_id += 1;
                }
            }
            self.counts.emitted += new_pos.len() as u64;
            self.layers[e] += due.len() as u64;
            solver.push_particles(&new_pos, &new_vel, &new_id);
        }
    }
}
