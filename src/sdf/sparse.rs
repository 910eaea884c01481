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
    interface_points, splat_nearest, zb_kernel_radius_ok, Interface, LevelSet, LevelSetParams,
    NodeField, Placement, SdfError,
};
pub use crate::grid::sparse::{block_len, SparseGrid, BLOCK};
use crate::grid::sparse::{linear, unlinear};
use rayon::prelude::*;
use std::sync::atomic::Ordering;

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
            let on_face = idx[a] % sub == 0;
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
    if pos.is_empty() {
        return Err(SdfError::Empty);
    }
    // particles in z-order: neighbours of a node sit together in memory
    let order = crate::spatial::z_order(pos, (prm.kernel_radius * prm.spacing * 0.5) as f32);
    let sorted: Vec<[f32; D]> = order.iter().map(|&i| pos[i as usize]).collect();
    let ls = LevelSet::new(&sorted, prm);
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
        let out_thr = (LIPSCHITZ * diag).min(rk);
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
        let values: Vec<f32> = (0..n)
            .into_par_iter()
            .map(|lin| {
                let j = unlinear(lin, dims);
                if parent.is_none_or(|p| p.touches_open(j, 2)) {
                    ls.eval(to32(j.map(|i| i * step)))
                } else {
                    f32::NAN
                }
            })
            .collect();
        log::info!(
            "narrow band: level {k} (every {step}th node): {} of {n} nodes evaluated",
            values.iter().filter(|v| !v.is_nan()).count()
        );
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
    // a grid node's level-set value, or its settled stand-in
    let node_value = |idx: [usize; D]| -> f32 {
        match finest {
            None => ls.eval(to32(idx)),
            Some(l) if l.touches_open(idx, l.step) => ls.eval(to32(idx)),
            Some(l) => match l.settled(idx, l.step) {
                Cell::In => -rbar,
                _ => rk,
            },
        }
    };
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
                Some(l) => block_nodes(b).any(|idx| l.touches_open(idx, l.step)),
            };
            if needs {
                let v: Vec<f32> = block_nodes(b).map(node_value).collect();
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
                let s = if node_value(first) < 0.0 {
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
    log::info!(
        "narrow band: {} of {nblocks} blocks evaluated, {} on the interface, {} stored",
        evaluated.iter().filter(|e| e.0.is_some()).count(),
        interface.iter().filter(|&&i| i).count(),
        stored.len()
    );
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
                    *o = node_value(idx);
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
    let best = splat_nearest(&*g, &pts, near);
    let iface = Interface::new(&*g, pts);
    let width = g.background();
    let new: Vec<f32> = (0..g.num_slots())
        .into_par_iter()
        .map(|slot| {
            let old = g.values()[slot];
            let Some(idx) = g.node_of_slot(slot) else {
                return if old < 0.0 { -width } else { width };
            };
            let key = best[slot].load(Ordering::Relaxed);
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
