//! Block-sparse narrow-band SDFs: the signed distance only within a band of [`NEAR`] cells
//! around the surface, stored in blocks of [`BLOCK`]^D nodes; every other node holds ±band
//! (its sign from its block). The particle level set is evaluated where the surface can be, found
//! by a hierarchy of coarser lattices, so the cost follows the surface's area, not the grid's
//! volume (the dense path evaluates a band as thick as the kernel and keeps a far field).
//!
//! The hierarchy: level k is the lattice of every 2^k-th node, k = K … 1 (2^K ≤ [`BLOCK`], the
//! level's cell diagonal at most R − 1.5 r̄). Level K is evaluated everywhere; a cell of level k
//! is *settled* inside when all its corners are below −0.9 r̄ (the level set's saturated interior,
//! the dense path's rule), settled outside when all its corners exceed [`LIPSCHITZ`] × its
//! diagonal (the level set changes at most that fast, so no zero crossing is within), and open
//! otherwise; a settled cell's children are settled alike. Nodes of level k − 1 next to an open
//! cell of level k are evaluated. On the grid itself, nodes next to an open level-1 cell get the
//! level set, the others −r̄ (inside) or +R (outside). Blocks with a sign change, and their
//! neighbours, are stored and redistanced as in the dense path's near band.

use super::{
    interface_points, zb_kernel_radius_ok, Interface, LevelSet, LevelSetParams, NodeField,
    Placement, SdfError,
};
pub use crate::grid::sparse::{block_len, SparseGrid, BLOCK};
use crate::grid::sparse::{linear, unlinear};
use rayon::prelude::*;

/// Width of the stored band, in cells (the dense path's near band).
pub const NEAR: usize = 4;
/// The level set's assumed bound on |∇φ| outside the liquid, with a margin.
pub const LIPSCHITZ: f32 = 1.5;

impl<const D: usize> NodeField<D> for SparseGrid<D> {
    fn dims(&self) -> [usize; D] {
        SparseGrid::dims(self)
    }
    fn origin(&self) -> [f64; D] {
        SparseGrid::origin(self)
    }
    fn spacing(&self) -> [f64; D] {
        [self.cell(); D]
    }
    #[inline]
    fn value(&self, idx: [usize; D]) -> f32 {
        SparseGrid::value(self, idx)
    }
    fn num_slots(&self) -> usize {
        SparseGrid::num_slots(self)
    }
    fn node_of_slot(&self, slot: usize) -> Option<[usize; D]> {
        SparseGrid::node_of_slot(self, slot)
    }
    fn slot_of(&self, idx: [usize; D]) -> Option<usize> {
        SparseGrid::slot_of(self, idx)
    }
    /// A stored block whose values and whose +1 neighbours' (stored or not) share one sign.
    fn uniform_cells(&self) -> Option<(usize, Vec<bool>)> {
        let bl = block_len(D);
        let bd = self.block_dims();
        let sign_of = |s: usize| -> Option<bool> {
            let v = &self.values()[s * bl..(s + 1) * bl];
            let neg = v[0] < 0.0;
            v.iter().all(|x| (*x < 0.0) == neg).then_some(neg)
        };
        let own: Vec<Option<bool>> = (0..self.num_blocks())
            .into_par_iter()
            .map(sign_of)
            .collect();
        let flags = self
            .coords()
            .par_iter()
            .enumerate()
            .map(|(s, c)| {
                let Some(neg) = own[s] else { return false };
                (1..(1usize << D)).all(|e| {
                    let n: [usize; D] = std::array::from_fn(|a| c[a] + ((e >> a) & 1));
                    if (0..D).any(|a| n[a] >= bd[a]) {
                        return true;
                    }
                    let b = linear(n, bd);
                    match self.slot_of(n.map(|x| x * BLOCK)) {
                        Some(slot) => own[slot / bl] == Some(neg),
                        None => self.block_inside()[b] == neg,
                    }
                })
            })
            .collect();
        Some((bl, flags))
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Cell {
    Open,
    In,
    Out,
}

/// One level of the hierarchy: the lattice of every `step`-th grid node.
struct Level<const D: usize> {
    step: usize,
    dims: [usize; D],
    /// Per cell (lowest corner's index, dims − 1 per axis).
    cells: Vec<Cell>,
}

impl<const D: usize> Level<D> {
    fn cdims(&self) -> [usize; D] {
        self.dims.map(|n| n - 1)
    }

    fn cell(&self, c: [usize; D]) -> Cell {
        self.cells[linear(c, self.cdims())]
    }

    /// Whether any cell of this level that has `idx` (an index on the lattice `step / 2`, or on
    /// the grid for the finest level) as a node or inside it is open. `sub` = nodes of the finer
    /// lattice per cell of this one.
    fn touches_open(&self, idx: [usize; D], sub: usize) -> bool {
        let cd = self.cdims();
        // per axis: the cells containing the coordinate (two where it lies on a cell face)
        let mut lo = [0usize; D];
        let mut hi = [0usize; D];
        for a in 0..D {
            let q = idx[a] / sub;
            let on_face = idx[a].is_multiple_of(sub);
            lo[a] = if on_face { q.saturating_sub(1) } else { q }.min(cd[a] - 1);
            hi[a] = q.min(cd[a] - 1);
        }
        let mut c = lo;
        loop {
            if self.cell(c) == Cell::Open {
                return true;
            }
            if !crate::grid::next_index(&mut c, &lo, &hi, 0) {
                return false;
            }
        }
    }

    /// Whether an open cell of this (the finest) level touches a node of grid block `c`.
    fn block_touches_open(&self, c: [usize; D]) -> bool {
        let cd = self.cdims();
        let lo: [usize; D] =
            std::array::from_fn(|a| ((c[a] * BLOCK).saturating_sub(1) / self.step).min(cd[a] - 1));
        let hi: [usize; D] =
            std::array::from_fn(|a| ((c[a] * BLOCK + BLOCK - 1) / self.step).min(cd[a] - 1));
        let mut q = lo;
        loop {
            if self.cell(q) == Cell::Open {
                return true;
            }
            if !crate::grid::next_index(&mut q, &lo, &hi, 0) {
                return false;
            }
        }
    }

    /// The settled state of the cell holding `idx` (a finer-lattice index), if settled.
    fn settled(&self, idx: [usize; D], sub: usize) -> Cell {
        let cd = self.cdims();
        self.cell(std::array::from_fn(|a| (idx[a] / sub).min(cd[a] - 1)))
    }
}

/// The narrow-band SDF of a frame (see the module's text). `band` clamps the stored distances
/// below the band's own width if smaller.
pub fn narrow_band<const D: usize>(
    pos: &[[f32; D]],
    prm: &LevelSetParams,
    at: &Placement<D>,
    band: Option<f64>,
) -> Result<SparseGrid<D>, SdfError> {
    super::check_in_bounds(pos, at)?;
    // particles in z-order: neighbours of a node sit together in memory
    let order = crate::spatial::z_order(pos, (prm.kernel_radius * prm.spacing * 0.5) as f32);
    let sorted: Vec<[f32; D]> = order.iter().map(|&i| pos[i as usize]).collect();
    // quarter-radius cells: a block's gather reaches R + its half-diagonal
    let ls = LevelSet::with_cells(&sorted, prm, 0.25);
    let (rk, rbar) = (ls.rk, ls.rbar);
    let h = at.spacing;
    let to32 = |idx: [usize; D]| -> [f32; D] {
        std::array::from_fn(|a| (at.origin[a] + idx[a] as f64 * h) as f32)
    };
    let bdims: [usize; D] = std::array::from_fn(|a| at.dims[a].div_ceil(BLOCK));
    let nblocks: usize = bdims.iter().product();
    // the coarsest level: cells at most R − 1.5 r̄ across (the empty-outside rule's bound) and
    // no wider than a block
    let mut top = 0;
    while (1usize << (top + 1)) <= BLOCK
        && zb_kernel_radius_ok(
            (1usize << (top + 1)) as f64 * h * (D as f64).sqrt(),
            rk,
            rbar,
        )
    {
        top += 1;
    }
    let in_thr = -0.9 * rbar;
    let classify = |corners: &mut dyn Iterator<Item = f32>, diag: f32| -> Cell {
        let (mut all_in, mut all_out) = (true, true);
        // any point of a cell is within half its diagonal of a corner
        let out_thr = (LIPSCHITZ * 0.5 * diag).min(rk);
        for v in corners {
            all_in &= v < in_thr;
            all_out &= v >= out_thr;
        }
        if all_in {
            Cell::In
        } else if all_out {
            Cell::Out
        } else {
            Cell::Open
        }
    };
    // levels top … 1; each level's lattice spans the blocks (BLOCK·bdims cells per axis)
    let mut levels: Vec<Level<D>> = Vec::new();
    for k in (1..=top).rev() {
        let step = 1usize << k;
        let dims: [usize; D] = std::array::from_fn(|a| bdims[a] * BLOCK / step + 1);
        let n: usize = dims.iter().product();
        let parent = levels.last();
        // NaN: not evaluated (next to no open cell of the level above)
        let tile = (BLOCK / step).max(1);
        let values = if tile == 1 {
            // lattice nodes a block apart: one at a time
            (0..n)
                .into_par_iter()
                .map(|lin| {
                    let j = unlinear(lin, dims);
                    if parent.is_none_or(|p| p.touches_open(j, 2)) {
                        ls.eval(to32(j.map(|i| i * step)))
                    } else {
                        f32::NAN
                    }
                })
                .collect()
        } else {
            // in tiles about a block wide, each tile's nodes evaluated together
            let tdims: [usize; D] = dims.map(|m| m.div_ceil(tile));
            let tiles: Vec<Vec<(usize, f32)>> = (0..tdims.iter().product::<usize>())
                .into_par_iter()
                .map(|t| {
                    let tc = unlinear(t, tdims);
                    let lo: [usize; D] = tc.map(|c| c * tile);
                    let hi: [usize; D] =
                        std::array::from_fn(|a| (lo[a] + tile - 1).min(dims[a] - 1));
                    let mut at: Vec<usize> = Vec::new();
                    let mut xs: Vec<[f32; D]> = Vec::new();
                    let mut j = lo;
                    loop {
                        if parent.is_none_or(|p| p.touches_open(j, 2)) {
                            at.push(linear(j, dims));
                            xs.push(to32(j.map(|i| i * step)));
                        }
                        if !crate::grid::next_index(&mut j, &lo, &hi, 0) {
                            break;
                        }
                    }
                    let mut phi = vec![0f32; xs.len()];
                    ls.eval_many(&xs, &mut phi);
                    at.into_iter().zip(phi).collect()
                })
                .collect();
            let mut values = vec![f32::NAN; n];
            for (lin, v) in tiles.into_iter().flatten() {
                values[lin] = v;
            }
            values
        };
        let cdims = dims.map(|n| n - 1);
        let diag = (step as f64 * h * (D as f64).sqrt()) as f32;
        let cells: Vec<Cell> = (0..cdims.iter().product::<usize>())
            .into_par_iter()
            .map(|lin| {
                let c = unlinear(lin, cdims);
                if let Some(p) = parent {
                    let s = p.settled(c, 2);
                    if s != Cell::Open {
                        return s;
                    }
                }
                let mut it = (0..(1usize << D)).map(|corner| {
                    let j: [usize; D] = std::array::from_fn(|a| c[a] + ((corner >> a) & 1));
                    values[linear(j, dims)]
                });
                classify(&mut it, diag)
            })
            .collect();
        levels.push(Level { step, dims, cells });
    }
    let finest = levels.last();
    // a grid node's settled stand-in (−r̄ inside, +R outside), None where it needs the level set
    let settled = |idx: [usize; D]| -> Option<f32> {
        let l = finest?;
        if l.touches_open(idx, l.step) {
            return None;
        }
        Some(match l.settled(idx, l.step) {
            Cell::In => -rbar,
            _ => rk,
        })
    };
    // in a block that touches no open cell every node is settled
    let settled_only = |idx: [usize; D]| settled(idx).expect("no open cell touches this block");
    // blocks that need the level set: those with a node next to an open finest cell (all of
    // them without a hierarchy), and the uniform sign of every other block
    let bl = block_len(D);
    let block_nodes = |b: usize| {
        let c = unlinear(b, bdims);
        (0..bl).map(move |l| {
            let local = unlinear(l, [BLOCK; D]);
            std::array::from_fn::<usize, D, _>(|a| c[a] * BLOCK + local[a])
        })
    };
    // per block: Some(values) when evaluated, with its sign state
    #[derive(Clone, Copy, PartialEq)]
    enum Sign {
        Mixed,
        In,
        Out,
    }
    let evaluated: Vec<(Option<Vec<f32>>, Sign)> = (0..nblocks)
        .into_par_iter()
        .map(|b| {
            let needs = match finest {
                None => true,
                Some(l) => l.block_touches_open(unlinear(b, bdims)),
            };
            if needs {
                // the nodes next to an open cell, evaluated together; the others settled
                let mut v: Vec<f32> = Vec::with_capacity(bl);
                let mut at_open: Vec<(usize, [f32; D])> = Vec::new();
                for (l, idx) in block_nodes(b).enumerate() {
                    v.push(settled(idx).unwrap_or_else(|| {
                        at_open.push((l, to32(idx)));
                        0.0
                    }));
                }
                let xs: Vec<[f32; D]> = at_open.iter().map(|e| e.1).collect();
                let mut phi = vec![0f32; xs.len()];
                ls.eval_many(&xs, &mut phi);
                for ((l, _), p) in at_open.iter().zip(phi) {
                    v[*l] = p;
                }
                let neg = v.iter().filter(|x| **x < 0.0).count();
                let s = if neg == 0 {
                    Sign::Out
                } else if neg == v.len() {
                    Sign::In
                } else {
                    Sign::Mixed
                };
                (Some(v), s)
            } else {
                let first = block_nodes(b).next().unwrap();
                let s = if settled_only(first) < 0.0 {
                    Sign::In
                } else {
                    Sign::Out
                };
                (None, s)
            }
        })
        .collect();
    // interface blocks: a sign change inside, or a face neighbour of the other uniform sign
    let interface: Vec<bool> = (0..nblocks)
        .into_par_iter()
        .map(|b| {
            let s = evaluated[b].1;
            if s == Sign::Mixed {
                return true;
            }
            let c = unlinear(b, bdims);
            (0..D).any(|a| {
                [
                    c[a].checked_sub(1),
                    (c[a] + 1 < bdims[a]).then_some(c[a] + 1),
                ]
                .into_iter()
                .flatten()
                .any(|ca| {
                    let mut n = c;
                    n[a] = ca;
                    let t = evaluated[linear(n, bdims)].1;
                    t != Sign::Mixed && t != s
                })
            })
        })
        .collect();
    // stored: the interface blocks and their 3^D neighbours (the band reaches NEAR ≤ BLOCK cells)
    let stored: Vec<usize> = (0..nblocks)
        .into_par_iter()
        .filter(|&b| {
            let c = unlinear(b, bdims);
            let lo: [usize; D] = c.map(|x| x.saturating_sub(1));
            let hi: [usize; D] = std::array::from_fn(|a| (c[a] + 1).min(bdims[a] - 1));
            let mut n = lo;
            loop {
                if interface[linear(n, bdims)] {
                    return true;
                }
                if !crate::grid::next_index(&mut n, &lo, &hi, 0) {
                    return false;
                }
            }
        })
        .collect();
    if stored.is_empty() {
        let all_in = evaluated.iter().all(|e| e.1 == Sign::In);
        return Err(SdfError::NoSurface(if all_in {
            "inside"
        } else {
            "outside"
        }));
    }
    let mut values = vec![0f32; stored.len() * bl];
    values
        .par_chunks_mut(bl)
        .zip(stored.par_iter())
        .for_each(|(out, &b)| match &evaluated[b].0 {
            Some(v) => out.copy_from_slice(v),
            None => {
                for (o, idx) in out.iter_mut().zip(block_nodes(b)) {
                    *o = settled_only(idx);
                }
            }
        });
    let inside: Vec<bool> = evaluated.iter().map(|e| e.1 == Sign::In).collect();
    let coords: Vec<[usize; D]> = stored.iter().map(|&b| unlinear(b, bdims)).collect();
    drop(evaluated);
    let cell = h as f32;
    let width = (NEAR as f32 * cell).min(band.map_or(f32::INFINITY, |b| b as f32));
    let mut g = SparseGrid::from_parts(
        at.origin,
        h,
        at.dims,
        coords,
        values,
        inside,
        width.max(f32::MIN_POSITIVE),
    )
    .map_err(SdfError::Invalid)?;
    redistance_band(&mut g)?;
    Ok(g)
}

/// Redistances the stored nodes to the zero set of their values (the dense path's near band:
/// tangent planes of the samples around the nearest, blended), clamped to ±background.
fn redistance_band<const D: usize>(g: &mut SparseGrid<D>) -> Result<(), SdfError> {
    let pts = interface_points(&*g);
    if pts.is_empty() {
        return Err(SdfError::NoSurface("outside"));
    }
    let near = NEAR as f32 * g.cell() as f32;
    let best = nearest_by_blocks(&*g, &pts, near);
    let iface = Interface::new(&*g, pts);
    let width = g.background();
    let new: Vec<f32> = (0..g.num_slots())
        .into_par_iter()
        .map(|slot| {
            let old = g.values()[slot];
            let Some(idx) = g.node_of_slot(slot) else {
                return if old < 0.0 { -width } else { width };
            };
            let key = best[slot];
            let d = if key == u64::MAX {
                width
            } else {
                let q: [f32; D] = g.position(idx).map(|x| x as f32);
                iface
                    .blend(
                        q,
                        (key & 0xffff_ffff) as usize,
                        f32::from_bits((key >> 32) as u32),
                    )
                    .min(width)
            };
            if old < 0.0 {
                -d
            } else {
                d
            }
        })
        .collect();
    g.values_mut().copy_from_slice(&new);
    Ok(())
}

/// For every stored node, the key (d² bits << 32) | k of its nearest interface sample k within
/// `near` (u64::MAX: none), as the dense path's splat computes it, but gathered block by block:
/// with `near` ≤ BLOCK cells, a node's samples lie in its block's 3^D neighbourhood. No atomics,
/// and 8 candidates at a time.
fn nearest_by_blocks<const D: usize>(g: &SparseGrid<D>, pts: &[[f32; D]], near: f32) -> Vec<u64> {
    let (o, h, bdims) = (g.origin(), g.cell(), g.block_dims());
    assert!(near as f64 <= BLOCK as f64 * h * (1.0 + 1e-6));
    let block_of = |p: &[f32; D]| -> u32 {
        let c: [usize; D] = std::array::from_fn(|a| {
            ((((p[a] as f64 - o[a]) / h).floor().max(0.0) as usize) / BLOCK).min(bdims[a] - 1)
        });
        linear(c, bdims) as u32
    };
    let mut sorted: Vec<(u32, u32)> = pts
        .par_iter()
        .enumerate()
        .map(|(k, p)| (block_of(p), k as u32))
        .collect();
    sorted.par_sort_unstable();
    let bl = block_len(D);
    let near2 = near * near;
    let mut best = vec![u64::MAX; g.num_slots()];
    best.par_chunks_mut(bl)
        .zip(g.coords().par_iter())
        .for_each(|(out, &c)| {
            // candidates from the 3^D neighbour blocks, in increasing sample index
            let lo: [usize; D] = c.map(|x| x.saturating_sub(1));
            let hi: [usize; D] = std::array::from_fn(|a| (c[a] + 1).min(bdims[a] - 1));
            let mut ks: Vec<u32> = Vec::new();
            let mut n = lo;
            loop {
                let b = linear(n, bdims) as u32;
                let s = sorted.partition_point(|e| e.0 < b);
                let e = sorted.partition_point(|e| e.0 <= b);
                ks.extend(sorted[s..e].iter().map(|e| e.1));
                if !crate::grid::next_index(&mut n, &lo, &hi, 0) {
                    break;
                }
            }
            if ks.is_empty() {
                return;
            }
            ks.sort_unstable();
            let padded = ks.len().div_ceil(8) * 8;
            let cand: [Vec<f32>; D] = std::array::from_fn(|a| {
                let mut v: Vec<f32> = ks.iter().map(|&k| pts[k as usize][a]).collect();
                v.resize(padded, 1e18);
                v
            });
            for (l, o_key) in out.iter_mut().enumerate() {
                let local = unlinear(l, [BLOCK; D]);
                let x: [f32; D] =
                    std::array::from_fn(|a| (o[a] + (c[a] * BLOCK + local[a]) as f64 * h) as f32);
                if let Some((d2, pos)) = nearest_candidate(&x, &cand, padded, near2) {
                    *o_key = ((d2.to_bits() as u64) << 32) | ks[pos] as u64;
                }
            }
        });
    best
}

/// The candidate nearest `x` within √near2 (ties: the earliest), with its squared distance
/// summed x first as the splat does; 8 lanes, each keeping its earliest minimum.
fn nearest_candidate<const D: usize>(
    x: &[f32; D],
    cand: &[Vec<f32>; D],
    padded: usize,
    near2: f32,
) -> Option<(f32, usize)> {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU has AVX2 (checked just above)
        return unsafe { nearest_candidate_avx2(x, cand, padded, near2) };
    }
    let mut best: Option<(f32, usize)> = None;
    for k in 0..padded {
        let d2 = (1..D).fold((x[0] - cand[0][k]).powi(2), |s, a| {
            s + (x[a] - cand[a][k]).powi(2)
        });
        if d2 <= near2 && best.is_none_or(|b| d2 < b.0) {
            best = Some((d2, k));
        }
    }
    best
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn nearest_candidate_avx2<const D: usize>(
    x: &[f32; D],
    cand: &[Vec<f32>; D],
    padded: usize,
    near2: f32,
) -> Option<(f32, usize)> {
    use std::arch::x86_64::*;
    let xv: [__m256; D] = std::array::from_fn(|a| _mm256_set1_ps(x[a]));
    let limit = _mm256_set1_ps(near2);
    let mut best = _mm256_set1_ps(f32::INFINITY);
    let mut best_at = _mm256_set1_epi32(-1);
    let mut at = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let eight = _mm256_set1_epi32(8);
    let mut k = 0;
    while k < padded {
        // SAFETY: k + 8 ≤ padded = every cand[a]'s length
        let d = _mm256_sub_ps(xv[0], _mm256_loadu_ps(cand[0].as_ptr().add(k)));
        let mut d2 = _mm256_mul_ps(d, d);
        for a in 1..D {
            let d = _mm256_sub_ps(xv[a], _mm256_loadu_ps(cand[a].as_ptr().add(k)));
            d2 = _mm256_add_ps(d2, _mm256_mul_ps(d, d));
        }
        let take = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LT_OQ>(d2, best),
            _mm256_cmp_ps::<_CMP_LE_OQ>(d2, limit),
        );
        best = _mm256_blendv_ps(best, d2, take);
        best_at = _mm256_castps_si256(_mm256_blendv_ps(
            _mm256_castsi256_ps(best_at),
            _mm256_castsi256_ps(at),
            take,
        ));
        at = _mm256_add_epi32(at, eight);
        k += 8;
    }
    let mut d = [0f32; 8];
    let mut p = [0i32; 8];
    _mm256_storeu_ps(d.as_mut_ptr(), best);
    _mm256_storeu_si256(p.as_mut_ptr() as *mut __m256i, best_at);
    let mut out: Option<(f32, usize)> = None;
    for l in 0..8 {
        if p[l] >= 0 {
            let cand = (d[l], p[l] as usize);
            if out.is_none_or(|b| cand.0 < b.0 || (cand.0 == b.0 && cand.1 < b.1)) {
                out = Some(cand);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::sdf::mesh::{surface_nets, zero_level_set};
    use crate::sdf::sdf_from_particles;
    use crate::testutil::{lattice_ball, Lcg};

    /// Separate pieces of liquid: a lattice ball, and at the corners of a cube beside it alternately
    /// single particles and small lattice clusters, all more than 2R apart (so no node's kernel
    /// sees two pieces).
    fn pieces<const D: usize>(s: f32) -> Vec<[f32; D]> {
        let mut pos = lattice_ball([0.3f32; D], 0.18, s, 0.5, 1);
        for corner in 0..(1usize << D) {
            let c: [f32; D] = std::array::from_fn(
                |a| if (corner >> a) & 1 == 1 { 0.8 } else { 0.6 } + 0.003 * a as f32,
            );
            if corner % 2 == 0 {
                pos.push(c);
            } else {
                pos.extend(lattice_ball(c, 1.6 * s, s, 0.5, corner as u64));
            }
        }
        pos
    }

    /// Spray: the ball and 40 random particles or clusters anywhere.
    fn spray<const D: usize>(s: f32) -> Vec<[f32; D]> {
        let mut pos = lattice_ball([0.45f32; D], 0.22, s, 0.5, 1);
        let mut r = Lcg(11);
        for k in 0..40 {
            let p: [f32; D] = std::array::from_fn(|_| 0.1 + 0.8 * r.next_f32());
            if k % 4 == 0 {
                pos.extend(lattice_ball(p, 1.6 * s, s, 0.5, k));
            } else {
                pos.push(p);
            }
        }
        pos
    }

    fn both<const D: usize>(
        pos: &[[f32; D]],
        s: f64,
        cells_per_spacing: f64,
    ) -> (Grid<D>, SparseGrid<D>) {
        let prm = LevelSetParams::new(s);
        let at =
            Placement::<D>::new([0.0; D], [1.0; D], None, Some(s / cells_per_spacing)).unwrap();
        let dense = sdf_from_particles(pos, &prm, &at, None).unwrap();
        (dense, narrow_band(pos, &prm, &at, None).unwrap())
    }

    /// On separate pieces, the narrow band equals the dense SDF within the band (up to summation
    /// order), has its sign everywhere, and ±band beyond; the meshes match.
    fn matches_dense<const D: usize>(cells_per_spacing: f64) {
        let s = 0.02;
        let (dense, band) = both(&pieces::<D>(s as f32), s, cells_per_spacing);
        let h = (s / cells_per_spacing) as f32;
        let (mut worst, mut inside_band) = (0f32, 0usize);
        for lin in 0..dense.num_nodes() {
            let idx = dense.unlinear(lin);
            let (d, b) = (dense.get(idx, 0), NodeField::value(&band, idx));
            assert_eq!(
                d < 0.0,
                b < 0.0,
                "{D}D h = s/{cells_per_spacing}: sign at {idx:?}: dense {d}, band {b}"
            );
            if d.abs() < 3.5 * h {
                worst = worst.max((d - b).abs() / h);
                inside_band += 1;
            } else if d.abs() > (NEAR as f32 + 0.5) * h {
                assert_eq!(b.abs(), band.background(), "beyond the band at {idx:?}");
            }
        }
        assert!(inside_band > 100);
        assert!(
            worst < 1e-2,
            "{D}D: band differs from dense by {worst} cells"
        );
        let (md, mb) = (zero_level_set(&dense), surface_nets(&band));
        assert_eq!(md.vertices.len(), mb.vertices.len(), "{D}D vertices");
        assert_eq!(md.cells.len(), mb.cells.len(), "{D}D cells");
        // vertices keyed by the cell they lie in (the two visit cells in different orders)
        let key = |v: &[f32; 3]| -> [i64; 3] {
            std::array::from_fn(|k| {
                if k < D {
                    ((v[k] as f64) / h as f64).floor() as i64
                } else {
                    0
                }
            })
        };
        let by_cell: std::collections::HashMap<[i64; 3], [f32; 3]> =
            md.vertices.iter().map(|v| (key(v), *v)).collect();
        let dv = mb
            .vertices
            .iter()
            .map(|b| {
                let a = by_cell
                    .get(&key(b))
                    .expect("a vertex in a cell the dense mesh lacks");
                (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max)
            })
            .fold(0.0, f32::max);
        assert!(dv < 1e-2 * h, "{D}D: mesh vertices differ by {dv}");
    }

    #[test]
    fn narrow_band_matches_the_dense_sdf_3d() {
        // four cells per spacing: the full hierarchy (levels 2 and 1); one: none
        matches_dense::<3>(4.0);
        matches_dense::<3>(1.0);
    }

    #[test]
    fn narrow_band_matches_the_dense_sdf_2d() {
        matches_dense::<2>(4.0);
        matches_dense::<2>(2.0);
    }

    /// Between lone particles closer than 2R the level set has ghost slivers (nodes where the
    /// two particles' weighted mean happens to lie near the node) thinner than a cell, where it
    /// changes faster than the hierarchy assumes: the narrow band may drop those, and nothing else.
    fn spray_differs_only_in_slivers<const D: usize>() {
        let s = 0.02;
        let (dense, band) = both(&spray::<D>(s as f32), s, 4.0);
        let h = (s / 4.0) as f32;
        let (mut misses, mut deepest, mut inside) = (0usize, 0f32, 0usize);
        for lin in 0..dense.num_nodes() {
            let idx = dense.unlinear(lin);
            let (d, b) = (dense.get(idx, 0), NodeField::value(&band, idx));
            inside += (d < 0.0) as usize;
            if (d < 0.0) != (b < 0.0) {
                misses += 1;
                deepest = deepest.max(d.abs() / h);
            }
        }
        assert!(
            deepest < 1.0,
            "{D}D: a sign differs {deepest} cells from the surface"
        );
        assert!(
            misses * 100 < inside,
            "{D}D: {misses} sign misses of {inside} inside nodes"
        );
    }

    #[test]
    fn spray_differs_only_in_ghost_slivers() {
        spray_differs_only_in_slivers::<2>();
        spray_differs_only_in_slivers::<3>();
    }

    #[test]
    fn a_lone_particle_keeps_its_droplet() {
        // the zero set of one particle is the sphere of radius r̄ around it, smaller than a
        // coarse level's cells: it must still be found
        let s = 0.02;
        let prm = LevelSetParams::new(s);
        let at = Placement::<3>::new([0.0; 3], [0.3; 3], None, Some(s / 4.0)).unwrap();
        let p = [0.1503f32, 0.1777, 0.1391];
        let g = narrow_band(&[p], &prm, &at, None).unwrap();
        let m = surface_nets(&g);
        let rbar = crate::sdf::calibrated_radius::<3>(s, prm.kernel_radius) as f32;
        assert!(m.vertices.len() > 50);
        for v in &m.vertices {
            let r = (0..3).map(|a| (v[a] - p[a]).powi(2)).sum::<f32>().sqrt();
            assert!(
                (r - rbar).abs() < 0.1 * s as f32,
                "vertex at {r} from the particle, r̄ = {rbar}"
            );
        }
    }

    #[test]
    fn parts_are_checked_and_round_trip() {
        let s = 0.02;
        let pos = lattice_ball([0.5f32; 3], 0.2, s as f32, 0.5, 3);
        let at = Placement::<3>::new([0.0; 3], [1.0; 3], None, Some(s / 2.0)).unwrap();
        let g = narrow_band(&pos, &LevelSetParams::new(s), &at, Some(0.5 * s)).unwrap();
        assert_eq!(g.background(), 0.5 * s as f32);
        assert!(g.values().iter().all(|v| v.abs() <= g.background()));
        let again = SparseGrid::from_parts(
            g.origin(),
            g.cell(),
            g.dims(),
            g.coords().to_vec(),
            g.values().to_vec(),
            g.block_inside().to_vec(),
            g.background(),
        )
        .unwrap();
        assert_eq!(again, g);
        let dense = g.to_dense().unwrap();
        assert_eq!(dense.get([50, 50, 50], 0), -g.background());
        assert_eq!(dense.get([0, 0, 0], 0), g.background());
        let bad = |coords: Vec<[usize; 3]>, n: usize| {
            SparseGrid::from_parts(
                g.origin(),
                g.cell(),
                g.dims(),
                coords,
                vec![0.0; n],
                g.block_inside().to_vec(),
                1.0,
            )
        };
        assert!(bad(vec![[0, 0, 0]], 10)
            .unwrap_err()
            .contains("values for 1 blocks"));
        assert!(bad(vec![[99, 0, 0]], 64).unwrap_err().contains("outside"));
        assert!(bad(vec![[1, 0, 0], [0, 0, 0]], 128)
            .unwrap_err()
            .contains("increasing order"));
    }
}
