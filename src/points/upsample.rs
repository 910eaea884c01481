//! The temporally coherent point super-resolution network of paper B (appendix B, fig. 11), on
//! candle with the fused ops of [`crate::nn::pointops`].
//!
//! A batch holds P patches of `k_max` rows of F features (position, velocity; coordinates in
//! [-1, 1]). Real rows are found from the values themselves: a row whose coordinates are all
//! [`PAD`] is padding (section 3.2), wherever it sits. Only real rows are processed — the grouping
//! ([`Plan`]) is built per patch from its real points, so padding can neither enter a group nor
//! influence any output, and a patch of k points costs k/k_max of a full one. For a patch of k
//! real points the network returns ñ = r·k points, r consecutive ones per input point (the group
//! ψ(i) of Eq. 6), in the order of its real rows.
//!
//! Levels ([`Level`]): ⌈k·groups⌉ centres (all points at the first level, then farthest-point
//! sampling from the point nearest the patch centre), each grouping the `nsample` nearest points
//! of the previous level within the level's radius (a ball with fewer points gives a smaller
//! group: PointNet++ pads it by repeating a member, which the max-pool ignores but the MLP pays
//! for — at 3 low-res spacings the first level's balls hold about 2 points of 32); a shared MLP on [x_j − c, f_j] with max-pool. Each level's features are
//! reduced to `reduce` (64) by a shared layer and interpolated back to the input points (3
//! nearest centres, inverse distance); the concatenation (256) feeds r branches of shared layers
//! (256, 128), then shared layers (64, D) with tanh everywhere, added to the input positions
//! repeated r times.
//!
//! The "previous work" variant of Table 1 uses the same backbone on zero-padded input: every row
//! is a point (padding sits at the origin and enters groups) and all r·k_max outputs are used.

pub mod blend;
pub mod loss;
pub mod run;
#[cfg(test)]
mod tests;

use crate::nn::pointops::{BiasTanh, GroupTanh, Interp, MaxBiasTanh, Segments};
use crate::nn::{register, uniform, Dense};
use crate::points::patch::PAD;
use crate::spatial::SplitMix64;
use candle_core::{Device, Result, Tensor, Var};
use candle_nn::VarMap;
use rayon::prelude::*;
use std::sync::Arc;

/// One set-abstraction level: centres ⌈k·groups⌉, ball radius (patch units), MLP widths.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Level {
    pub groups: f32,
    pub radius: f32,
    pub widths: Vec<usize>,
}

/// The two variants of Table 1.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Masked variable-size input and output, temporal and mingling losses.
    Full,
    /// The same backbone on zero-padded input with a fixed output size r·k_max, spatial loss
    /// only.
    PreviousWork,
}

/// Architecture and sizes, stored in `model.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    pub dim: usize,
    /// Input features per point (the first `dim` are the position).
    pub features: usize,
    pub k_max: usize,
    /// Up-sampling factor r.
    pub r: usize,
    pub levels: Vec<Level>,
    /// Group members per centre.
    pub nsample: usize,
    /// Features per level after the reduction layer.
    pub reduce: usize,
    /// The r branches' widths.
    pub branch: [usize; 2],
    /// Hidden width of the shared head before the D outputs.
    pub head: usize,
    pub variant: Variant,
}

impl NetConfig {
    /// Appendix B's architecture.
    pub fn paper(dim: usize, features: usize, k_max: usize, r: usize, variant: Variant) -> Self {
        let level = |groups: f32, radius: f32, w: [usize; 3]| Level {
            groups,
            radius,
            widths: w.to_vec(),
        };
        NetConfig {
            dim,
            features,
            k_max,
            r,
            levels: vec![
                level(1.0, 0.25, [32, 32, 64]),
                level(0.5, 0.5, [64, 64, 128]),
                level(0.25, 0.6, [128, 128, 256]),
                level(0.125, 0.7, [256, 256, 512]),
            ],
            nsample: 32,
            reduce: 64,
            branch: [256, 128],
            head: 64,
            variant,
        }
    }

    /// Every layer width multiplied by `s` (at least 4): smaller networks for tests and demos.
    pub fn scaled(mut self, s: f32) -> Self {
        let w = |x: usize| ((x as f32 * s).round() as usize).max(4);
        for l in &mut self.levels {
            l.widths.iter_mut().for_each(|x| *x = w(*x));
        }
        self.reduce = w(self.reduce);
        self.branch = self.branch.map(w);
        self.head = w(self.head);
        self
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(2..=3).contains(&self.dim) || self.features < self.dim {
            return Err(format!(
                "dimension {} with {} features: expected 2 or 3 and at least the position",
                self.dim, self.features
            ));
        }
        if self.r == 0 || self.k_max == 0 || self.nsample == 0 || self.levels.is_empty() {
            return Err("r, k_max, nsample and the level list must be positive".into());
        }
        for (i, l) in self.levels.iter().enumerate() {
            if l.widths.len() < 2 || !(l.groups > 0.0 && l.groups <= 1.0) || l.radius <= 0.0 {
                return Err(format!(
                    "level {i}: needs at least two layers, groups in (0, 1] and a positive radius"
                ));
            }
        }
        if self.levels[0].groups != 1.0 {
            return Err("the first level must group around every point (groups 1)".into());
        }
        Ok(())
    }

    /// The number of weights of [`UpsampleNet`] (what model.safetensors holds), in f64 so that
    /// a damaged model.json (a width of 10^13) is counted, not overflowed: it is compared with
    /// the weights file before anything is allocated from it.
    pub fn weights(&self) -> f64 {
        let dense = |i: f64, o: f64| i * o + o;
        let mut total = 0.0;
        let mut c_in = self.features as f64;
        for l in &self.levels {
            let mut n_in = self.dim as f64 + c_in;
            for &w in &l.widths {
                total += dense(n_in, w as f64);
                n_in = w as f64;
            }
            total += dense(n_in, self.reduce as f64);
            c_in = n_in;
        }
        let latent = (self.reduce * self.levels.len()) as f64;
        let (r, b0, b1) = (self.r as f64, self.branch[0] as f64, self.branch[1] as f64);
        total += dense(latent, r * b0) + r * b0 * b1 + r * b1;
        total + dense(b1, self.head as f64) + dense(self.head as f64, self.dim as f64)
    }

    /// A lower bound on the memory one patch needs in a pass: the largest activation that
    /// must exist at once (a level's grouped members through its widest layer, or the r
    /// branches' first outputs), 4 bytes each, twice in training (the activation and its
    /// gradient). Used to refuse absurd sizes (`--factor 1000000`, a damaged nsample), never
    /// a run that could fit.
    pub fn bytes_per_patch(&self, training: bool) -> f64 {
        let k = self.k_max as f64;
        let grouped = self
            .levels
            .iter()
            .map(|l| {
                let widest = l.widths.iter().copied().max().unwrap_or(0) as f64;
                (l.groups as f64 * k).ceil() * self.nsample as f64 * widest
            })
            .fold(0.0, f64::max);
        let branches = self.r as f64 * k * self.branch[0].max(self.branch[1]) as f64;
        4.0 * grouped.max(branches) * if training { 2.0 } else { 1.0 }
    }

    /// `patches` patches in one pass against the memory budget.
    pub fn check_memory(&self, patches: usize, training: bool) -> std::result::Result<(), String> {
        crate::budget::check_at_least(patches as f64 * self.bytes_per_patch(training), || {
            format!(
                "{} {patches} patches of k_max = {} at r = {} (--batch{})",
                if training {
                    "training on"
                } else {
                    "upsampling"
                },
                self.k_max,
                self.r,
                if training { ", --factor" } else { "" }
            )
        })
    }

    /// Whether padding rows are masked (full) or treated as points at the origin.
    pub fn masked(&self) -> bool {
        self.variant == Variant::Full
    }
}

/// Whether a row (its first `dim` values) is padding.
pub fn is_pad(row: &[f32], dim: usize) -> bool {
    row[..dim].iter().all(|&v| v == PAD)
}

/// One level's grouping over the whole batch.
#[derive(Debug, Clone)]
pub struct LevelPlan {
    /// Centre positions [M, D] (patch units).
    pub centre_pos: Vec<f32>,
    pub group: GroupTanh,
    /// Propagation of this level's centres to the input points; None at the first level
    /// (centres are the input points themselves).
    pub interp: Option<Interp>,
}

/// The grouping of a batch: which rows are points, and every level's groups.
#[derive(Debug, Clone)]
pub struct Plan {
    pub patches: usize,
    /// The real rows (indices into the batch's P·k_max rows), patch by patch.
    pub rows: Vec<u32>,
    /// Patch p's points are `rows[points[p]..points[p + 1]]`.
    pub points: Vec<usize>,
    pub levels: Vec<LevelPlan>,
}

fn d2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Farthest-point sampling of `m` of the points (flat, `dim` each), from the point nearest the
/// origin (the patch centre); ties go to the lower index.
pub fn farthest_points(pos: &[f32], dim: usize, m: usize) -> Vec<usize> {
    let n = pos.len() / dim;
    let m = m.min(n);
    if m == 0 {
        return vec![];
    }
    let p = |i: usize| &pos[i * dim..(i + 1) * dim];
    let origin = vec![0f32; dim];
    let mut cur = (0..n)
        .min_by(|&a, &b| d2(p(a), &origin).total_cmp(&d2(p(b), &origin)))
        .unwrap_or(0);
    let mut dist = vec![f32::INFINITY; n];
    let mut out = Vec::with_capacity(m);
    for _ in 0..m {
        out.push(cur);
        let c = p(cur);
        let mut best = (f32::NEG_INFINITY, 0);
        for i in 0..n {
            let d = d2(p(i), c).min(dist[i]);
            dist[i] = d;
            if d > best.0 {
                best = (d, i);
            }
        }
        cur = best.1;
    }
    out
}

/// Keeps the `k` smallest (squared distance, index) pairs, sorted by distance, then index.
fn keep_nearest(found: &mut Vec<(f32, u32)>, k: usize) {
    let cmp = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if found.len() > k {
        if k == 0 {
            found.clear();
            return;
        }
        found.select_nth_unstable_by(k - 1, cmp);
        found.truncate(k);
    }
    found.sort_unstable_by(cmp);
}

/// The `k` nearest of `pos` within `radius` of `c` (by distance, then index), at least the
/// nearest one. A short list is not padded (PointNet++ repeats the nearest member: the same
/// max-pool, at the cost of K rows per group however few points the ball holds).
fn ball_query(pos: &[f32], dim: usize, c: &[f32], radius: f32, k: usize, out: &mut Vec<u32>) {
    let r2 = radius * radius;
    let mut found: Vec<(f32, u32)> = pos
        .chunks_exact(dim)
        .enumerate()
        .filter_map(|(i, p)| {
            let d = d2(p, c);
            (d <= r2).then_some((d, i as u32))
        })
        .collect();
    if found.is_empty() {
        // not reached for centres that are points of `pos`; the nearest point otherwise
        found = pos
            .chunks_exact(dim)
            .enumerate()
            .map(|(i, p)| (d2(p, c), i as u32))
            .collect();
    }
    keep_nearest(&mut found, k.max(1));
    out.extend(found.iter().map(|f| f.1));
}

/// Up to `t` nearest centres of `q` with normalised inverse-distance weights.
fn nearest_weights(
    centres: &[f32],
    dim: usize,
    q: &[f32],
    t: usize,
    idx: &mut Vec<u32>,
    w: &mut Vec<f32>,
) {
    let mut d: Vec<(f32, u32)> = centres
        .chunks_exact(dim)
        .enumerate()
        .map(|(i, c)| (d2(c, q), i as u32))
        .collect();
    keep_nearest(&mut d, t);
    let inv = |x: &(f32, u32)| 1.0 / (x.0.sqrt() + 1e-8);
    let s: f32 = d.iter().map(inv).sum();
    for x in &d {
        idx.push(x.1);
        w.push(inv(x) / s);
    }
    // pad to t entries with zero weight
    for _ in d.len()..t {
        idx.push(d[0].1);
        w.push(0.0);
    }
}

/// Neighbours of the feature propagation.
const INTERP_NN: usize = 3;

/// One patch's grouping, in local indices.
struct PatchPlan {
    rows: Vec<u32>,
    /// Per level: centre positions, group members (local to the previous level), the group
    /// sizes, and the propagation to the input points.
    levels: Vec<PatchLevel>,
}

struct PatchLevel {
    cpos: Vec<f32>,
    members: Vec<u32>,
    sizes: Vec<u32>,
    interp_idx: Vec<u32>,
    interp_w: Vec<f32>,
}

fn plan_patch(cfg: &NetConfig, x: &[f32]) -> PatchPlan {
    let (dim, f) = (cfg.dim, cfg.features);
    let rows: Vec<u32> = (0..cfg.k_max)
        .filter(|&i| !cfg.masked() || !is_pad(&x[i * f..(i + 1) * f], dim))
        .map(|i| i as u32)
        .collect();
    let pos0: Vec<f32> = rows
        .iter()
        .flat_map(|&i| x[i as usize * f..i as usize * f + dim].iter().copied())
        .collect();
    let k = rows.len();
    let mut prev = pos0.clone();
    let mut levels = Vec::new();
    for (li, l) in cfg.levels.iter().enumerate() {
        let m = ((k as f32 * l.groups).ceil() as usize).clamp(k.min(1), k);
        let centres: Vec<usize> = if li == 0 {
            (0..k).collect()
        } else {
            farthest_points(&prev, dim, m)
        };
        let cpos: Vec<f32> = centres
            .iter()
            .flat_map(|&c| prev[c * dim..(c + 1) * dim].iter().copied())
            .collect();
        let mut members = Vec::with_capacity(centres.len() * cfg.nsample);
        let mut sizes = Vec::with_capacity(centres.len());
        for c in cpos.chunks_exact(dim) {
            let before = members.len();
            ball_query(&prev, dim, c, l.radius, cfg.nsample, &mut members);
            sizes.push((members.len() - before) as u32);
        }
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        if li > 0 {
            for q in pos0.chunks_exact(dim) {
                nearest_weights(&cpos, dim, q, INTERP_NN, &mut idx, &mut w);
            }
        }
        levels.push(PatchLevel {
            cpos: cpos.clone(),
            members,
            sizes,
            interp_idx: idx,
            interp_w: w,
        });
        prev = cpos;
    }
    PatchPlan { rows, levels }
}

impl Plan {
    /// The grouping of P patches (`x` is [P, k_max, F]).
    pub fn build(cfg: &NetConfig, x: &[f32]) -> Plan {
        let stride = cfg.k_max * cfg.features;
        let patches: Vec<PatchPlan> = x.par_chunks(stride).map(|p| plan_patch(cfg, p)).collect();
        let np = patches.len();
        let mut points = vec![0usize];
        let mut rows = Vec::new();
        for (p, pp) in patches.iter().enumerate() {
            rows.extend(pp.rows.iter().map(|&r| (p * cfg.k_max) as u32 + r));
            points.push(rows.len());
        }
        let mut levels = Vec::new();
        // offsets of the previous level's points (the input points for the first level)
        let mut prev_off = points.clone();
        for li in 0..cfg.levels.len() {
            let mut centre_pos = Vec::new();
            let mut idx = Vec::new();
            let mut starts = vec![0usize];
            let mut off = vec![0usize];
            let mut iidx = Vec::new();
            let mut iw = Vec::new();
            for (p, pp) in patches.iter().enumerate() {
                let pl = &pp.levels[li];
                let base_prev = prev_off[p] as u32;
                let base_c = *off.last().unwrap() as u32;
                centre_pos.extend_from_slice(&pl.cpos);
                idx.extend(pl.members.iter().map(|&m| base_prev + m));
                for &n in &pl.sizes {
                    starts.push(starts.last().unwrap() + n as usize);
                }
                iidx.extend(pl.interp_idx.iter().map(|&m| base_c + m));
                iw.extend_from_slice(&pl.interp_w);
                off.push(off.last().unwrap() + pl.cpos.len() / cfg.dim);
            }
            let group = GroupTanh {
                idx: Arc::new(idx),
                starts: Arc::new(starts),
                seg: Arc::new(Segments {
                    inp: prev_off.clone(),
                    out: off.clone(),
                }),
            };
            let interp = (li > 0).then(|| Interp {
                idx: Arc::new(iidx),
                w: Arc::new(iw),
                t: INTERP_NN,
                seg: Arc::new(Segments {
                    inp: off.clone(),
                    out: points.clone(),
                }),
            });
            levels.push(LevelPlan {
                centre_pos,
                group,
                interp,
            });
            prev_off = off;
        }
        Plan {
            patches: np,
            rows,
            points,
            levels,
        }
    }
}

/// One set-abstraction level's layers.
#[derive(Debug, Clone)]
struct SaLevel {
    layers: Vec<Dense>,
    reduce: Dense,
}

/// A batch ready for the network: the input rows (zero padding for the previous-work variant)
/// and their grouping.
#[derive(Debug, Clone)]
pub struct Batch {
    pub x: Vec<f32>,
    pub plan: Plan,
}

impl Batch {
    /// P patches `x` [P, k_max, F] for a network of configuration `cfg`.
    pub fn new(cfg: &NetConfig, mut x: Vec<f32>) -> Batch {
        if !cfg.masked() {
            for row in x.chunks_exact_mut(cfg.features) {
                if is_pad(row, cfg.dim) {
                    row.fill(0.0);
                }
            }
        }
        let plan = Plan::build(cfg, &x);
        Batch { x, plan }
    }
}

/// The network.
#[derive(Debug, Clone)]
pub struct UpsampleNet {
    pub cfg: NetConfig,
    levels: Vec<SaLevel>,
    /// The r branches' first layers, stacked: [r·b0, L].
    branch1: Dense,
    /// The r branches' second layers: [r, b0, b1] and [r·b1].
    branch2_w: Var,
    branch2_b: Var,
    head1: Dense,
    head2: Dense,
}

/// Gain of hidden tanh layers (Glorot-like for the He-uniform bound of [`Dense::new`]).
const GAIN: f32 = 0.7;

impl UpsampleNet {
    /// A network with seeded weights, its variables in `vm`.
    pub fn new(vm: &VarMap, cfg: &NetConfig, seed: u64) -> Result<Self> {
        if let Err(e) = cfg.validate() {
            candle_core::bail!("{e}");
        }
        let mut rng = SplitMix64(seed);
        let mut levels = Vec::new();
        let mut c_in = cfg.features;
        for (li, l) in cfg.levels.iter().enumerate() {
            let mut layers = Vec::new();
            let mut n_in = cfg.dim + c_in;
            for (j, &w) in l.widths.iter().enumerate() {
                layers.push(Dense::new(
                    vm,
                    &format!("sa{li}.l{j}"),
                    n_in,
                    w,
                    GAIN,
                    &mut rng,
                )?);
                n_in = w;
            }
            let reduce = Dense::new(
                vm,
                &format!("sa{li}.reduce"),
                n_in,
                cfg.reduce,
                GAIN,
                &mut rng,
            )?;
            c_in = n_in;
            levels.push(SaLevel { layers, reduce });
        }
        let latent = cfg.reduce * cfg.levels.len();
        let [b0, b1] = cfg.branch;
        let branch1 = Dense::new(vm, "branch.l0", latent, cfg.r * b0, GAIN, &mut rng)?;
        let bound = GAIN * (6.0 / b0 as f32).sqrt();
        let branch2_w = Var::from_vec(
            uniform(&mut rng, cfg.r * b0 * b1, bound),
            (cfg.r, b0, b1),
            &Device::Cpu,
        )?;
        let branch2_b = Var::zeros(cfg.r * b1, candle_core::DType::F32, &Device::Cpu)?;
        register(vm, "branch.l1.weight", &branch2_w);
        register(vm, "branch.l1.bias", &branch2_b);
        let head1 = Dense::new(vm, "head.l0", b1, cfg.head, GAIN, &mut rng)?;
        // a small last layer: the untrained network puts its outputs near the input points
        let head2 = Dense::new(vm, "head.l1", cfg.head, cfg.dim, 0.1, &mut rng)?;
        Ok(UpsampleNet {
            cfg: cfg.clone(),
            levels,
            branch1,
            branch2_w,
            branch2_b,
            head1,
            head2,
        })
    }

    /// The latent features of every real input point [N, reduce·levels] (appendix C).
    pub fn latent(&self, batch: &Batch) -> Result<Tensor> {
        let (x, plan) = (&batch.x, &batch.plan);
        let cfg = &self.cfg;
        let (dim, f) = (cfg.dim, cfg.features);
        let n0 = plan.rows.len();
        let mut feat0 = Vec::with_capacity(n0 * f);
        let mut pos0 = Vec::with_capacity(n0 * dim);
        for &r in &plan.rows {
            let row = &x[r as usize * f..(r as usize + 1) * f];
            feat0.extend_from_slice(row);
            pos0.extend_from_slice(&row[..dim]);
        }
        let dev = Device::Cpu;
        let mut prev_pos = Tensor::from_vec(pos0, (n0, dim), &dev)?;
        let mut prev_feat = Tensor::from_vec(feat0, (n0, f), &dev)?;
        let mut ups = Vec::new();
        for (l, lp) in self.levels.iter().zip(&plan.levels) {
            let m = lp.centre_pos.len() / dim;
            let first = &l.layers[0];
            let a = Tensor::cat(&[&prev_pos, &prev_feat], 1)?;
            let p = a.matmul(&first.weight().t()?)?;
            let cpos = Tensor::from_vec(lp.centre_pos.clone(), (m, dim), &dev)?;
            let wx = first.weight().narrow(1, 0, dim)?;
            let q = cpos.matmul(&wx.t()?)?.broadcast_sub(first.bias())?;
            let mut h = lp.group.apply(&p, &q)?;
            let last = l.layers.len() - 1;
            for layer in &l.layers[1..last] {
                h = BiasTanh::apply(&h.matmul(&layer.weight().t()?)?, layer.bias())?;
            }
            let z = h.matmul(&l.layers[last].weight().t()?)?;
            let feat = MaxBiasTanh {
                starts: lp.group.starts.clone(),
            }
            .apply(&z, l.layers[last].bias())?;
            let red = BiasTanh::apply(&feat.matmul(&l.reduce.weight().t()?)?, l.reduce.bias())?;
            ups.push(match &lp.interp {
                Some(op) => op.apply(&red)?,
                None => red,
            });
            prev_pos = cpos;
            prev_feat = feat;
        }
        Tensor::cat(&ups, 1)
    }

    /// The generated points of a batch: [Σ_p r·k_p, D], patch by patch, r consecutive points
    /// per real input row.
    pub fn forward(&self, batch: &Batch) -> Result<Tensor> {
        let (x, plan) = (&batch.x, &batch.plan);
        let cfg = &self.cfg;
        let (dim, f, r) = (cfg.dim, cfg.features, cfg.r);
        let [b0, b1] = cfg.branch;
        let n0 = plan.rows.len();
        let latent = self.latent(batch)?;
        let h = BiasTanh::apply(
            &latent.matmul(&self.branch1.weight().t()?)?,
            self.branch1.bias(),
        )?;
        // [N, r·b0] → [r, N, b0] → per-branch matmul → [N, r·b1]
        let h = h.reshape((n0, r, b0))?.transpose(0, 1)?.contiguous()?;
        let h = h.matmul(self.branch2_w.as_tensor())?;
        let h = h.transpose(0, 1)?.contiguous()?.reshape((n0, r * b1))?;
        let h = BiasTanh::apply(&h, self.branch2_b.as_tensor())?.reshape((n0 * r, b1))?;
        let h = BiasTanh::apply(&h.matmul(&self.head1.weight().t()?)?, self.head1.bias())?;
        let o = BiasTanh::apply(&h.matmul(&self.head2.weight().t()?)?, self.head2.bias())?;
        // skip connection: the input positions repeated r times
        let mut rep = Vec::with_capacity(n0 * r * dim);
        for &row in &plan.rows {
            let p = &x[row as usize * f..row as usize * f + dim];
            for _ in 0..r {
                rep.extend_from_slice(p);
            }
        }
        o + Tensor::from_vec(rep, (n0 * r, dim), &Device::Cpu)?
    }
}
