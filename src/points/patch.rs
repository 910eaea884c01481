//! Patches of paper B (appendix A, "Data Generation" and "Given a moving point cloud, we
//! decompose it…"): training pairs of low- and high-resolution patches over three frames, and
//! the temporally coherent decomposition of a whole moving cloud for inference.
//!
//! Points are followed over time by their particle id ([`Tracked`]). A patch is every point
//! within the radius R of a centre particle; in normalised patch coordinates a position is
//! (x − c)/R and a velocity (v − v_c)·Δt/R (the displacement per frame relative to the centre,
//! in patch units), so a patch is invariant to where it is and how fast it moves as a whole.

pub mod run;

use super::surface::{surface_distance, surface_flags};
use crate::spatial::{poisson_disk_select, poisson_disk_subset, shuffled, CellGrid, SplitMix64};
use crate::vecn;
use rayon::prelude::*;
use std::collections::HashMap;

pub use crate::particles::decomposition::{Decomposition, BAND, FILL, PAD};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatchError {
    #[error("{0}")]
    Invalid(String),
}

/// A frame whose points can be followed over time by id.
#[derive(Debug, Clone)]
pub struct Tracked<const D: usize> {
    pub pos: Vec<[f32; D]>,
    pub vel: Vec<[f32; D]>,
    pub ids: Vec<i64>,
    /// Density and pressure where the frame had them (kept for sampling the input's fields at
    /// generated points; [`Tracked::new`] and [`Tracked::select`] leave them out).
    pub rho: Option<Vec<f32>>,
    pub p: Option<Vec<f32>>,
    index: HashMap<i64, usize>,
}

impl<const D: usize> Tracked<D> {
    /// `ids` None: the points are the same in every frame, in the same order (id = index).
    pub fn new(
        pos: Vec<[f32; D]>,
        vel: Vec<[f32; D]>,
        ids: Option<Vec<i64>>,
    ) -> Result<Self, PatchError> {
        let ids = ids.unwrap_or_else(|| (0..pos.len() as i64).collect());
        if ids.len() != pos.len() || vel.len() != pos.len() {
            return Err(PatchError::Invalid(format!(
                "{} positions, {} velocities and {} ids",
                pos.len(),
                vel.len(),
                ids.len()
            )));
        }
        let mut index = HashMap::with_capacity(ids.len());
        for (i, &id) in ids.iter().enumerate() {
            if index.insert(id, i).is_some() {
                return Err(PatchError::Invalid(format!(
                    "particle id {id} appears twice"
                )));
            }
        }
        Ok(Tracked {
            pos,
            vel,
            ids,
            rho: None,
            p: None,
            index,
        })
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    pub fn find(&self, id: i64) -> Option<usize> {
        self.index.get(&id).copied()
    }

    /// The points `subset` of this frame as a new tracked frame (same ids).
    pub fn select(&self, subset: &[usize], pos: Vec<[f32; D]>, vel: Vec<[f32; D]>) -> Self {
        let ids = subset.iter().map(|&i| self.ids[i]).collect();
        Tracked::new(pos, vel, Some(ids)).expect("a subset of unique ids")
    }
}

/// A Poisson-disk subset with about N / `factor` points: the disk radius starts at the value
/// random sequential packing gives for a lattice of this spacing (0.90·s·r^(1/3) in 3D,
/// 0.835·s·r^(1/2) in 2D) and is corrected from the count until it is within 3% (at most four
/// runs); the subset closest to the target count is returned (sorted indices).
pub fn downsample_subset<const D: usize>(
    pos: &[[f32; D]],
    spacing: f32,
    factor: f32,
    seed: u64,
) -> Vec<usize> {
    let target = pos.len() as f32 / factor;
    let packing = if D == 2 { 0.835 } else { 0.90 };
    let mut radius = packing * spacing * factor.powf(1.0 / D as f32);
    let mut best: Option<(f32, Vec<usize>)> = None;
    for _ in 0..4 {
        let sub = poisson_disk_subset(pos, radius, seed);
        let ratio = pos.len() as f32 / sub.len().max(1) as f32;
        let err = (sub.len() as f32 / target - 1.0).abs();
        if best.as_ref().is_none_or(|(e, _)| err < *e) {
            best = Some((err, sub));
        }
        if err < 0.03 {
            break;
        }
        radius *= (factor / ratio).powf(1.0 / D as f32);
    }
    best.map(|b| b.1).unwrap_or_default()
}

/// Positions and velocities of the points `subset` after one pass of smoothing over the full
/// cloud: each moves by `lambda` towards the weighted mean (w = (1 − d²/r²)²) of the points
/// within `radius` and takes their weighted mean velocity. With `radius` the coarse spacing this
/// removes features below the coarse resolution before they alias (paper B, appendix A).
pub fn smoothed_subset<const D: usize>(
    full: &Tracked<D>,
    grid: &CellGrid<D>,
    subset: &[usize],
    radius: f32,
    lambda: f32,
) -> (Vec<[f32; D]>, Vec<[f32; D]>) {
    let r2 = radius * radius;
    subset
        .par_iter()
        .map(|&i| {
            let x = full.pos[i];
            let (mut sp, mut sv, mut sw) = ([0f32; D], [0f32; D], 0f32);
            grid.for_each_neighbor(&full.pos, x, radius, |j, _, d2| {
                let w = (1.0 - d2 / r2).powi(2);
                sp = vecn::axpy(sp, w, full.pos[j as usize]);
                sv = vecn::axpy(sv, w, full.vel[j as usize]);
                sw += w;
            });
            let mean = vecn::scale(sp, 1.0 / sw);
            (
                vecn::axpy(x, lambda, vecn::sub(mean, x)),
                vecn::scale(sv, 1.0 / sw),
            )
        })
        .unzip()
}

/// Patch centres for training pairs in one frame: particles within `band` of the surface, at
/// least `stride` apart (Poisson-disk over a seeded random order), at most `count` of them; ids.
pub fn pair_centers<const D: usize>(
    frame: &Tracked<D>,
    spacing: f32,
    band: f32,
    stride: f32,
    count: usize,
    seed: u64,
) -> Vec<i64> {
    let flags = surface_flags(&frame.pos, spacing);
    let dist = surface_distance(&frame.pos, &flags, band);
    let order: Vec<usize> = shuffled(frame.len(), seed)
        .into_iter()
        .filter(|&i| dist[i] <= band)
        .collect();
    poisson_disk_select(&frame.pos, &order, &[], stride)
        .into_iter()
        .take(count)
        .map(|i| frame.ids[i])
        .collect()
}

/// Settings of a training pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairParams {
    /// Patch radius R (world units), for inputs and targets alike.
    pub radius: f32,
    pub k_max: usize,
    pub n_max: usize,
    /// Frame interval (velocity normalisation).
    pub dt: f32,
    pub seed: u64,
}

/// One training pair over frames t − 1, t, t + 1 (normalised, padded).
#[derive(Debug, Clone, PartialEq)]
pub struct Pair<const D: usize> {
    /// 3 × k_max × 2D: positions then velocities.
    pub x: Vec<f32>,
    pub k: usize,
    /// 3 × n_max × D.
    pub y: Vec<f32>,
    pub n: usize,
    pub center: [[f32; D]; 3],
    pub center_vel: [[f32; D]; 3],
    /// More than k_max inputs (or n_max targets) were within the radius: a seeded subset was kept.
    pub input_truncated: bool,
    pub target_truncated: bool,
}

/// Points within `r` of the centre in all three frames, as indices per frame, in the order of
/// frame t's neighbour query; capped at `max` by keeping the smallest seeded hashes of the ids (so
/// that the same particles are kept while the patch moves).
fn tracked_members<const D: usize>(
    frames: [&Tracked<D>; 3],
    grid_t: &CellGrid<D>,
    centers: &[[f32; D]; 3],
    r: f32,
    max: usize,
    seed: u64,
) -> (Vec<[usize; 3]>, bool) {
    let r2 = r * r;
    let mut out = Vec::new();
    grid_t.for_each_neighbor(&frames[1].pos, centers[1], r, |j, _, _| {
        let j = j as usize;
        let id = frames[1].ids[j];
        let (Some(a), Some(b)) = (frames[0].find(id), frames[2].find(id)) else {
            return;
        };
        let near = |f: usize, i: usize| vecn::norm2(vecn::sub(frames[f].pos[i], centers[f])) <= r2;
        if near(0, a) && near(2, b) {
            out.push([a, j, b]);
        }
    });
    let truncated = out.len() > max;
    if truncated {
        let h =
            |id: i64| SplitMix64(seed ^ (id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64();
        out.sort_by_key(|m| h(frames[1].ids[m[1]]));
        out.truncate(max);
        out.sort_by_key(|m| m[1]);
    }
    (out, truncated)
}

/// How far the targets move per frame relative to their patch centre, in patch radii: the
/// median and the 95th percentile over every target point of every pair and both frame steps
/// (t − 1 → t, t → t + 1). Paper B's temporal losses assume this is well under one radius; data
/// written at too low a frame rate shows up here first. `None` without targets.
pub fn target_motion<const D: usize>(pairs: &[&Pair<D>], n_max: usize) -> Option<(f64, f64)> {
    let mut d: Vec<f32> = Vec::new();
    for p in pairs {
        for f in 0..2 {
            for row in 0..p.n {
                let (a, b) = ((f * n_max + row) * D, ((f + 1) * n_max + row) * D);
                let m: f32 = (0..D).map(|k| (p.y[b + k] - p.y[a + k]).powi(2)).sum();
                d.push(m.sqrt());
            }
        }
    }
    if d.is_empty() {
        return None;
    }
    d.sort_by(f32::total_cmp);
    let q = |x: f64| d[((x * (d.len() - 1) as f64).round() as usize).min(d.len() - 1)] as f64;
    Some((q(0.5), q(0.95)))
}

/// The training pair around the particle `center_id` of the low-res frames; None when the
/// centre is not in all three frames.
pub fn extract_pair<const D: usize>(
    lo: [&Tracked<D>; 3],
    lo_grid_t: &CellGrid<D>,
    hi: [&Tracked<D>; 3],
    hi_grid_t: &CellGrid<D>,
    center_id: i64,
    p: &PairParams,
) -> Option<Pair<D>> {
    let mut center = [[0f32; D]; 3];
    let mut center_vel = [[0f32; D]; 3];
    for f in 0..3 {
        let i = lo[f].find(center_id)?;
        center[f] = lo[f].pos[i];
        center_vel[f] = lo[f].vel[i];
    }
    let (inputs, input_truncated) =
        tracked_members(lo, lo_grid_t, &center, p.radius, p.k_max, p.seed);
    let (targets, target_truncated) =
        tracked_members(hi, hi_grid_t, &center, p.radius, p.n_max, p.seed ^ 1);
    if inputs.is_empty() || targets.is_empty() {
        return None;
    }
    let inv_r = 1.0 / p.radius;
    let vscale = p.dt * inv_r;
    let fx = 2 * D;
    let mut x = vec![PAD; 3 * p.k_max * fx];
    let mut y = vec![PAD; 3 * p.n_max * D];
    for f in 0..3 {
        for (row, m) in inputs.iter().enumerate() {
            let i = m[f];
            let o = (f * p.k_max + row) * fx;
            let dx = vecn::scale(vecn::sub(lo[f].pos[i], center[f]), inv_r);
            let dv = vecn::scale(vecn::sub(lo[f].vel[i], center_vel[f]), vscale);
            x[o..o + D].copy_from_slice(&dx);
            x[o + D..o + fx].copy_from_slice(&dv);
        }
        for (row, m) in targets.iter().enumerate() {
            let i = m[f];
            let o = (f * p.n_max + row) * D;
            let dy = vecn::scale(vecn::sub(hi[f].pos[i], center[f]), inv_r);
            y[o..o + D].copy_from_slice(&dy);
        }
    }
    Some(Pair {
        x,
        k: inputs.len(),
        y,
        n: targets.len(),
        center,
        center_vel,
        input_truncated,
        target_truncated,
    })
}

/// Settings of the inference-time decomposition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecomposeParams {
    /// Patch radius R (world units).
    pub radius: f32,
    /// Minimum distance of new centres (Poisson-disk radius).
    pub stride: f32,
    /// Width of the surface band new band centres are sampled in.
    pub band: f32,
    /// A persisting centre is deleted when it comes closer than this to an older one …
    pub min_separation: f32,
    /// … or (band centres) farther than this from the surface.
    pub max_depth: f32,
    /// Only points in the band need to be covered (interior points are passed through).
    pub surface_only: bool,
    /// Particle spacing (surface detection).
    pub spacing: f32,
    pub seed: u64,
}

impl DecomposeParams {
    /// The defaults for particle spacing s: R = 3 s (paper B: patch radius 3 low-res cells),
    /// stride R, band s, deletion below 0.5 R or beyond 2 s from the surface.
    pub fn for_spacing(s: f32) -> Self {
        DecomposeParams {
            radius: 3.0 * s,
            stride: 3.0 * s,
            band: s,
            min_separation: 1.5 * s,
            max_depth: 2.0 * s,
            surface_only: false,
            spacing: s,
            seed: 0,
        }
    }

    pub fn validate(&self) -> Result<(), PatchError> {
        let pos = [
            ("radius", self.radius),
            ("stride", self.stride),
            ("band", self.band),
            ("spacing", self.spacing),
        ];
        for (name, v) in pos {
            if !(v > 0.0 && v.is_finite()) {
                return Err(PatchError::Invalid(format!(
                    "patch {name} must be positive, got {v}"
                )));
            }
        }
        if !(self.min_separation >= 0.0 && self.max_depth >= self.band) {
            return Err(PatchError::Invalid(
                "min separation must be ≥ 0 and max depth ≥ the band".into(),
            ));
        }
        Ok(())
    }
}

/// The temporally coherent decomposition: call [`Decomposer::step`] once per frame, in order.
#[derive(Debug, Clone)]
pub struct Decomposer<const D: usize> {
    p: DecomposeParams,
    next_id: i64,
    /// (patch id, anchor particle id, kind) of the previous frame.
    prev: Vec<(i64, i64, i32)>,
    frame: u64,
}

impl<const D: usize> Decomposer<D> {
    pub fn new(p: DecomposeParams) -> Result<Self, PatchError> {
        p.validate()?;
        Ok(Decomposer {
            p,
            next_id: 0,
            prev: Vec::new(),
            frame: 0,
        })
    }

    /// The patches of the next frame.
    pub fn step(&mut self, frame: &Tracked<D>) -> Decomposition<D> {
        let p = self.p;
        let pos = &frame.pos;
        let seed = p.seed ^ self.frame.wrapping_mul(0xA24B_AED4_963E_E407);
        self.frame += 1;
        let flags = surface_flags(pos, p.spacing);
        let dist = surface_distance(pos, &flags, p.max_depth.max(p.band));

        // 1. persisting centres follow their particle; too deep or too close ones are deleted
        let mut centers: Vec<[f32; D]> = Vec::new();
        let mut patch_ids = Vec::new();
        let mut anchors = Vec::new();
        let mut kinds = Vec::new();
        let min2 = p.min_separation * p.min_separation;
        for &(pid, anchor, kind) in &self.prev {
            let Some(i) = frame.find(anchor) else {
                continue;
            };
            if kind == BAND && dist[i] > p.max_depth {
                continue;
            }
            let x = pos[i];
            if centers.iter().any(|c| vecn::norm2(vecn::sub(*c, x)) < min2) {
                continue;
            }
            centers.push(x);
            patch_ids.push(pid);
            anchors.push(anchor);
            kinds.push(kind);
        }
        let persisted = centers.len();
        let previous = self.prev.len();

        // 2. new band centres where the band is not yet sampled
        let band_order: Vec<usize> = shuffled(pos.len(), seed)
            .into_iter()
            .filter(|&i| dist[i] <= p.band)
            .collect();
        for i in poisson_disk_select(pos, &band_order, &centers, p.stride) {
            centers.push(pos[i]);
            anchors.push(frame.ids[i]);
            kinds.push(BAND);
            patch_ids.push(self.take_id());
        }

        // 3. fill centres for points outside every patch
        let needs = |i: usize| !p.surface_only || dist[i] <= p.band;
        let uncovered: Vec<usize> = {
            let near = nearest_center(pos, &centers, p.radius);
            shuffled(pos.len(), seed ^ 0x5151)
                .into_iter()
                .filter(|&i| needs(i) && near[i].is_none())
                .collect()
        };
        for i in poisson_disk_select(pos, &uncovered, &[], p.radius) {
            centers.push(pos[i]);
            anchors.push(frame.ids[i]);
            kinds.push(FILL);
            patch_ids.push(self.take_id());
        }

        // 4. members and owners
        let grid = CellGrid::build(0.5 * p.radius, pos);
        let lists: Vec<Vec<i64>> = centers
            .par_iter()
            .map(|&c| {
                let mut m = Vec::new();
                grid.for_each_neighbor(pos, c, p.radius * (1.0 + 1e-6), |j, _, _| m.push(j as i64));
                m.sort_unstable();
                m
            })
            .collect();
        let mut offsets = Vec::with_capacity(lists.len() + 1);
        offsets.push(0i64);
        let mut members = Vec::with_capacity(lists.iter().map(Vec::len).sum());
        for l in &lists {
            members.extend_from_slice(l);
            offsets.push(members.len() as i64);
        }
        let owner = nearest_center(pos, &centers, p.radius * (1.0 + 1e-6))
            .iter()
            .map(|c| c.map_or(-1, |c| c as i64))
            .collect();
        self.prev = patch_ids
            .iter()
            .zip(&anchors)
            .zip(&kinds)
            .map(|((&a, &b), &c)| (a, b, c))
            .collect();
        Decomposition {
            centers,
            patch_ids,
            anchors,
            kinds,
            offsets,
            members,
            owner,
            surface_distance: dist,
            persisted,
            previous,
        }
    }

    fn take_id(&mut self) -> i64 {
        self.next_id += 1;
        self.next_id - 1
    }
}

/// Per point: the index of the nearest centre within `radius` (ties: the lower index).
fn nearest_center<const D: usize>(
    pos: &[[f32; D]],
    centers: &[[f32; D]],
    radius: f32,
) -> Vec<Option<usize>> {
    if centers.is_empty() {
        return vec![None; pos.len()];
    }
    let grid = CellGrid::build(0.5 * radius, centers);
    pos.par_iter()
        .map(|q| {
            let mut best: Option<(f32, usize)> = None;
            grid.for_each_neighbor(centers, *q, radius, |j, _, d2| {
                let c = (d2, j as usize);
                if best.is_none_or(|b| c < b) {
                    best = Some(c);
                }
            });
            best.map(|b| b.1)
        })
        .collect()
}

#[cfg(test)]
mod tests;
