//! Signed distance fields of liquid surfaces from particles: a Zhu & Bridson (2005) particle
//! level set, redistancing to a true signed distance, resampling with proper filtering, space-time
//! stacking, and zero-level-set extraction.
//!
//! Sign convention (docs/FORMATS.md): negative inside the liquid, positive outside, world units.

pub mod mesh;
pub mod run;
pub mod sparse;

use crate::grid::{Grid, GridError};
use crate::spatial::CellGrid;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// Why an SDF could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SdfError {
    #[error("no particles to build a surface from")]
    Empty,
    #[error("the grid bounds {lo:?} to {hi:?} contain none of the particles (their bounds: {plo:?} to {phi:?})")]
    NoParticlesInBounds {
        lo: Vec<f64>,
        hi: Vec<f64>,
        plo: Vec<f32>,
        phi: Vec<f32>,
    },
    #[error("no surface inside the grid: every node is {0} the liquid")]
    NoSurface(&'static str),
    #[error("invalid grid: {0}")]
    Grid(#[from] GridError),
    #[error("{0}")]
    Invalid(String),
}

/// Where the grid lies: node 0 at `lo`, uniform spacing, covering `hi`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement<const D: usize> {
    pub origin: [f64; D],
    pub spacing: f64,
    pub dims: [usize; D],
}

impl<const D: usize> Placement<D> {
    /// A grid over `[lo, hi]` with `res` cells along the longest axis, or spacing `dx`.
    pub fn new(
        lo: [f64; D],
        hi: [f64; D],
        res: Option<usize>,
        dx: Option<f64>,
    ) -> Result<Self, SdfError> {
        if (0..D).any(|a| !(hi[a] > lo[a]) || !lo[a].is_finite() || !hi[a].is_finite()) {
            return Err(SdfError::Invalid(format!(
                "empty or invalid bounds {lo:?} to {hi:?}"
            )));
        }
        let longest = (0..D).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
        let spacing = match (res, dx) {
            (_, Some(dx)) if dx > 0.0 && dx.is_finite() => dx,
            (Some(n), None) if n >= 1 => longest / n as f64,
            _ => {
                return Err(SdfError::Invalid(
                    "give a positive --res N or --dx H".into(),
                ))
            }
        };
        let dims = std::array::from_fn(|a| {
            ((hi[a] - lo[a]) / spacing - 1e-9).ceil().max(1.0) as usize + 1
        });
        Ok(Placement {
            origin: lo,
            spacing,
            dims,
        })
    }

    pub fn spacing_vec(&self) -> [f64; D] {
        [self.spacing; D]
    }
}

/// Parameters of the particle level set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelSetParams {
    /// Particle spacing s of the input (world units).
    pub spacing: f64,
    /// Kernel radius R of the weighted averages, in units of s (Zhu & Bridson: 2; default 3,
    /// smoother on lattice-sampled liquids).
    pub kernel_radius: f64,
    /// Multiplies the calibrated particle radius r̄.
    pub radius_scale: f64,
}

impl LevelSetParams {
    pub fn new(spacing: f64) -> Self {
        LevelSetParams {
            spacing,
            kernel_radius: 3.0,
            radius_scale: 1.0,
        }
    }
}

/// k(s) = max(0, 1 − s²)³, Zhu & Bridson's kernel on s = |x − x_i|/R.
#[inline(always)]
pub(crate) fn zb_kernel(d2_over_r2: f32) -> f32 {
    let t = 1.0 - d2_over_r2;
    if t > 0.0 {
        t * t * t
    } else {
        0.0
    }
}

/// Whether a coarse cell of diagonal `diag` may be settled as outside when no particle is within
/// R of any of its corners: every point of it is then at least R − diag from the particles,
/// which keeps the level set positive when that is at least 1.5 r̄.
fn zb_kernel_radius_ok(diag: f64, rk: f32, rbar: f32) -> bool {
    diag <= rk as f64 - 1.5 * rbar as f64
}

/// The particle radius r̄ that puts the zero level set of a flat, lattice-sampled liquid at its
/// volume boundary (half a spacing beyond the outermost particle centres): the weighted mean x̄
/// lies inside the last layer, so r̄ = |x − x̄| for nodes on that boundary, averaged over lateral
/// offsets. (≈ 0.67 s in 2D and 3D for R = 2s.)
pub fn calibrated_radius<const D: usize>(s: f64, kernel_radius: f64) -> f64 {
    let rk = kernel_radius * s;
    let n = kernel_radius.ceil() as i64 + 1;
    let lat_n = (2 * n + 1) as usize;
    let offsets = [0.0, 0.25, 0.5];
    let mut total = 0.0;
    for &off in &offsets {
        // node at lateral (off·s, …) and height s/2 above the top layer (height 0)
        let node: [f64; D] = std::array::from_fn(|a| if a + 1 < D { off * s } else { 0.5 * s });
        let mut sw = 0.0;
        let mut sx = [0.0; D];
        for l in 0..lat_n.pow(D as u32 - 1) {
            for k in 0..=n {
                let mut ll = l;
                let p: [f64; D] = std::array::from_fn(|a| {
                    if a + 1 < D {
                        let c = ((ll % lat_n) as i64 - n) as f64 * s;
                        ll /= lat_n;
                        c
                    } else {
                        -(k as f64) * s
                    }
                });
                let d2: f64 = (0..D).map(|a| (p[a] - node[a]).powi(2)).sum();
                let w = zb_kernel((d2 / (rk * rk)) as f32) as f64;
                sw += w;
                for a in 0..D {
                    sx[a] += w * p[a];
                }
            }
        }
        total += (0..D)
            .map(|a| (node[a] - sx[a] / sw).powi(2))
            .sum::<f64>()
            .sqrt();
    }
    total / offsets.len() as f64
}

/// Σw and Σw·p over candidate particles (coordinates in `cand`, padded to a multiple of LANES
/// with far points), in LANES independent partial sums added at the end.
#[inline(always)]
fn lane_sums<const D: usize, const LANES: usize>(
    x: &[f32; D],
    cand: &[Vec<f32>; D],
    padded: usize,
    inv_r2: f32,
) -> (f32, [f32; D]) {
    let mut sw = [0f32; LANES];
    let mut sx = [[0f32; LANES]; D];
    for k in (0..padded).step_by(LANES) {
        let mut d2 = [0f32; LANES];
        for a in 0..D {
            let ca = &cand[a][k..k + LANES];
            for l in 0..LANES {
                let d = x[a] - ca[l];
                d2[l] += d * d;
            }
        }
        let mut w = [0f32; LANES];
        for l in 0..LANES {
            let t = (1.0 - d2[l] * inv_r2).max(0.0);
            w[l] = t * t * t;
            sw[l] += w[l];
        }
        for a in 0..D {
            let ca = &cand[a][k..k + LANES];
            for l in 0..LANES {
                sx[a][l] += w[l] * ca[l];
            }
        }
    }
    (sw.iter().sum(), std::array::from_fn(|a| sx[a].iter().sum()))
}

/// Evaluates the Zhu & Bridson particle level set at single points: φ(x) = |x − x̄(x)| − r̄, where
/// x̄ is the k-weighted mean of the particles within R; +R where no particle is within R.
pub struct LevelSet<'a, const D: usize> {
    pos: &'a [[f32; D]],
    cells: CellGrid<D>,
    /// Kernel radius R (world units).
    pub rk: f32,
    /// Particle radius r̄ (world units).
    pub rbar: f32,
    inv_r2: f32,
}

impl<'a, const D: usize> LevelSet<'a, D> {
    /// Binned in cells of half the kernel radius: 5^D cells around a point instead of 3^D of
    /// the radius.
    pub fn new(pos: &'a [[f32; D]], prm: &LevelSetParams) -> Self {
        Self::with_cells(pos, prm, 0.5)
    }

    /// Binned in cells of `frac` kernel radii (finer cells visit fewer particles beyond the
    /// radius, at more cells per query).
    pub fn with_cells(pos: &'a [[f32; D]], prm: &LevelSetParams, frac: f32) -> Self {
        let s = prm.spacing;
        let rk = (prm.kernel_radius * s) as f32;
        let rbar = (calibrated_radius::<D>(s, prm.kernel_radius) * prm.radius_scale) as f32;
        LevelSet {
            pos,
            cells: CellGrid::build(frac * rk, pos),
            rk,
            rbar,
            inv_r2: 1.0 / (rk * rk),
        }
    }

    #[inline]
    pub fn eval(&self, x: [f32; D]) -> f32 {
        let mut sw = 0.0f32;
        let mut sx = [0.0f32; D];
        let pos = self.pos;
        self.cells.for_each_neighbor(pos, x, self.rk, |j, _, d2| {
            let w = zb_kernel(d2 * self.inv_r2);
            sw += w;
            let pj = pos[j as usize];
            for a in 0..D {
                sx[a] += w * pj[a];
            }
        });
        self.finish(x, sw, sx)
    }

    #[inline]
    fn finish(&self, x: [f32; D], sw: f32, sx: [f32; D]) -> f32 {
        if sw > 0.0 {
            let d2: f32 = (0..D).map(|a| (x[a] - sx[a] / sw).powi(2)).sum();
            d2.sqrt() - self.rbar
        } else {
            self.rk
        }
    }

    /// [`LevelSet::eval`] at several nearby points (a block's nodes): the particles within
    /// R + the points' radius of their centre are gathered once, coordinate by coordinate, and
    /// every point sums over that list in `LANES` independent lanes (vectorised; a fixed order).
    pub fn eval_many(&self, xs: &[[f32; D]], out: &mut [f32]) {
        const LANES: usize = 8;
        if xs.is_empty() {
            return;
        }
        let (lo, hi) = bounds(xs);
        let c: [f32; D] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
        let half = (0..D)
            .map(|a| (0.5 * (hi[a] - lo[a])).powi(2))
            .sum::<f32>()
            .sqrt();
        let mut cand: [Vec<f32>; D] = std::array::from_fn(|_| Vec::new());
        self.cells
            .for_each_neighbor(self.pos, c, self.rk + half, |j, _, _| {
                let p = self.pos[j as usize];
                for a in 0..D {
                    cand[a].push(p[a]);
                }
            });
        let n = cand[0].len();
        // padding far away: zero weight
        let padded = n.div_ceil(LANES) * LANES;
        for a in 0..D {
            cand[a].resize(padded, 1e18);
        }
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2_fma() {
            // SAFETY: the CPU has AVX2 (checked just above)
            unsafe { self.sums_avx2::<LANES>(xs, out, &cand, padded) };
            return;
        }
        self.sums::<LANES>(xs, out, &cand, padded);
    }

    #[inline(always)]
    fn sums<const LANES: usize>(
        &self,
        xs: &[[f32; D]],
        out: &mut [f32],
        cand: &[Vec<f32>; D],
        padded: usize,
    ) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            let (total, sxa) = lane_sums::<D, LANES>(x, cand, padded, self.inv_r2);
            *o = self.finish(*x, total, sxa);
        }
    }

    /// [`Self::sums`] with 256-bit registers: the same operations lane for lane (no FMA), so the
    /// same values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sums_avx2<const LANES: usize>(
        &self,
        xs: &[[f32; D]],
        out: &mut [f32],
        cand: &[Vec<f32>; D],
        padded: usize,
    ) {
        use std::arch::x86_64::*;
        debug_assert_eq!(LANES, 8);
        let (zero, one) = (_mm256_setzero_ps(), _mm256_set1_ps(1.0));
        let ir = _mm256_set1_ps(self.inv_r2);
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            let xv: [__m256; D] = std::array::from_fn(|a| _mm256_set1_ps(x[a]));
            let mut sw = zero;
            let mut sx = [zero; D];
            let mut k = 0;
            while k < padded {
                let mut d2 = zero;
                let mut c = [zero; D];
                for a in 0..D {
                    // SAFETY: k + 8 ≤ padded = every cand[a]'s length
                    c[a] = _mm256_loadu_ps(cand[a].as_ptr().add(k));
                    let d = _mm256_sub_ps(xv[a], c[a]);
                    d2 = _mm256_add_ps(d2, _mm256_mul_ps(d, d));
                }
                let t = _mm256_max_ps(_mm256_sub_ps(one, _mm256_mul_ps(d2, ir)), zero);
                let w = _mm256_mul_ps(_mm256_mul_ps(t, t), t);
                sw = _mm256_add_ps(sw, w);
                for a in 0..D {
                    sx[a] = _mm256_add_ps(sx[a], _mm256_mul_ps(w, c[a]));
                }
                k += 8;
            }
            let hsum = |v: __m256| -> f32 {
                let mut l = [0f32; 8];
                _mm256_storeu_ps(l.as_mut_ptr(), v);
                l.iter().sum()
            };
            *o = self.finish(*x, hsum(sw), std::array::from_fn(|a| hsum(sx[a])));
        }
    }
}

/// The Zhu & Bridson particle level set φ(x) = |x − x̄(x)| − r̄ on the grid, where x̄ is the
/// k-weighted mean of the particles within R; nodes with no particle within R get +R.
pub fn particle_level_set<const D: usize>(
    pos: &[[f32; D]],
    prm: &LevelSetParams,
    at: &Placement<D>,
) -> Result<Grid<D>, SdfError> {
    if pos.is_empty() {
        return Err(SdfError::Empty);
    }
    let ls = LevelSet::new(pos, prm);
    let (rk, rbar) = (ls.rk, ls.rbar);
    let eval = |x: [f32; D]| ls.eval(x);
    let to32 = |p: [f64; D]| -> [f32; D] { std::array::from_fn(|a| p[a] as f32) };
    // a grid twice as coarse first: fine nodes whose coarse cell corners are all well inside
    // (φ < −0.9 r̄: the averaged position is nearly the node itself) only need the sign,
    // which redistancing keeps; they skip the expensive weighted sums
    let coarse_dims: [usize; D] = std::array::from_fn(|a| (at.dims[a] - 1).div_ceil(2) + 1);
    let mut coarse = Grid::zeros(coarse_dims, at.origin, [2.0 * at.spacing; D], 1)?;
    let cmeta = coarse.zeros_like(1);
    coarse
        .data_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(lin, v)| *v = eval(to32(cmeta.position(cmeta.unlinear(lin)))));
    let mut g = Grid::zeros(at.dims, at.origin, at.spacing_vec(), 1)?;
    let meta = g.zeros_like(1);
    let far_skip_ok = 2.0 * at.spacing * (D as f64).sqrt() < 0.5 * rk as f64;
    g.data_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(lin, v)| {
            let idx = meta.unlinear(lin);
            // deep inside: all coarse corners below −0.9 r̄; far outside: no particle within R
            // of any coarse corner, so none within R − (coarse diagonal) of the node, where φ
            // is clearly positive and far from the zero set
            let (mut inside, mut empty) = (true, true);
            for corner in 0..(1usize << D) {
                let c: [usize; D] = std::array::from_fn(|a| {
                    ((idx[a] / 2) + ((corner >> a) & 1)).min(coarse_dims[a] - 1)
                });
                let cv = coarse.get(c, 0);
                inside &= cv < -0.9 * rbar;
                empty &= cv >= rk;
                if !inside && !empty {
                    break;
                }
            }
            *v = if inside {
                -rbar
            } else if empty && far_skip_ok {
                rk
            } else {
                eval(to32(meta.position(idx)))
            };
        });
    Ok(g)
}

/// A scalar field on the nodes of a uniform grid, stored densely ([`Grid`]) or in blocks
/// ([`sparse::SparseGrid`]): what interface sampling, redistancing and surface nets read.
/// Nodes are addressed by index; the stored ones also by a slot (dense: the linear index), so
/// that per-node work can run over the slots in parallel and in a fixed order.
pub trait NodeField<const D: usize>: Sync {
    fn dims(&self) -> [usize; D];
    fn origin(&self) -> [f64; D];
    fn spacing(&self) -> [f64; D];
    /// The value at a node inside `dims` (a background value where nothing is stored).
    fn value(&self, idx: [usize; D]) -> f32;
    /// Slots are 0..num_slots().
    fn num_slots(&self) -> usize;
    /// The node a slot holds (None: a slot beyond the grid's last node).
    fn node_of_slot(&self, slot: usize) -> Option<[usize; D]>;
    /// The slot holding a node (None: not stored).
    fn slot_of(&self, idx: [usize; D]) -> Option<usize>;

    /// Slots in units of `n` (blocks) whose cells (by lowest corner) are known to have one
    /// sign at all corners, so that surface extraction can skip them: `(n, flag per unit)`.
    fn uniform_cells(&self) -> Option<(usize, Vec<bool>)> {
        None
    }

    fn position(&self, idx: [usize; D]) -> [f64; D] {
        let (o, h) = (self.origin(), self.spacing());
        std::array::from_fn(|a| o[a] + idx[a] as f64 * h[a])
    }

    /// Central-difference gradient at a node (one-sided at the grid's border), world units.
    fn gradient_at(&self, idx: [usize; D]) -> [f32; D] {
        crate::grid::central_difference(self.dims(), self.spacing(), idx, |i| self.value(i))
    }
}

impl<const D: usize> NodeField<D> for Grid<D> {
    fn dims(&self) -> [usize; D] {
        Grid::dims(self)
    }
    fn origin(&self) -> [f64; D] {
        Grid::origin(self)
    }
    fn spacing(&self) -> [f64; D] {
        Grid::spacing(self)
    }
    #[inline]
    fn value(&self, idx: [usize; D]) -> f32 {
        self.get(idx, 0)
    }
    fn num_slots(&self) -> usize {
        self.num_nodes()
    }
    fn node_of_slot(&self, slot: usize) -> Option<[usize; D]> {
        Some(self.unlinear(slot))
    }
    fn slot_of(&self, idx: [usize; D]) -> Option<usize> {
        Some(self.linear(idx))
    }
}

/// Points where the linear interpolant of φ crosses zero along grid edges, in slot order.
pub fn interface_points<const D: usize, F: NodeField<D>>(phi: &F) -> Vec<[f32; D]> {
    let dims = phi.dims();
    let h = phi.spacing();
    (0..phi.num_slots())
        .into_par_iter()
        .flat_map_iter(|slot| {
            let idx = phi.node_of_slot(slot);
            let a0 = idx.map_or(0.0, |i| phi.value(i));
            let x = idx.map_or([0.0; D], |i| phi.position(i));
            (0..D).filter_map(move |a| {
                let idx = idx?;
                if idx[a] + 1 >= dims[a] {
                    return None;
                }
                let mut j = idx;
                j[a] += 1;
                let b = phi.value(j);
                if (a0 < 0.0) == (b < 0.0) {
                    return None;
                }
                let t = (a0 / (a0 - b)) as f64;
                Some(std::array::from_fn(|c| {
                    (x[c] + if c == a { t * h[a] } else { 0.0 }) as f32
                }))
            })
        })
        .collect()
}

/// Unit normals ∇φ/|∇φ| at interface samples, interpolated multilinearly from the central
/// differences at the corners of each sample's cell (no gradient grid: it would triple the
/// memory of a 257³ run).
pub fn interface_normals<const D: usize, F: NodeField<D>>(
    phi: &F,
    pts: &[[f32; D]],
) -> Vec<[f32; D]> {
    let (dims, o, h) = (phi.dims(), phi.origin(), phi.spacing());
    pts.par_iter()
        .map(|p| {
            let u: [f64; D] = std::array::from_fn(|a| (p[a] as f64 - o[a]) / h[a]);
            let base: [usize; D] = std::array::from_fn(|a| {
                (u[a].floor().max(0.0) as usize).min(dims[a].saturating_sub(2))
            });
            let mut n = [0f32; D];
            for corner in 0..(1usize << D) {
                let mut w = 1.0f64;
                let idx: [usize; D] = std::array::from_fn(|a| {
                    let t = (u[a] - base[a] as f64).clamp(0.0, 1.0);
                    let bit = (corner >> a) & 1;
                    w *= if bit == 1 { t } else { 1.0 - t };
                    (base[a] + bit).min(dims[a] - 1)
                });
                if w > 0.0 {
                    let g = phi.gradient_at(idx);
                    for a in 0..D {
                        n[a] += (w as f32) * g[a];
                    }
                }
            }
            let len = n.iter().map(|x| x * x).sum::<f32>().sqrt();
            if len > 0.0 {
                n.map(|x| x / len)
            } else {
                [0.0; D]
            }
        })
        .collect()
}

/// Interface samples with their normals, and for each sample the samples within 1.5 cells of it
/// (the near band's blend reads the list of a node's nearest sample).
pub(crate) struct Interface<const D: usize> {
    pub pts: Vec<[f32; D]>,
    pub normals: Vec<[f32; D]>,
    /// CSR: the neighbours of sample k are `nb[start[k]..start[k + 1]]`, in the cell grid's order.
    start: Vec<u32>,
    nb: Vec<u32>,
    cell: f32,
}

impl<const D: usize> Interface<D> {
    pub fn new<F: NodeField<D>>(phi: &F, pts: Vec<[f32; D]>) -> Self {
        let normals = interface_normals(phi, &pts);
        let cell = phi.spacing().iter().cloned().fold(0.0, f64::max) as f32;
        let bins = CellGrid::build(1.5 * cell, &pts);
        let lists: Vec<Vec<u32>> = pts
            .par_iter()
            .map(|c0| {
                let mut l = Vec::new();
                bins.for_each_neighbor(&pts, *c0, 1.5 * cell, |j, _, _| l.push(j));
                l
            })
            .collect();
        let mut start = Vec::with_capacity(pts.len() + 1);
        start.push(0u32);
        for l in &lists {
            start.push(start.last().unwrap() + l.len() as u32);
        }
        let nb = lists.concat();
        Interface {
            pts,
            normals,
            start,
            nb,
            cell,
        }
    }

    /// The near band's distance at `q` whose nearest sample is `nearest` at squared distance
    /// `d2`: the distance to the tangent planes of the samples around the nearest one whose foot
    /// points lie within one cell, blended by 1/(lateral² + cell²/4).
    pub fn blend(&self, q: [f32; D], nearest: usize, d2: f32) -> f32 {
        let cell = self.cell;
        let (mut sw, mut sd) = (0.0f32, 0.0f32);
        let (s, e) = (
            self.start[nearest] as usize,
            self.start[nearest + 1] as usize,
        );
        for &j in &self.nb[s..e] {
            let (c, n) = (self.pts[j as usize], self.normals[j as usize]);
            let r2: f32 = (0..D).map(|a| (q[a] - c[a]).powi(2)).sum();
            let along: f32 = (0..D).map(|a| (q[a] - c[a]) * n[a]).sum();
            let lateral2 = (r2 - along * along).max(0.0);
            if lateral2 <= cell * cell {
                let w = 1.0 / (lateral2 + 0.25 * cell * cell);
                sw += w;
                sd += w * along.abs();
            }
        }
        if sw > 0.0 {
            sd / sw
        } else {
            d2.sqrt()
        }
    }
}

/// The splat of the near band: for every node within `near` of a sample, the key
/// (d² bits << 32) | sample index of its nearest sample, as an atomic minimum per slot.
pub(crate) fn splat_nearest<const D: usize, F: NodeField<D>>(
    phi: &F,
    pts: &[[f32; D]],
    near: f32,
) -> Vec<std::sync::atomic::AtomicU64> {
    use std::sync::atomic::{AtomicU64, Ordering};
    let (dims, o, h) = (phi.dims(), phi.origin(), phi.spacing());
    let best: Vec<AtomicU64> = (0..phi.num_slots())
        .map(|_| AtomicU64::new(u64::MAX))
        .collect();
    let inv_h: [f64; D] = h.map(|x| 1.0 / x);
    pts.par_iter().enumerate().for_each(|(k, p)| {
        let lo: [usize; D] = std::array::from_fn(|a| {
            (((p[a] - near) as f64 - o[a]) * inv_h[a]).ceil().max(0.0) as usize
        });
        let hi: [usize; D] = std::array::from_fn(|a| {
            ((((p[a] + near) as f64 - o[a]) * inv_h[a]).floor() as usize).min(dims[a] - 1)
        });
        if (0..D).any(|a| lo[a] > hi[a]) {
            return;
        }
        // rows along x, each cut to the ball's chord
        let mut idx = lo;
        let near2 = near * near;
        loop {
            // the other axes' squared offsets, summed after x's as the per-node form did
            let t: [f32; D] = std::array::from_fn(|a| {
                if a == 0 {
                    0.0
                } else {
                    ((o[a] + idx[a] as f64 * h[a]) as f32 - p[a]).powi(2)
                }
            });
            let r2: f32 = t[1..].iter().sum();
            if r2 <= near2 {
                let half = (near2 - r2).sqrt();
                let x0 = (((p[0] - half) as f64 - o[0]) * inv_h[0])
                    .ceil()
                    .max(lo[0] as f64) as usize;
                let x1 = ((((p[0] + half) as f64 - o[0]) * inv_h[0]).floor().max(0.0) as usize)
                    .min(hi[0]);
                for i in x0..=x1 {
                    let dx = (o[0] + i as f64 * h[0]) as f32 - p[0];
                    let d2 = t[1..].iter().fold(dx * dx, |s, v| s + v);
                    if d2 <= near2 {
                        idx[0] = i;
                        if let Some(slot) = phi.slot_of(idx) {
                            let key = ((d2.to_bits() as u64) << 32) | k as u64;
                            // most candidates lose: a plain load first spares their CAS loop
                            if key < best[slot].load(Ordering::Relaxed) {
                                best[slot].fetch_min(key, Ordering::Relaxed);
                            }
                        }
                    }
                }
                idx[0] = lo[0];
            }
            if !crate::grid::next_index(&mut idx, &lo, &hi, 1) {
                return;
            }
        }
    });
    best
}

/// Replaces φ by the signed distance to its zero level set, clamped to ±`band` if given.
///
/// The interface is sampled at every grid-edge crossing, with its normal (∇φ there).
/// - Near band (nodes within `NEAR` cells of a sample): every sample splats onto the nodes
///   around it, keeping the nearest per node (an atomic minimum); the node's distance is then the
///   distance to the tangent planes of the samples around that nearest one whose foot points lie
///   within one cell, blended by 1/(lateral² + cell²/4) — exact for flat pieces, second order on
///   curved ones, and smooth across samples.
/// - Far field: the exact distance to the nearest sample (kd-tree) on a grid `FAR_COARSENING`
///   times coarser, interpolated multilinearly (the distance is 1-Lipschitz, so the error is a
///   fraction of a coarse cell far from the surface), and never below the near band's width.
///
/// The sign of φ is kept. Errors if φ has no zero crossing.
pub fn redistance<const D: usize>(phi: &mut Grid<D>, band: Option<f64>) -> Result<(), SdfError> {
    use std::sync::atomic::Ordering;
    const NEAR: f64 = 4.0;
    const FAR_COARSENING: usize = 4;
    let pts = interface_points(&*phi);
    if pts.is_empty() {
        let all_in = phi.data().iter().all(|&v| v < 0.0);
        return Err(SdfError::NoSurface(if all_in {
            "inside"
        } else {
            "outside"
        }));
    }
    let h = phi.spacing();
    let cell = h.iter().cloned().fold(0.0, f64::max) as f32;
    let dims = phi.dims();
    let o = phi.origin();
    let near = (NEAR as f32) * cell;
    let best = splat_nearest(&*phi, &pts, near);
    let meta = phi.zeros_like(1);
    // far field on a coarser grid: the nearest sample per coarse node, seeded from the near
    // band and propagated by closest-point sweeps in all 2^D orders (each node adopts a
    // neighbour's sample when it is closer), then the distance to it
    let f = FAR_COARSENING;
    let coarse_dims: [usize; D] = std::array::from_fn(|a| (dims[a] - 1).div_ceil(f) + 1);
    let coarse_h: [f64; D] = std::array::from_fn(|a| h[a] * f as f64);
    let mut far = Grid::zeros(coarse_dims, o, coarse_h, 1)?;
    let cmeta = far.zeros_like(1);
    let cpos = |lin: usize| -> [f32; D] {
        let x = cmeta.position(cmeta.unlinear(lin));
        std::array::from_fn(|a| x[a] as f32)
    };
    let dist2 =
        |x: [f32; D], k: u32| -> f32 { (0..D).map(|a| (x[a] - pts[k as usize][a]).powi(2)).sum() };
    // take sample k for the node at x when it is closer than the current one
    let adopt = |x: [f32; D], k: u32, cur: &mut u32, cur_d: &mut f32| {
        if k != u32::MAX && k != *cur {
            let d = dist2(x, k);
            if d < *cur_d {
                *cur = k;
                *cur_d = d;
            }
        }
    };
    let mut nearest: Vec<u32> = (0..far.num_nodes())
        .into_par_iter()
        .map(|lin| {
            let c = cmeta.unlinear(lin);
            let fine: [usize; D] = std::array::from_fn(|a| (c[a] * f).min(dims[a] - 1));
            let key = best[meta.linear(fine)].load(Ordering::Relaxed);
            if key == u64::MAX {
                u32::MAX
            } else {
                (key & 0xffff_ffff) as u32
            }
        })
        .collect();
    if nearest.iter().all(|&k| k == u32::MAX) {
        // a grid too coarse for the band to reach a coarse node: seed by brute force
        let tree: ImmutableKdTree<f32, D> = ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| SdfError::Invalid(format!("kd-tree: {e:?}")))?;
        nearest.par_iter_mut().enumerate().for_each(|(lin, k)| {
            *k = tree
                .query(&cpos(lin))
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .item as u32;
        });
    }
    let ncoarse = far.num_nodes();
    let stride: [usize; D] = std::array::from_fn(|a| coarse_dims[..a].iter().product());
    for _round in 0..2 {
        for order in 0..(1usize << D) {
            for step in 0..ncoarse {
                // walk the grid with axis a reversed when bit a of `order` is set
                let mut rest = step;
                let mut lin = 0;
                let mut c = [0usize; D];
                for a in 0..D {
                    let i = rest % coarse_dims[a];
                    rest /= coarse_dims[a];
                    c[a] = if (order >> a) & 1 == 1 {
                        coarse_dims[a] - 1 - i
                    } else {
                        i
                    };
                    lin += c[a] * stride[a];
                }
                let x = cpos(lin);
                let (mut cur, mut cur_d) = (u32::MAX, f32::INFINITY);
                adopt(x, nearest[lin], &mut cur, &mut cur_d);
                for a in 0..D {
                    // the neighbour already visited in this sweep
                    let prev = if (order >> a) & 1 == 1 {
                        (c[a] + 1 < coarse_dims[a]).then(|| lin + stride[a])
                    } else {
                        (c[a] > 0).then(|| lin - stride[a])
                    };
                    if let Some(nb) = prev {
                        adopt(x, nearest[nb], &mut cur, &mut cur_d);
                    }
                }
                nearest[lin] = cur;
            }
        }
    }
    // axis sweeps miss some diagonal routes: relax over the full 3^D stencil (Jacobi)
    for _ in 0..2 {
        nearest = (0..ncoarse)
            .into_par_iter()
            .map(|lin| {
                let c = cmeta.unlinear(lin);
                let x = cpos(lin);
                let (mut cur, mut cur_d) = (u32::MAX, f32::INFINITY);
                adopt(x, nearest[lin], &mut cur, &mut cur_d);
                for nb in 0..3usize.pow(D as u32) {
                    let mut r = nb;
                    let mut ok = true;
                    let mut j = 0usize;
                    for a in 0..D {
                        let off = (r % 3) as isize - 1;
                        r /= 3;
                        let ca = c[a] as isize + off;
                        ok &= ca >= 0 && (ca as usize) < coarse_dims[a];
                        j += (ca.max(0) as usize) * stride[a];
                    }
                    if ok {
                        adopt(x, nearest[j], &mut cur, &mut cur_d);
                    }
                }
                cur
            })
            .collect();
    }
    far.data_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(lin, v)| *v = dist2(cpos(lin), nearest[lin]).sqrt());
    let iface = Interface::new(&*phi, pts);
    let band = band.map(|b| b as f32);
    phi.data_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(lin, v)| {
            let key = best[lin].load(Ordering::Relaxed);
            let q0 = meta.position(meta.unlinear(lin));
            let q: [f32; D] = std::array::from_fn(|a| q0[a] as f32);
            let d = if key == u64::MAX {
                far.sample(q0).max(near)
            } else {
                iface.blend(
                    q,
                    (key & 0xffff_ffff) as usize,
                    f32::from_bits((key >> 32) as u32),
                )
            };
            let d = band.map_or(d, |b| d.min(b));
            *v = if *v < 0.0 { -d } else { d };
        });
    Ok(())
}

/// A frame's signed distance field: particle level set, then redistancing.
pub fn sdf_from_particles<const D: usize>(
    pos: &[[f32; D]],
    prm: &LevelSetParams,
    at: &Placement<D>,
    band: Option<f64>,
) -> Result<Grid<D>, SdfError> {
    if pos.is_empty() {
        return Err(SdfError::Empty);
    }
    check_in_bounds(pos, at)?;
    let mut g = particle_level_set(pos, prm, at)?;
    redistance(&mut g, band)?;
    Ok(g)
}

/// Errors unless some particle lies inside the grid's box.
pub fn check_in_bounds<const D: usize>(
    pos: &[[f32; D]],
    at: &Placement<D>,
) -> Result<(), SdfError> {
    if pos.is_empty() {
        return Err(SdfError::Empty);
    }
    let hi: [f64; D] = std::array::from_fn(|a| at.origin[a] + (at.dims[a] - 1) as f64 * at.spacing);
    let inside = pos
        .iter()
        .any(|x| (0..D).all(|a| (x[a] as f64) >= at.origin[a] && (x[a] as f64) <= hi[a]));
    if !inside {
        let (plo, phi) = bounds(pos);
        return Err(SdfError::NoParticlesInBounds {
            lo: at.origin.to_vec(),
            hi: hi.to_vec(),
            plo: plo.to_vec(),
            phi: phi.to_vec(),
        });
    }
    Ok(())
}

/// Bounds of a point set.
pub fn bounds<const D: usize>(pos: &[[f32; D]]) -> ([f32; D], [f32; D]) {
    let mut lo = [f32::INFINITY; D];
    let mut hi = [f32::NEG_INFINITY; D];
    for x in pos {
        for a in 0..D {
            lo[a] = lo[a].min(x[a]);
            hi[a] = hi[a].max(x[a]);
        }
    }
    (lo, hi)
}

/// Median nearest-neighbour distance of (up to 2000 of) the points: the spacing of a frame whose
/// producer is unknown.
pub fn estimate_spacing<const D: usize>(pos: &[[f32; D]]) -> Option<f64> {
    if pos.len() < 2 {
        return None;
    }
    let tree: ImmutableKdTree<f32, D> = ImmutableKdTree::new_from_slice(pos).ok()?;
    let step = (pos.len() / 2000).max(1);
    let mut d: Vec<f32> = pos
        .iter()
        .step_by(step)
        .map(|q| {
            let r = tree
                .query(q)
                .nearest_n::<SquaredEuclidean<f32>>(std::num::NonZero::new(2).unwrap())
                .execute();
            r.get(1).map_or(0.0, |x| x.distance.sqrt())
        })
        .filter(|&x| x > 0.0)
        .collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(|a, b| a.partial_cmp(b).unwrap());
    Some(d[d.len() / 2] as f64)
}

/// Resamples `g` along `axis` to `n` nodes spanning the same extent. Down-sampling filters with a
/// tent of half-width ceil(max(1, step)) input nodes (step = old/new node spacing); values beyond the
/// ends are extended antisymmetrically (f(−j) = 2f(0) − f(j)), so linear fields are reproduced
/// exactly everywhere, the ends included.
pub fn resample_axis<const D: usize>(
    g: &Grid<D>,
    axis: usize,
    n: usize,
) -> Result<Grid<D>, SdfError> {
    let dims = g.dims();
    let m = dims[axis];
    if n == 0 || m == 0 {
        return Err(SdfError::Invalid("cannot resample to zero nodes".into()));
    }
    let mut nd = dims;
    nd[axis] = n;
    let step = if n > 1 {
        (m - 1) as f64 / (n - 1) as f64
    } else {
        0.0
    };
    let mut sp = g.spacing();
    if n > 1 {
        sp[axis] *= step;
    }
    let nc = g.ncomp();
    let mut out = Grid::zeros(nd, g.origin(), sp, nc)?;
    // an integer half-width keeps the knots on input nodes, which gives linear precision
    let k = step.max(1.0).ceil();
    let meta = out.zeros_like(1);
    let fetch = |idx: [usize; D], j: i64, c: usize| -> f64 {
        let last = (m - 1) as i64;
        let at = |jj: i64| {
            let mut i = idx;
            i[axis] = jj as usize;
            g.get(i, c) as f64
        };
        if m == 1 {
            at(0)
        } else if j < 0 {
            2.0 * at(0) - at((-j).min(last))
        } else if j > last {
            2.0 * at(last) - at((2 * last - j).max(0))
        } else {
            at(j)
        }
    };
    out.data_mut()
        .par_chunks_mut(nc)
        .enumerate()
        .for_each(|(lin, o)| {
            let idx = meta.unlinear(lin);
            let center = idx[axis] as f64 * step;
            let j0 = (center - k).floor() as i64;
            let j1 = (center + k).ceil() as i64;
            for (c, oc) in o.iter_mut().enumerate() {
                let (mut sw, mut s) = (0.0, 0.0);
                for j in j0..=j1 {
                    let w = 1.0 - ((j as f64 - center).abs() / k);
                    if w > 0.0 {
                        sw += w;
                        s += w * fetch(idx, j, c);
                    }
                }
                *oc = (s / sw) as f32;
            }
        });
    Ok(out)
}

/// Stacks equally placed grids of dimension `D` (frames) into one grid of dimension `E = D + 1`
/// with time as the last axis: node (…, k) is frame k at time `t0 + k·dt`. In the x-fastest
/// layout this is the concatenation of the frames' data.
pub fn stack<const D: usize, const E: usize>(
    frames: &[Grid<D>],
    t0: f64,
    dt: f64,
) -> Result<Grid<E>, SdfError> {
    assert_eq!(E, D + 1, "stacking adds one axis");
    let first = frames
        .first()
        .ok_or_else(|| SdfError::Invalid("no frames to stack".into()))?;
    for (k, f) in frames.iter().enumerate() {
        if f.dims() != first.dims()
            || f.origin() != first.origin()
            || f.spacing() != first.spacing()
            || f.ncomp() != first.ncomp()
        {
            return Err(SdfError::Invalid(format!(
                "frame {k} has a different grid placement from frame 0"
            )));
        }
    }
    let dims: [usize; E] =
        std::array::from_fn(|a| if a < D { first.dims()[a] } else { frames.len() });
    let origin: [f64; E] = std::array::from_fn(|a| if a < D { first.origin()[a] } else { t0 });
    let spacing: [f64; E] = std::array::from_fn(|a| if a < D { first.spacing()[a] } else { dt });
    let mut data = Vec::with_capacity(first.data().len() * frames.len());
    for f in frames {
        data.extend_from_slice(f.data());
    }
    Ok(Grid::from_vec(dims, origin, spacing, first.ncomp(), data)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_reproduces_linear_fields() {
        let g = Grid::<3>::from_fn([21, 9, 5], [0.0, 1.0, -1.0], [0.1, 0.2, 0.3], |p| {
            (2.0 * p[0] - 3.0 * p[1] + 0.5 * p[2] + 1.0) as f32
        })
        .unwrap();
        for (axis, n) in [(0, 6), (0, 8), (1, 4), (2, 3), (0, 41)] {
            let r = resample_axis(&g, axis, n).unwrap();
            assert_eq!(r.dims()[axis], n);
            assert!((r.max_corner()[axis] - g.max_corner()[axis]).abs() < 1e-9);
            for lin in 0..r.num_nodes() {
                let idx = r.unlinear(lin);
                let p = r.position(idx);
                let want = 2.0 * p[0] - 3.0 * p[1] + 0.5 * p[2] + 1.0;
                assert!(
                    (r.get(idx, 0) as f64 - want).abs() < 1e-4,
                    "axis {axis} n {n} at {p:?}"
                );
            }
        }
    }

    #[test]
    fn stacking_concatenates_frames() {
        let f: Vec<Grid<2>> = (0..3)
            .map(|k| {
                Grid::from_fn([4, 3], [0.0; 2], [0.5; 2], move |p| {
                    (p[0] + 10.0 * k as f64) as f32
                })
                .unwrap()
            })
            .collect();
        let s: Grid<3> = stack(&f, 0.2, 0.1).unwrap();
        assert_eq!(s.dims(), [4, 3, 3]);
        assert_eq!(s.origin()[2], 0.2);
        for k in 0..3 {
            assert_eq!(s.get([2, 1, k], 0), f[k].get([2, 1], 0));
        }
    }

    #[test]
    fn calibrated_radius_is_plausible() {
        let r2 = calibrated_radius::<2>(1.0, 2.0);
        let r3 = calibrated_radius::<3>(1.0, 2.0);
        assert!(
            (0.5..1.2).contains(&r2) && (0.5..1.2).contains(&r3),
            "{r2} {r3}"
        );
    }
}
