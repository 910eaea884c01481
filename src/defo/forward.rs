//! The forward advection of Eq. 10 (linear weights, normalisation, fill-in), reused unchanged
//! for ∂v_fin/∂β_i (Eq. 18): the slab-parallel scatter.

use super::*;

/// Where one node of the forward advection pushes to: the floor of its target's index, the
/// fractions, and the linear index of that floor node when all 2^D corners are inside the grid
/// (36 bytes in 4D: the scatter streams this table, so it is kept small).
#[derive(Debug, Clone, Copy)]
pub(super) struct Target<const D: usize> {
    pub(super) base: [i32; D],
    pub(super) frac: [f32; D],
    /// the floor node's linear index; `OUTSIDE`: the target misses the grid; `PARTIAL`: some
    /// corners are outside
    pub(super) flat: u32,
}

impl<const D: usize> Target<D> {
    const OUTSIDE: u32 = u32::MAX;
    const PARTIAL: u32 = u32::MAX - 1;
    const NONE: Self = Target {
        base: [0; D],
        frac: [0.0; D],
        flat: Self::OUTSIDE,
    };

    #[inline(always)]
    fn new(base: [i32; D], frac: [f32; D], flat: Option<usize>) -> Self {
        let flat = match flat {
            Some(f) => u32::try_from(f)
                .ok()
                .filter(|&f| f < Self::PARTIAL)
                .expect("grid too large for the forward advection"),
            None => Self::PARTIAL,
        };
        Target { base, frac, flat }
    }

    /// Where the node at `idx` pushes to with the offset `vinv` (D values, world units;
    /// `inv_h` the inverse spacing): outside when any coordinate misses (−1, n) on an axis of
    /// two nodes or more.
    #[inline(always)]
    fn of(st: &Stencil<D>, idx: &[usize; D], vinv: &[f32], inv_h: &[f32; D]) -> Self {
        let dims = st.dims;
        let mut base = [0i32; D];
        let mut frac = [0f32; D];
        let mut inside = true;
        let mut flat = 0usize;
        for a in 0..D {
            let q = idx[a] as f32 + vinv[a] * inv_h[a];
            if dims[a] == 1 {
                continue;
            }
            if !(q > -1.0 && q < dims[a] as f32) {
                return Self::NONE;
            }
            let f = q.floor();
            base[a] = f as i32;
            frac[a] = q - f;
            inside &= base[a] >= 0 && (base[a] as usize) + 1 < dims[a];
            flat += (base[a].max(0) as usize) * st.strides[a];
        }
        Self::new(base, frac, inside.then_some(flat))
    }

    /// (base, fractions, the floor node's index when every corner is inside), or None.
    #[inline(always)]
    fn get(&self) -> Option<(&[i32; D], &[f32; D], Option<usize>)> {
        match self.flat {
            Self::OUTSIDE => None,
            Self::PARTIAL => Some((&self.base, &self.frac, None)),
            f => Some((&self.base, &self.frac, Some(f as usize))),
        }
    }
}

/// The slab thickness of the parallel scatter for `planes` planes, slabs at least `min` thick,
/// and `workers` workers: of the thicknesses that leave at least two slabs per parity (for
/// two workers), the one whose two rounds of parallel slabs (even, then odd) finish first —
/// each parity takes ⌈slabs / workers⌉ slab-times — the thinnest of equals. E.g. 20 planes,
/// at least 4 thick, 2 workers: 5 (2 + 2 slabs, 10 plane-times) rather than 4 (3 + 2 slabs,
/// 3 rounds, 12 plane-times). None when no thickness leaves enough slabs.
pub(super) fn slab_thickness(planes: usize, min: usize, workers: usize) -> Option<usize> {
    let need = 2 * workers.clamp(1, 2);
    (min.max(1)..=planes)
        .filter(|&t| planes.div_ceil(t) >= need)
        .min_by_key(|&t| {
            let slabs = planes.div_ceil(t);
            let rounds = slabs.div_ceil(2).div_ceil(workers) + (slabs / 2).div_ceil(workers);
            (rounds * t, t)
        })
}

/// Columns per node of the fused scatter of [`ForwardAdvection::prepare_push`]: the D values
/// and their weight (column D). (Padding to 8 columns in 4D, for whole-vector corner pairs,
/// measured 12% slower, though that was before the pair updates were vectorised.)
pub const fn fused_columns(d: usize) -> usize {
    d + 1
}

/// Values of one corner pair in the scatter at most: two nodes of the fused columns in 4D.
pub(super) const PAIR_LANES: usize = 2 * fused_columns(4);

/// Weights below this count as "received nothing" in the forward advection.
pub(super) const EMPTY_WEIGHT: f32 = 1e-6;

/// The forward advection of Eq. 10 on one grid: every node x pushes a value to x + v_inv(x)
/// with multilinear weights; each node's result is the weighted average of what it received,
/// and nodes that received nothing are filled layer by layer with the mean of their filled
/// axis neighbours. The targets, weights and fill-in order are computed once per v_inv
/// ([`Self::prepare`]) and then applied to any number of fields ([`Self::push`]) — v_sum for
/// v_fin, and u*_i for ∂v_fin/∂β_i (Eq. 18).
#[derive(Debug, Clone)]
pub struct ForwardAdvection<const D: usize> {
    pub(super) st: Stencil<D>,
    /// Per source node: where it pushes to ([`Target`]).
    pub(super) targets: Vec<Target<D>>,
    pub(super) weight: Vec<f32>,
    pub(super) fill_cells: Vec<u32>,
    pub(super) fill_start: Vec<u32>,
    pub(super) fill_nbrs: Vec<u32>,
    pub(super) partial: Vec<Vec<f32>>,
    /// Slab thickness (planes along the last axis) of the parallel scatter, if it applies.
    pub(super) slab: Option<usize>,
    /// Whether `targets` hold the last offsets (not after [`Self::prepare_push_sums`]).
    pub(super) targets_valid: bool,
}

impl<const D: usize> ForwardAdvection<D> {
    pub fn new(dims: [usize; D], spacing: [f64; D]) -> Self {
        let st = Stencil::new(dims, spacing);
        let n = st.num_nodes();
        ForwardAdvection {
            st,
            targets: vec![Target::NONE; n],
            weight: vec![0.0; n],
            fill_cells: Vec::new(),
            fill_start: Vec::new(),
            fill_nbrs: Vec::new(),
            partial: Vec::new(),
            slab: None,
            targets_valid: false,
        }
    }

    /// Total weight each node received (before normalisation).
    pub fn received(&self) -> &[f32] {
        &self.weight
    }

    /// Number of nodes that received nothing and were filled in.
    pub fn filled_in(&self) -> usize {
        self.fill_cells.len()
    }

    /// The slab thickness of the last scatter (planes along the last axis), if it ran
    /// slab-parallel.
    pub fn slab_thickness(&self) -> Option<usize> {
        self.slab
    }

    /// Sets the offsets v_inv (D components per node, world units).
    pub fn prepare(&mut self, vinv: &[f32]) {
        self.set_targets(vinv);
        let mut w = std::mem::take(&mut self.weight);
        self.scatter(None, 1, &mut w);
        self.weight = w;
        self.plan_fill();
    }

    /// The targets of every node for `vinv`, and the slab plan of the scatter.
    fn set_targets(&mut self, vinv: &[f32]) {
        let st = self.st;
        let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / st.spacing[a]);
        let nx = st.dims()[0];
        let fast = kernels::avx2_fma();
        self.targets
            .par_chunks_mut(nx)
            .enumerate()
            .for_each(|(row, ts)| {
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        let mut idx = st.unlinear(row * nx);
                        for (i, t) in ts.iter_mut().enumerate() {
                            idx[0] = i;
                            let lin = row * nx + i;
                            *t = Target::of(&st, &idx, &vinv[lin * D..lin * D + D], &inv_h);
                        }
                    },
                )
            });
        self.targets_valid = true;
        self.plan_slabs();
    }

    /// The slab thickness for the parallel scatter: 2·reach planes along the last axis, where
    /// reach is how many planes a target node lies from its source at most; none when fewer than
    /// two slabs per worker and parity would result.
    fn plan_slabs(&mut self) {
        let last = D - 1;
        let planes = self.st.dims[last];
        if planes < 4 {
            self.slab = None;
            return;
        }
        let area = self.st.num_nodes() / planes;
        let reach = self
            .targets
            .par_chunks(area)
            .enumerate()
            .map(|(p, ts)| {
                let p = p as i32;
                ts.iter()
                    .filter_map(Target::get)
                    .map(|(b, ..)| (b[last] - p).abs().max((b[last] + 1 - p).abs()))
                    .max()
                    .unwrap_or(0)
            })
            .max()
            .unwrap_or(0) as usize;
        self.plan_slabs_for(reach);
    }

    /// The slab plan for targets at most `reach` planes from their sources along the last axis.
    fn plan_slabs_for(&mut self, reach: usize) {
        let planes = self.st.dims[D - 1];
        self.slab = None;
        if planes < 4 {
            return;
        }
        let workers = rayon::current_num_threads().max(1);
        self.slab = slab_thickness(planes, reach.saturating_mul(2).max(1), workers);
    }

    /// Scatters `values` (`nc` per node; `None`: the constant 1) to the targets, summed into
    /// `out` (`nc` per node). When the targets stay within `reach` nodes of their sources along
    /// the last axis, the sources are cut into slabs of 2·reach planes along it and the even,
    /// then the odd slabs are done in parallel straight into `out` (slabs done at the same time
    /// cannot reach the same node). Otherwise each worker scatters into its own buffer and the
    /// buffers are summed.
    pub(super) fn scatter(&mut self, values: Option<&[f32]>, nc: usize, out: &mut [f32]) {
        assert!(self.targets_valid, "forward advection: no targets set");
        let sources = Tabled {
            targets: &self.targets,
            values,
            nc,
        };
        scatter_sources(&self.st, self.slab, &mut self.partial, nc, &sources, out);
    }

    /// Orders the nodes that received nothing into layers: each is filled from neighbours
    /// that were filled before it.
    fn plan_fill(&mut self) {
        let st = self.st;
        let n = st.num_nodes();
        let mut filled: Vec<bool> = self.weight.iter().map(|&w| w > EMPTY_WEIGHT).collect();
        self.clear_fill();
        if !filled.iter().any(|&f| f) {
            return;
        }
        let mut frontier: Vec<usize> = (0..n).filter(|&i| !filled[i]).collect();
        while !frontier.is_empty() {
            let mut layer = Vec::new();
            let mut rest = Vec::new();
            for &cell in &frontier {
                let idx = st.unlinear(cell);
                let start = self.fill_nbrs.len();
                for a in 0..D {
                    if idx[a] > 0 && filled[cell - st.strides[a]] {
                        self.fill_nbrs.push((cell - st.strides[a]) as u32);
                    }
                    if idx[a] + 1 < st.dims[a] && filled[cell + st.strides[a]] {
                        self.fill_nbrs.push((cell + st.strides[a]) as u32);
                    }
                }
                if self.fill_nbrs.len() > start {
                    layer.push(cell);
                    self.fill_cells.push(cell as u32);
                    self.fill_start.push(start as u32);
                } else {
                    rest.push(cell);
                }
            }
            for &c in &layer {
                filled[c] = true;
            }
            frontier = rest;
        }
        self.fill_start.push(self.fill_nbrs.len() as u32);
    }

    /// No node to fill in.
    fn clear_fill(&mut self) {
        self.fill_cells.clear();
        self.fill_start.clear();
        self.fill_nbrs.clear();
    }

    /// Pushes `values` (D components per node) forward: `out` = the normalised, filled-in
    /// result on the same grid.
    pub fn push(&mut self, values: &[f32], out: &mut [f32]) {
        self.scatter(Some(values), D, out);
        self.finish(out);
    }

    /// [`Self::prepare`] for `vinv` and [`Self::push`] of `values` in one scatter: `values`
    /// holds [`fused_columns`] numbers per node, the D to push and a 1 (its weight), so that
    /// the weights and the sums are accumulated in the same pass over the targets.
    /// `scratch` is resized to as many per node.
    pub fn prepare_push(
        &mut self,
        vinv: &[f32],
        values: &[f32],
        scratch: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        let n = self.st.num_nodes();
        let nc = fused_columns(D);
        assert_eq!(values.len(), n * nc, "values with their weight column");
        self.set_targets(vinv);
        scratch.resize(n * nc, 0.0);
        self.scatter(Some(values), nc, scratch);
        self.take_sums(scratch, out);
    }

    /// [`Self::prepare_push`] of v_sum by v_inv (Eq. 8–10), both computed node by node from the
    /// aligned deformations `us` (D values per node each) and the weights `beta`: no table of
    /// targets and no v_sum or v_inv buffers, what generation needs. The same values and
    /// targets; where the slab plan differs from the tabled one (it comes from a bound here),
    /// the sums at a node add up in another order (differences of rounding).
    /// `reach` bounds how many planes along the last axis a target lies from its source
    /// (checked: a target beyond it panics). Leaves no targets for [`Self::push`].
    pub fn prepare_push_sums(
        &mut self,
        us: &[&[f32]],
        beta: &[f32],
        reach: usize,
        scratch: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        let n = self.st.num_nodes();
        let nc = fused_columns(D);
        assert_eq!(us.len(), beta.len(), "one weight per deformation");
        assert!(
            us.iter().all(|u| u.len() == n * D),
            "deformations on the grid"
        );
        self.targets_valid = false;
        self.plan_slabs_for(reach);
        scratch.resize(n * nc, 0.0);
        let sources = Sums {
            us,
            beta,
            inv_h: std::array::from_fn(|a| 1.0 / self.st.spacing[a]),
            reach,
        };
        scatter_sources(
            &self.st,
            self.slab,
            &mut self.partial,
            nc,
            &sources,
            scratch,
        );
        self.take_sums(scratch, out);
    }

    /// The fused scatter's sums (`scratch`, [`fused_columns`] per node) into the weights and
    /// `out`, normalised in the same pass, then the fill-in (planned only where some node
    /// received nothing).
    fn take_sums(&mut self, scratch: &[f32], out: &mut [f32]) {
        let nc = fused_columns(D);
        let fast = kernels::avx2_fma();
        let empty: usize = self
            .weight
            .par_chunks_mut(4096)
            .zip(out.par_chunks_mut(4096 * D))
            .zip(scratch.par_chunks(4096 * nc))
            .map(|((w, o), s)| {
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        let mut empty = 0;
                        for ((w, o), s) in w
                            .iter_mut()
                            .zip(o.chunks_exact_mut(D))
                            .zip(s.chunks_exact(nc))
                        {
                            *w = s[D];
                            empty += (s[D] <= EMPTY_WEIGHT) as usize;
                            let inv = if s[D] > EMPTY_WEIGHT { 1.0 / s[D] } else { 0.0 };
                            for (o, &v) in o.iter_mut().zip(&s[..D]) {
                                *o = v * inv;
                            }
                        }
                        empty
                    },
                )
            })
            .sum();
        if empty > 0 {
            self.plan_fill();
        } else {
            self.clear_fill();
        }
        self.fill_in(out);
    }

    /// Normalises scattered sums by the received weight and fills the empty nodes.
    fn finish(&self, out: &mut [f32]) {
        let w = &self.weight;
        const B: usize = 4096;
        out.par_chunks_mut(B * D)
            .zip(w.par_chunks(B))
            .for_each(|(o, w)| {
                for (o, &wt) in o.chunks_exact_mut(D).zip(w) {
                    let inv = if wt > EMPTY_WEIGHT { 1.0 / wt } else { 0.0 };
                    o.iter_mut().for_each(|v| *v *= inv);
                }
            });
        self.fill_in(out);
    }

    /// Fills the nodes that received nothing, layer by layer ([`Self::plan_fill`]).
    fn fill_in(&self, out: &mut [f32]) {
        for (k, &cell) in self.fill_cells.iter().enumerate() {
            let (s, e) = (self.fill_start[k] as usize, self.fill_start[k + 1] as usize);
            let mut acc = [0f32; D];
            for &nb in &self.fill_nbrs[s..e] {
                for a in 0..D {
                    acc[a] += out[nb as usize * D + a];
                }
            }
            let inv = 1.0 / (e - s) as f32;
            for a in 0..D {
                out[cell as usize * D + a] = acc[a] * inv;
            }
        }
    }
}

/// What [`scatter_sources`] scatters: the sources of a node range, each to its target.
pub(super) trait Sources<const D: usize>: Sync {
    /// Scatters the sources `range` into `buf`; inlined into the caller's AVX2 context.
    fn scatter<A: Accumulate>(&self, st: &Stencil<D>, range: std::ops::Range<usize>, buf: &mut A);
}

/// Kept targets with values (`nc` per node; `None`: the constant 1).
pub(super) struct Tabled<'a, const D: usize> {
    pub(super) targets: &'a [Target<D>],
    pub(super) values: Option<&'a [f32]>,
    pub(super) nc: usize,
}

impl<const D: usize> Sources<D> for Tabled<'_, D> {
    #[inline(always)]
    fn scatter<A: Accumulate>(&self, st: &Stencil<D>, range: std::ops::Range<usize>, buf: &mut A) {
        scatter_cols(st, self.targets, self.values, self.nc, range, buf);
    }
}

/// Eq. 8–10 straight from the aligned deformations u*_i and weights β: each node pushes
/// v_sum = Σ β_i u*_i and its weight 1 to its target by v_inv = −Σ (1 − β_i) u*_i, both summed
/// in the same order as [`Deformer::set_beta`] (so the same values and targets), with no table
/// of targets.
pub(super) struct Sums<'a, const D: usize> {
    pub(super) us: &'a [&'a [f32]],
    pub(super) beta: &'a [f32],
    pub(super) inv_h: [f32; D],
    /// planes along the last axis a target lies from its source at most (checked)
    pub(super) reach: usize,
}

impl<const D: usize> Sources<D> for Sums<'_, D> {
    #[inline(always)]
    fn scatter<A: Accumulate>(&self, st: &Stencil<D>, range: std::ops::Range<usize>, buf: &mut A) {
        match D {
            1 => self.scatter_nc::<2, A>(st, range, buf),
            2 => self.scatter_nc::<3, A>(st, range, buf),
            3 => self.scatter_nc::<4, A>(st, range, buf),
            _ => self.scatter_nc::<5, A>(st, range, buf),
        }
    }
}

impl<const D: usize> Sums<'_, D> {
    #[inline(always)]
    fn scatter_nc<const NC: usize, A: Accumulate>(
        &self,
        st: &Stencil<D>,
        range: std::ops::Range<usize>,
        buf: &mut A,
    ) {
        assert_eq!(NC, fused_columns(D), "columns of the fused scatter");
        if range.is_empty() {
            return;
        }
        let last = D - 1;
        let pairs = st.dims[0] > 1;
        let mut idx = st.unlinear(range.start);
        for src in range {
            let mut v = [0f32; NC];
            let mut vinv = [0f32; D];
            for (u, &bt) in self.us.iter().zip(self.beta) {
                let u = &u[src * D..src * D + D];
                for a in 0..D {
                    v[a] += bt * u[a];
                    vinv[a] -= (1.0 - bt) * u[a];
                }
            }
            v[D] = 1.0;
            let t = Target::of(st, &idx, &vinv, &self.inv_h);
            if let Some((b, ..)) = t.get() {
                let p = idx[last] as i32;
                assert!(
                    (b[last] - p).abs().max((b[last] + 1 - p).abs()) as usize <= self.reach,
                    "forward advection: a target beyond its bound"
                );
            }
            scatter_one::<D, NC, A>(st, &t, Some(&v), pairs, buf);
            // the next node's index
            for a in 0..D {
                idx[a] += 1;
                if idx[a] < st.dims[a] {
                    break;
                }
                idx[a] = 0;
            }
        }
    }
}

/// Scatters `sources` into `out` (`nc` per node, summed). With a slab plan (`slab`: targets
/// stay within half a slab of their sources along the last axis), the sources are cut into
/// slabs along it and the even, then the odd slabs are done in parallel straight into `out`
/// (slabs done at the same time cannot reach the same node). Otherwise each worker scatters
/// into its own buffer of `partial` and the buffers are summed.
pub(super) fn scatter_sources<const D: usize, S: Sources<D>>(
    st: &Stencil<D>,
    slab: Option<usize>,
    partial: &mut Vec<Vec<f32>>,
    nc: usize,
    sources: &S,
    out: &mut [f32],
) {
    let n = st.num_nodes();
    assert_eq!(out.len(), n * nc, "scatter output");
    let fast = kernels::avx2_fma();
    let workers = rayon::current_num_threads().clamp(1, 8);
    if let Some(thick) = slab {
        let area = n / st.dims[D - 1];
        let slabs = st.dims[D - 1].div_ceil(thick);
        out.par_chunks_mut(4096).for_each(|o| o.fill(0.0));
        let shared = SharedOut(out.as_mut_ptr(), out.len());
        for parity in 0..2 {
            (parity..slabs).into_par_iter().step_by(2).for_each(|slab| {
                let lo = (slab * thick * area).min(n);
                let hi = ((slab + 1) * thick * area).min(n);
                let mut acc = shared;
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || sources.scatter(st, lo..hi, &mut acc),
                );
            });
        }
        return;
    }
    partial.resize_with(workers, Vec::new);
    let chunk = n.div_ceil(workers);
    partial.par_iter_mut().enumerate().for_each(|(k, buf)| {
        kernels::maybe_avx2(
            fast,
            #[inline(always)]
            || {
                buf.clear();
                buf.resize(n * nc, 0.0);
                let lo = (k * chunk).min(n);
                let hi = ((k + 1) * chunk).min(n);
                sources.scatter(st, lo..hi, &mut buf.as_mut_slice());
            },
        )
    });
    let parts = &*partial;
    out.par_chunks_mut(4096).enumerate().for_each(|(j, o)| {
        let off = j * 4096;
        for (i, y) in o.iter_mut().enumerate() {
            *y = parts.iter().map(|p| p[off + i]).sum();
        }
    });
}

/// Where [`scatter_range`] adds: spans of the output.
pub(super) trait Accumulate {
    fn span(&mut self, at: usize, len: usize) -> &mut [f32];
}

impl Accumulate for &mut [f32] {
    #[inline(always)]
    fn span(&mut self, at: usize, len: usize) -> &mut [f32] {
        &mut self[at..at + len]
    }
}

/// The output of a slab-parallel scatter, shared by the workers of one parity.
#[derive(Clone, Copy)]
pub(super) struct SharedOut(*mut f32, usize);

// SAFETY: workers write through it only to the nodes their slabs reach, and slabs processed at
// the same time reach disjoint planes (`ForwardAdvection::plan_slabs`).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl Accumulate for SharedOut {
    #[inline(always)]
    fn span(&mut self, at: usize, len: usize) -> &mut [f32] {
        assert!(at + len <= self.1, "scatter outside its output");
        // SAFETY: in bounds (asserted); no other worker touches these nodes at the same time
        // (slabs of one parity reach disjoint planes), and the span lives only for one update.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(at), len) }
    }
}

/// [`scatter_range`] with the column count `nc` as a constant, so that the per-corner updates
/// compile to full-width vector operations.
#[inline(always)]
pub(super) fn scatter_cols<const D: usize, A: Accumulate>(
    st: &Stencil<D>,
    targets: &[Target<D>],
    values: Option<&[f32]>,
    nc: usize,
    range: std::ops::Range<usize>,
    buf: &mut A,
) {
    match nc {
        1 => scatter_range::<D, 1, A>(st, targets, values, range, buf),
        2 => scatter_range::<D, 2, A>(st, targets, values, range, buf),
        3 => scatter_range::<D, 3, A>(st, targets, values, range, buf),
        4 => scatter_range::<D, 4, A>(st, targets, values, range, buf),
        5 => scatter_range::<D, 5, A>(st, targets, values, range, buf),
        _ => unreachable!("scatter with {nc} columns"),
    }
}

/// Scatters the sources `range` to their targets (see [`ForwardAdvection::scatter`]); inlined
/// into the caller's AVX2 context.
#[inline(always)]
pub(super) fn scatter_range<const D: usize, const NC: usize, A: Accumulate>(
    st: &Stencil<D>,
    targets: &[Target<D>],
    values: Option<&[f32]>,
    range: std::ops::Range<usize>,
    buf: &mut A,
) {
    let pairs = st.dims[0] > 1;
    let lo = range.start;
    for (src, t) in targets[range].iter().enumerate() {
        let src = src + lo;
        let v = values.map(|v| &v[src * NC..src * NC + NC]);
        scatter_one::<D, NC, A>(st, t, v, pairs, buf);
    }
}

/// One source's push: `value` (`NC` numbers; `None`: the constant 1 in one column) times the
/// multilinear weights of its target, added at the target's corners; `pairs`: x-neighbours
/// are adjacent (x has two nodes or more).
#[inline(always)]
pub(super) fn scatter_one<const D: usize, const NC: usize, A: Accumulate>(
    st: &Stencil<D>,
    t: &Target<D>,
    value: Option<&[f32]>,
    pairs: bool,
    buf: &mut A,
) {
    let nc = NC;
    let Some((base, frac, flat)) = t.get() else {
        return;
    };
    let w = Stencil::<D>::weights(frac);
    if let (Some(b), Some(v), true) = (flat, value, pairs) {
        // all corners inside, x-neighbours adjacent: one 2·nc-lane update per pair of
        // corners. The value is copied to a local twice over first: the compiler cannot
        // tell that the output span does not alias `values`, and without the copy it
        // emitted 2·nc scalar read-modify-writes per pair.
        let mut sv = [0f32; PAIR_LANES];
        sv[..nc].copy_from_slice(&v[..nc]);
        sv.copy_within(..nc, nc);
        for c in (0..(1 << D)).step_by(2) {
            // the pair's weights lane by lane, built as one array (filled in two halves on the
            // stack, its wide loads stalled on the narrower stores)
            let (w0, w1) = (w[c], w[c + 1]);
            let wv: [f32; PAIR_LANES] = std::array::from_fn(|k| if k < nc { w0 } else { w1 });
            let dst = buf.span((b + st.offsets[c]) * nc, 2 * nc);
            for ((d, &x), &wk) in dst.iter_mut().zip(&sv[..2 * nc]).zip(&wv[..2 * nc]) {
                *d += wk * x;
            }
        }
        return;
    }
    'corner: for (c, &wc) in w.iter().enumerate().take(1 << D) {
        if wc == 0.0 {
            continue;
        }
        let lin = match flat {
            Some(b) => b + st.offsets[c],
            None => {
                let mut lin = 0usize;
                for a in 0..D {
                    let i = base[a] + ((c >> a) & 1) as i32;
                    if i < 0 || i as usize >= st.dims[a] {
                        continue 'corner;
                    }
                    lin += i as usize * st.strides[a];
                }
                lin
            }
        };
        let dst = buf.span(lin * nc, nc);
        match value {
            None => dst[0] += wc,
            Some(v) => {
                for (d, &x) in dst.iter_mut().zip(&v[..nc]) {
                    *d += wc * x;
                }
            }
        }
    }
}
