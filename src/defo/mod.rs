//! Deformations of implicit surfaces (paper A, section 3 and appendix A), in 2, 3 and 4
//! dimensions with one implementation.
//!
//! - [`Stencil`]: multilinear sampling in index space, with the SDF extrapolation
//!   ∂ψ/∂n = ±1 outside the domain (paper A, "Special care is required for boundary
//!   conditions") and the analytic gradient of the interpolant.
//! - [`Resampler`]: separable linear resampling between two grids of the same box (deformations
//!   live on a coarser grid than the SDF).
//! - [`align`]: the aligned deformations u*_i of Eq. 7.
//! - [`ForwardAdvection`]: the push of Eq. 10 (linear weights, normalisation, fill-in), reused
//!   unchanged for ∂v_fin/∂β_i (Eq. 18).
//! - [`Deformer`]: v_sum, v_inv, v_fin and ψ̃ = ψ0(x − v_fin) (Eq. 8–11) with buffers kept
//!   between calls, so that a training loop allocates nothing.
//! - [`apply_sequential`] (Eq. 6, the naive method) and [`refine`] (Eq. 20–21).
//! - [`flow`]: the variational optical flow that computes end-point deformations.
//!
//! Deformation fields are grids with D components per node in world units (u_x, u_y, u_z, u_t);
//! a deformation u acts as ψ(x) = ψ0(x − u(x)).

pub mod flow;
pub mod learn;
pub mod nets;
pub mod run;
pub mod train;

use crate::grid::Grid;
use rayon::prelude::*;

/// Why deformations could not be computed or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DefoError {
    #[error("{0}")]
    Mismatch(String),
    #[error("{0}")]
    Invalid(String),
}

const MAX_CORNERS: usize = 16;

/// Addressing of a `D`-dimensional node grid for multilinear sampling in continuous index
/// coordinates (node i of axis a at q_a = i).
#[derive(Debug, Clone, Copy)]
pub struct Stencil<const D: usize> {
    dims: [usize; D],
    hi: [f32; D],
    imax: [usize; D],
    strides: [usize; D],
    offsets: [usize; MAX_CORNERS],
    spacing: [f32; D],
}

impl<const D: usize> Stencil<D> {
    pub fn new(dims: [usize; D], spacing: [f64; D]) -> Self {
        assert!(D <= 4, "stencils support up to 4 dimensions");
        let mut strides = [0usize; D];
        let mut s = 1;
        for a in 0..D {
            strides[a] = s;
            s *= dims[a];
        }
        let mut offsets = [0usize; MAX_CORNERS];
        for (c, off) in offsets.iter_mut().enumerate().take(1 << D) {
            *off = (0..D)
                .filter(|&a| (c >> a) & 1 == 1 && dims[a] > 1)
                .map(|a| strides[a])
                .sum();
        }
        Stencil {
            dims,
            hi: std::array::from_fn(|a| (dims[a] - 1) as f32),
            imax: std::array::from_fn(|a| dims[a].saturating_sub(2)),
            strides,
            offsets,
            spacing: std::array::from_fn(|a| spacing[a] as f32),
        }
    }

    pub fn of(g: &Grid<D>) -> Self {
        Self::new(g.dims(), g.spacing())
    }

    pub fn dims(&self) -> [usize; D] {
        self.dims
    }

    pub fn strides(&self) -> [usize; D] {
        self.strides
    }

    pub fn num_nodes(&self) -> usize {
        self.dims.iter().product()
    }

    /// The base node (linear index) and fractions of the cell holding `q`, clamped to the grid.
    #[inline(always)]
    fn locate(&self, q: &[f32; D]) -> (usize, [f32; D]) {
        let (base, frac, _) = self.locate_outside(q);
        (base, frac)
    }

    /// [`Self::locate`] and the squared world distance from `q` to the grid box.
    #[inline(always)]
    fn locate_outside(&self, q: &[f32; D]) -> (usize, [f32; D], f32) {
        let mut base = 0usize;
        let mut frac = [0f32; D];
        let mut d2 = 0.0;
        for a in 0..D {
            let (i, f, e) = self.locate_on(a, q[a]);
            d2 += e * e;
            frac[a] = f;
            base += i * self.strides[a];
        }
        (base, frac, d2)
    }

    /// Along axis `a`: the cell of coordinate `q` clamped to the grid (0..=n−2, 0 on an axis of
    /// one node), the fraction within it, and the world distance from `q` to the grid.
    #[inline(always)]
    fn locate_on(&self, a: usize, q: f32) -> (usize, f32, f32) {
        let x = q.clamp(0.0, self.hi[a]);
        let i = (x as usize).min(self.imax[a]);
        (i, x - i as f32, (q - x) * self.spacing[a])
    }

    /// The 2^D multilinear weights; bit a of the corner number selects the upper node on axis a.
    #[inline(always)]
    fn weights(frac: &[f32; D]) -> [f32; MAX_CORNERS] {
        let mut w = [0f32; MAX_CORNERS];
        w[0] = 1.0;
        let mut len = 1;
        for &f in frac.iter() {
            for c in 0..len {
                let v = w[c];
                w[c] = v * (1.0 - f);
                w[c + len] = v * f;
            }
            len *= 2;
        }
        w
    }

    /// Weights of the derivative along axis `axis` (per unit of index).
    #[inline(always)]
    fn dweights(frac: &[f32; D], axis: usize) -> [f32; MAX_CORNERS] {
        let mut w = [0f32; MAX_CORNERS];
        w[0] = 1.0;
        let mut len = 1;
        for (a, &f) in frac.iter().enumerate() {
            let (lo, up) = if a == axis { (-1.0, 1.0) } else { (1.0 - f, f) };
            for c in 0..len {
                let v = w[c];
                w[c] = v * lo;
                w[c + len] = v * up;
            }
            len *= 2;
        }
        w
    }

    /// World-unit distance from `q` to the grid box, and the per-axis excess (world units).
    #[inline(always)]
    fn outside(&self, q: &[f32; D]) -> (f32, [f32; D]) {
        let mut e = [0f32; D];
        let mut d2 = 0.0;
        for a in 0..D {
            let x = q[a];
            let ex = if x < 0.0 {
                x
            } else if x > self.hi[a] {
                x - self.hi[a]
            } else {
                0.0
            };
            e[a] = ex * self.spacing[a];
            d2 += e[a] * e[a];
        }
        (d2.sqrt(), e)
    }

    /// Multilinear value of a scalar field at `q` (constant outside the grid): pairs of
    /// neighbours along x are blended first, then the 2^(D−1) results.
    #[inline(always)]
    pub fn sample(&self, data: &[f32], q: &[f32; D]) -> f32 {
        let (base, frac) = self.locate(q);
        self.blend(data, base, &frac)
    }

    /// The multilinear blend of the cell at `base` with fractions `frac`.
    #[inline(always)]
    fn blend(&self, data: &[f32], base: usize, frac: &[f32; D]) -> f32 {
        assert_eq!(
            data.len(),
            self.num_nodes(),
            "field does not match the stencil"
        );
        let half = 1usize << (D - 1);
        let mut w = [0f32; MAX_CORNERS / 2];
        w[0] = 1.0;
        let mut len = 1;
        for &f in frac.iter().skip(1) {
            for c in 0..len {
                let v = w[c];
                w[c] = v * (1.0 - f);
                w[c + len] = v * f;
            }
            len *= 2;
        }
        let (fx, step) = (frac[0], (self.dims[0] > 1) as usize);
        let mut acc = 0.0;
        for (c, &wc) in w.iter().enumerate().take(half) {
            let i = base + self.offsets[c << 1];
            debug_assert!(i + step < data.len());
            // SAFETY: `locate` keeps every cell index within 0..=n−2 on axes with n ≥ 2 (0 on
            // the others), so base + offset + step is a node of this grid, and data holds
            // exactly num_nodes() values (asserted above).
            let (p0, p1) = unsafe { (*data.get_unchecked(i), *data.get_unchecked(i + step)) };
            acc += wc * (p0 + fx * (p1 - p0));
        }
        acc
    }

    /// Multilinear value of a signed distance field at `q`, extrapolated outside the grid with
    /// ∂ψ/∂n = ±1: ψ(q) = ψ(q_c) + sign(ψ(q_c))·|q − q_c| (world units), q_c the nearest point
    /// of the grid box.
    #[inline(always)]
    pub fn sample_sdf(&self, data: &[f32], q: &[f32; D]) -> f32 {
        let (base, frac, d2) = self.locate_outside(q);
        let v = self.blend(data, base, &frac);
        if d2 > 0.0 {
            v + d2.sqrt().copysign(v)
        } else {
            v
        }
    }

    /// [`Self::sample_sdf`] with its gradient in world units.
    #[inline(always)]
    pub fn sample_sdf_grad(&self, data: &[f32], q: &[f32; D]) -> (f32, [f32; D]) {
        let (base, frac) = self.locate(q);
        let w = Self::weights(&frac);
        let mut v = 0.0;
        for c in 0..(1 << D) {
            v += w[c] * data[base + self.offsets[c]];
        }
        let (d, e) = self.outside(q);
        let mut g = [0f32; D];
        for a in 0..D {
            if self.dims[a] == 1 || e[a] != 0.0 {
                continue;
            }
            let dw = Self::dweights(&frac, a);
            let mut acc = 0.0;
            for c in 0..(1 << D) {
                acc += dw[c] * data[base + self.offsets[c]];
            }
            g[a] = acc / self.spacing[a];
        }
        if d > 0.0 {
            let s = 1f32.copysign(v);
            for a in 0..D {
                g[a] += s * e[a] / d;
            }
            (v + s * d, g)
        } else {
            (v, g)
        }
    }

    /// Multilinear value of a `D`-component field (components innermost) at `q`, constant
    /// outside the grid.
    #[inline(always)]
    pub fn sample_vec(&self, data: &[f32], q: &[f32; D]) -> [f32; D] {
        let (base, frac) = self.locate(q);
        let w = Self::weights(&frac);
        if self.dims[0] > 1 {
            // corners 2k and 2k + 1 are neighbours along x: their 2·D values are contiguous,
            // one blend over 2·D lanes (vectorised) per pair
            let mut pair = [0f32; 8];
            for c in (0..(1 << D)).step_by(2) {
                let o = (base + self.offsets[c]) * D;
                let s = &data[o..o + 2 * D];
                let (w0, w1) = (w[c], w[c + 1]);
                for k in 0..D {
                    pair[k] += w0 * s[k];
                    pair[D + k] += w1 * s[D + k];
                }
            }
            return std::array::from_fn(|k| pair[k] + pair[D + k]);
        }
        let mut acc = [0f32; D];
        for c in 0..(1 << D) {
            let o = (base + self.offsets[c]) * D;
            let wc = w[c];
            for k in 0..D {
                acc[k] += wc * data[o + k];
            }
        }
        acc
    }

    /// The index of the node at linear position `lin`.
    #[inline]
    pub fn unlinear(&self, mut lin: usize) -> [usize; D] {
        let mut idx = [0usize; D];
        for a in 0..D {
            idx[a] = lin % self.dims[a];
            lin /= self.dims[a];
        }
        idx
    }
}

/// Runs `f(lin, idx)` for every node of `dims`, in parallel over rows along x, with `out`
/// split into `ncomp` values per node.
pub fn par_nodes<const D: usize, F>(dims: [usize; D], ncomp: usize, out: &mut [f32], f: F)
where
    F: Fn(usize, &[usize; D], &mut [f32]) + Sync,
{
    let nx = dims[0];
    let st = Stencil::new(dims, [1.0; D]);
    let fast = kernels::avx2_fma();
    out.par_chunks_mut(nx * ncomp)
        .enumerate()
        .for_each(|(row, chunk)| {
            let body = || {
                let mut idx = st.unlinear(row * nx);
                for (i, node) in chunk.chunks_exact_mut(ncomp).enumerate() {
                    idx[0] = i;
                    f(row * nx + i, &idx, node);
                }
            };
            kernels::maybe_avx2(fast, body);
        });
}

/// Separable linear resampling between two node grids that span the same box (node 0 and node
/// n−1 of every axis at the same world positions). Keeps its scratch buffers between calls.
#[derive(Debug, Clone)]
pub struct Resampler<const D: usize> {
    from: [usize; D],
    to: [usize; D],
    ncomp: usize,
    tables: Vec<Vec<(usize, f32)>>,
    scratch: [Vec<f32>; 2],
}

impl<const D: usize> Resampler<D> {
    pub fn new(from: [usize; D], to: [usize; D], ncomp: usize) -> Self {
        let tables = (0..D)
            .map(|a| {
                let (ni, no) = (from[a], to[a]);
                (0..no)
                    .map(|i| {
                        if ni == 1 || no == 1 {
                            return (0, 0.0);
                        }
                        let x = i as f64 * (ni - 1) as f64 / (no - 1) as f64;
                        let i0 = (x.floor() as usize).min(ni - 2);
                        (i0, (x - i0 as f64) as f32)
                    })
                    .collect()
            })
            .collect();
        Resampler {
            from,
            to,
            ncomp,
            tables,
            scratch: [Vec::new(), Vec::new()],
        }
    }

    /// One row of the resampled field along axis 0, at the target node `idx` (idx[0] ignored):
    /// `line` (from[0]·ncomp) receives the source x-line blended over the other axes, `out`
    /// (to[0]·ncomp) the row.
    pub fn row(&self, src: &[f32], idx: &[usize; D], line: &mut [f32], out: &mut [f32]) {
        let len = self.from[0] * self.ncomp;
        self.blend_from(src, idx, 1, len, line);
        self.lerp_x(line, out);
    }

    /// `dst` (one block of `len` values) = the blocks of `src` blended over axes `first..D` at
    /// the target node `idx`, `src` holding one block per source node of those axes (axis
    /// `first` fastest).
    #[inline]
    fn blend_from(&self, src: &[f32], idx: &[usize; D], first: usize, len: usize, dst: &mut [f32]) {
        dst.iter_mut().for_each(|v| *v = 0.0);
        for corner in 0..(1usize << (D - first)) {
            let mut w = 1.0f32;
            let mut off = 0usize;
            let mut stride = 1;
            for a in first..D {
                let (i0, f) = self.tables[a][idx[a]];
                let up = (corner >> (a - first)) & 1 == 1;
                let i = if up && self.from[a] > 1 { i0 + 1 } else { i0 };
                w *= if up { f } else { 1.0 - f };
                off += i * stride;
                stride *= self.from[a];
            }
            if w == 0.0 {
                continue;
            }
            for (l, &x) in dst.iter_mut().zip(&src[off * len..off * len + len]) {
                *l += w * x;
            }
        }
    }

    /// The target row `out` (to[0]·ncomp) from a source x-line (from[0]·ncomp).
    #[inline]
    fn lerp_x(&self, line: &[f32], out: &mut [f32]) {
        // a compile-time component count makes each node one vector lerp
        match self.ncomp {
            1 => self.lerp_x_n::<1>(line, out),
            2 => self.lerp_x_n::<2>(line, out),
            3 => self.lerp_x_n::<3>(line, out),
            4 => self.lerp_x_n::<4>(line, out),
            _ => self.lerp_x_any(line, out),
        }
    }

    #[inline(always)]
    fn lerp_x_n<const NC: usize>(&self, line: &[f32], out: &mut [f32]) {
        if self.from[0] == 1 {
            return self.lerp_x_any(line, out);
        }
        for (o, &(i0, f)) in out.chunks_exact_mut(NC).zip(&self.tables[0]) {
            let a: &[f32; NC] = line[i0 * NC..i0 * NC + NC].try_into().unwrap();
            let b: &[f32; NC] = line[(i0 + 1) * NC..(i0 + 2) * NC].try_into().unwrap();
            for k in 0..NC {
                o[k] = a[k] + f * (b[k] - a[k]);
            }
        }
    }

    #[inline]
    fn lerp_x_any(&self, line: &[f32], out: &mut [f32]) {
        let nc = self.ncomp;
        for (i, o) in out.chunks_exact_mut(nc).enumerate() {
            let (i0, f) = self.tables[0][i];
            let a = &line[i0 * nc..i0 * nc + nc];
            if self.from[0] == 1 {
                o.copy_from_slice(a);
                continue;
            }
            let b = &line[(i0 + 1) * nc..(i0 + 2) * nc];
            for k in 0..nc {
                o[k] = a[k] + f * (b[k] - a[k]);
            }
        }
    }

    /// Every source x-row resampled along x, component-major: `rows` receives, per source row
    /// (nodes along axes 1..D, axis 1 fastest), ncomp rows of to[0] values, component k scaled
    /// by `scale[k]` — what [`Self::plane_of_rows`] blends.
    pub fn x_rows(&self, src: &[f32], scale: &[f32], rows: &mut Vec<f32>) {
        let (nc, ni, no) = (self.ncomp, self.from[0], self.to[0]);
        assert_eq!(scale.len(), nc, "one scale per component");
        let n_rows: usize = self.from[1..].iter().product();
        assert_eq!(src.len(), n_rows * ni * nc, "source field");
        rows.resize(n_rows * nc * no, 0.0);
        // the lower source node and the fraction of every target node (the upper node is the
        // next one, or the same on an axis of one node)
        let (lo, frac): (Vec<u32>, Vec<f32>) =
            self.tables[0].iter().map(|&(i, f)| (i as u32, f)).unzip();
        let step = (ni > 1) as usize;
        rows.par_chunks_mut(nc * no)
            .zip(src.par_chunks(ni * nc))
            .with_min_len(64)
            .for_each_init(
                || vec![0f32; ni * nc],
                |line, (o, s)| {
                    // the source row component-major, then one target row per component
                    for (j, v) in s.chunks_exact(nc).enumerate() {
                        for (k, &x) in v.iter().enumerate() {
                            line[k * ni + j] = x;
                        }
                    }
                    for ((ok, lk), &sk) in
                        o.chunks_exact_mut(no).zip(line.chunks_exact(ni)).zip(scale)
                    {
                        kernels::lerp_row(lk, &lo, &frac, step, sk, ok);
                    }
                },
            );
    }

    /// The x-rows of [`Self::x_rows`] blended over axes 2..D at the target node `idx` (idx[0],
    /// idx[1] ignored): `plane` receives from[1] rows of ncomp·to[0] values, from which
    /// [`Self::row_of_plane`] makes every target row of that (x, y) plane. Per target plane
    /// this blends 2^(D−2) source planes once instead of 2^(D−1) lines per row.
    #[inline]
    pub fn plane_of_rows(&self, rows: &[f32], idx: &[usize; D], plane: &mut [f32]) {
        assert!(D >= 3, "planes of grids with 3 or more axes");
        let len = self.from[1] * self.ncomp * self.to[0];
        self.blend_from(rows, idx, 2, len, plane);
    }

    /// Target row `iy` of a plane from [`Self::plane_of_rows`], blended along y: `out`
    /// receives ncomp component rows of to[0] values.
    #[inline]
    pub fn row_of_plane(&self, plane: &[f32], iy: usize, out: &mut [f32]) {
        let lx = self.ncomp * self.to[0];
        let (i0, f) = self.tables[1][iy];
        let a = &plane[i0 * lx..(i0 + 1) * lx];
        if self.from[1] == 1 {
            out.copy_from_slice(a);
        } else {
            let b = &plane[(i0 + 1) * lx..(i0 + 2) * lx];
            for ((l, &p), &q) in out.iter_mut().zip(a).zip(b) {
                *l = p + f * (q - p);
            }
        }
    }

    /// Resamples `src` (dims `from`) into `dst` (dims `to`).
    pub fn run(&mut self, src: &[f32], dst: &mut [f32]) {
        let nc = self.ncomp;
        debug_assert_eq!(src.len(), self.from.iter().product::<usize>() * nc);
        debug_assert_eq!(dst.len(), self.to.iter().product::<usize>() * nc);
        let axes: Vec<usize> = (0..D).filter(|&a| self.from[a] != self.to[a]).collect();
        if axes.is_empty() {
            dst.copy_from_slice(src);
            return;
        }
        let mut cur = self.from;
        let [mut s0, mut s1] = std::mem::take(&mut self.scratch);
        for (k, &a) in axes.iter().enumerate() {
            let last = k + 1 == axes.len();
            let mut next = cur;
            next[a] = self.to[a];
            let len = next.iter().product::<usize>() * nc;
            let input: &[f32] = if k == 0 { src } else { &s0 };
            if !last {
                s1.resize(len, 0.0);
            }
            let output: &mut [f32] = if last { &mut *dst } else { &mut s1[..len] };
            let inner = cur[..a].iter().product::<usize>() * nc;
            let (ni, no) = (cur[a], next[a]);
            let table = &self.tables[a];
            output
                .par_chunks_mut(inner)
                .with_min_len((4096 / inner).max(1))
                .enumerate()
                .for_each(|(j, out)| {
                    let (o, i) = (j / no, j % no);
                    let (i0, f) = table[i];
                    let a0 = (o * ni + i0) * inner;
                    if ni == 1 {
                        out.copy_from_slice(&input[a0..a0 + inner]);
                        return;
                    }
                    let (x0, x1) = (&input[a0..a0 + inner], &input[a0 + inner..a0 + 2 * inner]);
                    for ((y, &p), &q) in out.iter_mut().zip(x0).zip(x1) {
                        *y = p + f * (q - p);
                    }
                });
            if !last {
                std::mem::swap(&mut s0, &mut s1);
            }
            cur = next;
        }
        self.scratch = [s0, s1];
    }
}

/// Checks that two grids span the same box (within 1e-5 of a cell).
pub fn check_same_box<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    what: &str,
) -> Result<(), DefoError> {
    let (ha, hb) = (a.max_corner(), b.max_corner());
    for k in 0..D {
        let tol = 1e-5 * a.spacing()[k].min(b.spacing()[k]);
        if (a.origin()[k] - b.origin()[k]).abs() > tol || (ha[k] - hb[k]).abs() > tol {
            return Err(DefoError::Mismatch(format!(
                "{what}: the grids span different boxes: {:?}..{:?} vs {:?}..{:?}",
                a.origin(),
                ha,
                b.origin(),
                hb
            )));
        }
    }
    Ok(())
}

/// Checks that two grids have identical placement (dims, origin, spacing).
pub fn check_same_grid<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    what: &str,
) -> Result<(), DefoError> {
    if a.dims() != b.dims() {
        return Err(DefoError::Mismatch(format!(
            "{what}: different grid sizes {:?} and {:?}",
            a.dims(),
            b.dims()
        )));
    }
    for k in 0..D {
        let tol = 1e-6 * a.spacing()[k];
        if (a.spacing()[k] - b.spacing()[k]).abs() > tol
            || (a.origin()[k] - b.origin()[k]).abs() > tol
        {
            return Err(DefoError::Mismatch(format!(
                "{what}: different placements: origin {:?} spacing {:?} vs origin {:?} spacing {:?}",
                a.origin(),
                a.spacing(),
                b.origin(),
                b.spacing()
            )));
        }
    }
    Ok(())
}

/// Checks that `u` is a deformation field: D components.
pub fn check_deformation<const D: usize>(u: &Grid<D>, what: &str) -> Result<(), DefoError> {
    if u.ncomp() != D {
        return Err(DefoError::Invalid(format!(
            "{what}: a {D}D deformation needs {D} components per node, found {}",
            u.ncomp()
        )));
    }
    Ok(())
}

/// Checks that `g` is a scalar field (an SDF).
pub fn check_scalar<const D: usize>(g: &Grid<D>, what: &str) -> Result<(), DefoError> {
    if g.ncomp() != 1 {
        return Err(DefoError::Invalid(format!(
            "{what}: expected a scalar grid (an SDF), found {} components per node",
            g.ncomp()
        )));
    }
    Ok(())
}

/// ψ(x) = ψ0(x − s·u(x)) for `u` (D components) on a grid spanning the same box as ψ0 at any
/// resolution, written into `out` (ψ0's layout). `up` maps u's grid to ψ0's (its scratch keeps
/// u's x-rows): in 3D and 4D u is resampled along x once per source row, blended over the axes
/// beyond y once per (x, y) plane of ψ0 and along y per row (in 2D blended and resampled per
/// row), so no fine copy of u is made; ψ0 is then sampled along the row eight nodes at a time
/// where the CPU has AVX2 (`kernels`).
pub fn advect_sdf_into<const D: usize>(
    psi0: &Grid<D>,
    u: &[f32],
    up: &mut Resampler<D>,
    scale: f32,
    out: &mut [f32],
) {
    let st = Stencil::of(psi0);
    let inv_h: [f32; D] = std::array::from_fn(|a| scale / psi0.spacing()[a] as f32);
    let data = psi0.data();
    let nx = st.dims()[0];
    let fast = kernels::avx2_fma();
    // u on one target row, as displacements in index units (component-major)
    let to_disp = |row_u: &[f32], disp: &mut [f32]| {
        for (i, v) in row_u.chunks_exact(D).enumerate() {
            for a in 0..D {
                disp[a * nx + i] = v[a] * inv_h[a];
            }
        }
    };
    let scratch = || {
        (
            vec![0f32; up.from[0] * D],
            vec![0f32; nx * D],
            vec![0f32; nx * D],
        )
    };
    if D < 3 {
        out.par_chunks_mut(nx).enumerate().for_each_init(
            scratch,
            |(line, row_u, disp), (row, o)| {
                let idx = st.unlinear(row * nx);
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        up.row(u, &idx, line, row_u);
                        to_disp(row_u, disp);
                    },
                );
                kernels::sample_sdf_row(&st, data, &idx, disp, o);
            },
        );
        return;
    }
    // u resampled along x once per source row (component-major, in index units), then per
    // (x, y) plane blended over the axes beyond y, and per row along y
    let ny = st.dims()[1];
    let mut rows = std::mem::take(&mut up.scratch[0]);
    up.x_rows(u, &inv_h, &mut rows);
    let upr = &*up;
    let lx = D * nx;
    out.par_chunks_mut(nx * ny).enumerate().for_each_init(
        || (vec![0f32; upr.from[1] * lx], vec![0f32; lx]),
        |(plane, disp), (p, o)| {
            let mut idx = st.unlinear(p * nx * ny);
            kernels::maybe_avx2(
                fast,
                #[inline(always)]
                || upr.plane_of_rows(&rows, &idx, plane),
            );
            for (iy, o) in o.chunks_exact_mut(nx).enumerate() {
                idx[1] = iy;
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || upr.row_of_plane(plane, iy, disp),
                );
                kernels::sample_sdf_row(&st, data, &idx, disp, o);
            }
        },
    );
    up.scratch[0] = rows;
}

/// ψ(x) = ψ0(x − s·u(x)) as a new grid.
pub fn advect_sdf<const D: usize>(psi0: &Grid<D>, u: &Grid<D>, s: f32) -> Grid<D> {
    let mut up = Resampler::new(u.dims(), psi0.dims(), D);
    let mut out = psi0.zeros_like(1);
    advect_sdf_into(psi0, u.data(), &mut up, s, out.data_mut());
    out
}

/// The aligned deformations of Eq. 7: u*_N = u_N and
/// u*_i(x) = u_i(x − Σ_{j>i} u*_j(x)), all on the grid of the inputs.
pub fn align<const D: usize>(us: &[Grid<D>]) -> Result<Vec<Grid<D>>, DefoError> {
    let mut out = Vec::new();
    align_into(us, &mut out, &mut Vec::new())?;
    Ok(out)
}

/// [`align`] into `out` (u*_1 … u*_N), reusing its grids when they already have the inputs'
/// shape, with `sum` as the scratch for Σ_{j>i} u*_j: allocation-free when called again with
/// the same buffers.
pub fn align_into<const D: usize>(
    us: &[Grid<D>],
    out: &mut Vec<Grid<D>>,
    sum: &mut Vec<f32>,
) -> Result<(), DefoError> {
    let Some(last) = us.last() else {
        return Err(DefoError::Invalid("no deformations to align".into()));
    };
    for (i, u) in us.iter().enumerate() {
        check_deformation(u, &format!("deformation {}", i + 1))?;
        check_same_grid(last, u, &format!("deformations {} and {}", i + 1, us.len()))?;
    }
    let n = us.len();
    out.truncate(n);
    for g in out.iter_mut() {
        if g.ncomp() != D || check_same_grid(last, g, "").is_err() {
            *g = last.zeros_like(D);
        }
    }
    while out.len() < n {
        out.push(last.zeros_like(D));
    }
    out[n - 1].data_mut().copy_from_slice(last.data());
    let st = Stencil::of(last);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / last.spacing()[a] as f32);
    sum.clear();
    sum.extend_from_slice(last.data());
    // blocks of whole (x, y) planes (rows in 1D): positions component-major, then sampled
    // eight at a time where the CPU has AVX2 (`kernels::sample_vec_at`)
    let dims = st.dims();
    let block = dims[0] * if D > 1 { dims[1] } else { 1 };
    let fast = kernels::avx2_fma();
    for i in (0..n - 1).rev() {
        let (u, s) = (&us[i], &sum[..]);
        out[i]
            .data_mut()
            .par_chunks_mut(block * D)
            .enumerate()
            .for_each_init(
                || vec![0f32; block * D],
                |q, (b, o)| {
                    let first = b * block;
                    let len = o.len() / D;
                    let q = &mut q[..len * D];
                    kernels::maybe_avx2(
                        fast,
                        #[inline(always)]
                        || {
                            let mut idx = st.unlinear(first);
                            for j in 0..len {
                                for a in 0..D {
                                    q[a * len + j] =
                                        idx[a] as f32 - s[(first + j) * D + a] * inv_h[a];
                                }
                                // next node in x-fastest order
                                for a in 0..D {
                                    idx[a] += 1;
                                    if idx[a] < dims[a] {
                                        break;
                                    }
                                    idx[a] = 0;
                                }
                            }
                        },
                    );
                    kernels::sample_vec_at(&st, u.data(), q, o);
                },
            );
        if i > 0 {
            sum.par_chunks_mut(4096)
                .zip(out[i].data().par_chunks(4096))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
        }
    }
    Ok(())
}

/// Where one node of the forward advection pushes to: the floor of its target's index, the
/// fractions, and the linear index of that floor node when all 2^D corners are inside the grid
/// (36 bytes in 4D: the scatter streams this table, so it is kept small).
#[derive(Debug, Clone, Copy)]
struct Target<const D: usize> {
    base: [i32; D],
    frac: [f32; D],
    /// the floor node's linear index; `OUTSIDE`: the target misses the grid; `PARTIAL`: some
    /// corners are outside
    flat: u32,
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
fn slab_thickness(planes: usize, min: usize, workers: usize) -> Option<usize> {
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
const PAIR_LANES: usize = 2 * fused_columns(4);

/// Weights below this count as "received nothing" in the forward advection.
const EMPTY_WEIGHT: f32 = 1e-6;

/// The forward advection of Eq. 10 on one grid: every node x pushes a value to x + v_inv(x)
/// with multilinear weights; each node's result is the weighted average of what it received,
/// and nodes that received nothing are filled layer by layer with the mean of their filled
/// axis neighbours. The targets, weights and fill-in order are computed once per v_inv
/// ([`Self::prepare`]) and then applied to any number of fields ([`Self::push`]) — v_sum for
/// v_fin, and u*_i for ∂v_fin/∂β_i (Eq. 18).
#[derive(Debug, Clone)]
pub struct ForwardAdvection<const D: usize> {
    st: Stencil<D>,
    /// Per source node: where it pushes to ([`Target`]).
    targets: Vec<Target<D>>,
    weight: Vec<f32>,
    fill_cells: Vec<u32>,
    fill_start: Vec<u32>,
    fill_nbrs: Vec<u32>,
    partial: Vec<Vec<f32>>,
    /// Slab thickness (planes along the last axis) of the parallel scatter, if it applies.
    slab: Option<usize>,
    /// Whether `targets` hold the last offsets (not after [`Self::prepare_push_sums`]).
    targets_valid: bool,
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
    fn scatter(&mut self, values: Option<&[f32]>, nc: usize, out: &mut [f32]) {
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
trait Sources<const D: usize>: Sync {
    /// Scatters the sources `range` into `buf`; inlined into the caller's AVX2 context.
    fn scatter<A: Accumulate>(&self, st: &Stencil<D>, range: std::ops::Range<usize>, buf: &mut A);
}

/// Kept targets with values (`nc` per node; `None`: the constant 1).
struct Tabled<'a, const D: usize> {
    targets: &'a [Target<D>],
    values: Option<&'a [f32]>,
    nc: usize,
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
struct Sums<'a, const D: usize> {
    us: &'a [&'a [f32]],
    beta: &'a [f32],
    inv_h: [f32; D],
    /// planes along the last axis a target lies from its source at most (checked)
    reach: usize,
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
fn scatter_sources<const D: usize, S: Sources<D>>(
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
trait Accumulate {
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
struct SharedOut(*mut f32, usize);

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
fn scatter_cols<const D: usize, A: Accumulate>(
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
fn scatter_range<const D: usize, const NC: usize, A: Accumulate>(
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
fn scatter_one<const D: usize, const NC: usize, A: Accumulate>(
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

/// The assembly of Eq. 8–11 for one ψ0 and its aligned deformations u*_1 … u*_N, with every
/// buffer kept between calls (what a training loop calls once per step).
#[derive(Debug, Clone)]
pub struct Deformer<const D: usize> {
    psi0: Grid<D>,
    ustar: Vec<Grid<D>>,
    fa: ForwardAdvection<D>,
    /// v_sum with a column of ones ([`fused_columns`] per node), for the fused scatter.
    vsum: Vec<f32>,
    scratch: Vec<f32>,
    vinv: Vec<f32>,
    vfin: Vec<f32>,
    up: Resampler<D>,
    /// Per deformation, its largest component along the last axis (index units): bounds how
    /// far the forward advection pushes along that axis (`deform_into`).
    reach_u: Vec<f32>,
    /// ∂v_fin/∂β_i per deformation (training scratch, see `learn`).
    dv: Vec<Vec<f32>>,
}

impl<const D: usize> Deformer<D> {
    /// Checks the inputs: ψ0 scalar, every u*_i a deformation on one grid spanning ψ0's box.
    pub fn new(psi0: Grid<D>, ustar: Vec<Grid<D>>) -> Result<Self, DefoError> {
        check_scalar(&psi0, "psi0")?;
        let Some(first) = ustar.first() else {
            return Err(DefoError::Invalid("no aligned deformations".into()));
        };
        for (i, u) in ustar.iter().enumerate() {
            check_deformation(u, &format!("aligned deformation {}", i + 1))?;
            check_same_grid(first, u, &format!("aligned deformations 1 and {}", i + 1))?;
        }
        check_same_box(&psi0, first, "psi0 and the deformations")?;
        let n = first.num_nodes();
        let inv_h = 1.0 / first.spacing()[D - 1] as f32;
        let reach_u = ustar
            .iter()
            .map(|u| {
                let last = u.data().iter().skip(D - 1).step_by(D);
                last.fold(0f32, |m, &x| m.max(x.abs())) * inv_h
            })
            .collect();
        Ok(Deformer {
            fa: ForwardAdvection::new(first.dims(), first.spacing()),
            reach_u,
            up: Resampler::new(first.dims(), psi0.dims(), D),
            vsum: vec![0.0; n * fused_columns(D)],
            scratch: Vec::new(),
            vinv: vec![0.0; n * D],
            vfin: vec![0.0; n * D],
            dv: Vec::new(),
            psi0,
            ustar,
        })
    }

    pub fn psi0(&self) -> &Grid<D> {
        &self.psi0
    }

    pub fn aligned(&self) -> &[Grid<D>] {
        &self.ustar
    }

    pub fn count(&self) -> usize {
        self.ustar.len()
    }

    /// One finite weight β_i per deformation.
    fn check_weights(&self, beta: &[f32]) -> Result<(), DefoError> {
        if beta.len() != self.ustar.len() {
            return Err(DefoError::Invalid(format!(
                "{} weights β for {} deformations",
                beta.len(),
                self.ustar.len()
            )));
        }
        match beta.iter().position(|b| !b.is_finite()) {
            Some(i) => Err(DefoError::Invalid(format!(
                "weight β_{} is {} (not finite)",
                i + 1,
                beta[i]
            ))),
            None => Ok(()),
        }
    }

    /// v_sum = Σ β_i u*_i (Eq. 8), v_inv = −Σ (1 − β_i) u*_i (Eq. 9) and v_fin by the forward
    /// advection v_fin(x + v_inv(x)) = v_sum(x) (Eq. 10).
    pub fn set_beta(&mut self, beta: &[f32]) -> Result<(), DefoError> {
        self.check_weights(beta)?;
        let us: Vec<&[f32]> = self.ustar.iter().map(|u| u.data()).collect();
        let fast = kernels::avx2_fma();
        // v_sum with a weight column of ones (for the fused scatter) and v_inv, per block of
        // 1024 nodes, one deformation at a time (vectorised)
        const B: usize = 1024;
        self.vsum
            .par_chunks_mut(B * fused_columns(D))
            .zip(self.vinv.par_chunks_mut(B * D))
            .enumerate()
            .for_each(|(j, (s, v))| {
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        let off = j * B * D;
                        v.fill(0.0);
                        let mut sum = [0f32; B * 4];
                        let sum = &mut sum[..v.len()];
                        for (u, &bt) in us.iter().zip(beta) {
                            let u = &u[off..off + v.len()];
                            for ((a, b), &x) in sum.iter_mut().zip(v.iter_mut()).zip(u) {
                                *a += bt * x;
                                *b -= (1.0 - bt) * x;
                            }
                        }
                        for (o, a) in s
                            .chunks_exact_mut(fused_columns(D))
                            .zip(sum.chunks_exact(D))
                        {
                            o[..D].copy_from_slice(a);
                            o[D] = 1.0;
                        }
                    },
                )
            });
        self.fa
            .prepare_push(&self.vinv, &self.vsum, &mut self.scratch, &mut self.vfin);
        Ok(())
    }

    /// The current v_fin (deformation grid, D components, world units).
    pub fn vfin(&self) -> &[f32] {
        &self.vfin
    }

    /// The current v_fin as a grid.
    pub fn vfin_grid(&self) -> Grid<D> {
        let g = &self.ustar[0];
        Grid::from_vec(g.dims(), g.origin(), g.spacing(), D, self.vfin.clone())
            .expect("deformation grid")
    }

    /// The forward advection state (for inspection and tests).
    pub fn forward_advection(&self) -> &ForwardAdvection<D> {
        &self.fa
    }

    /// ψ̃(x) = ψ0(x − v_fin(x)) (Eq. 11) into `out` (ψ0's layout).
    pub fn advect(&mut self, out: &mut [f32]) {
        advect_sdf_into(&self.psi0, &self.vfin, &mut self.up, 1.0, out);
    }

    /// ∂v_fin/∂β_i by the same forward advection as v_fin (Eq. 18), into `out`.
    pub fn dvfin_dbeta(&mut self, i: usize, out: &mut [f32]) {
        self.fa.push(self.ustar[i].data(), out);
    }

    /// ψ̃ as a new grid for weights β.
    pub fn deform(&mut self, beta: &[f32]) -> Result<Grid<D>, DefoError> {
        let mut out = self.psi0.zeros_like(1);
        self.deform_into(beta, &mut out)?;
        Ok(out)
    }

    /// ψ̃ for weights β into `out` (a grid like ψ0's, e.g. the last call's), by
    /// [`Self::set_vfin`] and [`Self::advect`].
    pub fn deform_into(&mut self, beta: &[f32], out: &mut Grid<D>) -> Result<(), DefoError> {
        check_scalar(out, "output")?;
        check_same_grid(&self.psi0, out, "psi0 and the output")?;
        self.set_vfin(beta)?;
        self.advect(out.data_mut());
        Ok(())
    }

    /// v_fin for weights β as by [`Self::set_beta`] (up to the order of the scatter's sums, see
    /// [`ForwardAdvection::prepare_push_sums`]), without its buffers
    /// and table of targets ([`ForwardAdvection::prepare_push_sums`]): what generation needs.
    /// Afterwards [`Self::vfin`] is current, but v_sum, v_inv and the forward advection's
    /// targets are not (`set_beta` sets them).
    pub fn set_vfin(&mut self, beta: &[f32]) -> Result<(), DefoError> {
        self.check_weights(beta)?;
        // |v_inv| along the last axis ≤ Σ |1 − β_i| max |u*_i|; a target's floor node and the
        // one above it lie at most that, rounded up, plus one planes away (with a margin for
        // rounding)
        let bound: f32 = beta
            .iter()
            .zip(&self.reach_u)
            .map(|(b, m)| (1.0 - b).abs() * m)
            .sum();
        let reach = ((bound * (1.0 + 1e-5) + 1e-3).ceil() as usize).saturating_add(1);
        let us: Vec<&[f32]> = self.ustar.iter().map(|u| u.data()).collect();
        self.fa
            .prepare_push_sums(&us, beta, reach, &mut self.scratch, &mut self.vfin);
        Ok(())
    }
}

/// The naive sequential application of Eq. 6: ψ_i(x) = ψ_{i−1}(x − β_i u_i(x)).
pub fn apply_sequential<const D: usize>(
    psi0: &Grid<D>,
    us: &[Grid<D>],
    beta: &[f32],
) -> Result<Grid<D>, DefoError> {
    check_scalar(psi0, "psi0")?;
    if beta.len() != us.len() {
        return Err(DefoError::Invalid(format!(
            "{} weights β for {} deformations",
            beta.len(),
            us.len()
        )));
    }
    let mut cur = psi0.clone();
    for (i, (u, &b)) in us.iter().zip(beta).enumerate() {
        check_deformation(u, &format!("deformation {}", i + 1))?;
        check_same_box(psi0, u, &format!("psi0 and deformation {}", i + 1))?;
        cur = advect_sdf(&cur, u, b);
    }
    Ok(cur)
}

/// The regions χ_j of Eq. 21 along each axis: for node i of a grid with `dims` nodes, the
/// nearest node of a refinement grid with `w_dims` nodes over the same box. One definition for
/// generation ([`refine`]) and training (`learn::refine_loss_and_grad`).
pub(crate) fn regions<const D: usize>(dims: [usize; D], w_dims: [usize; D]) -> [Vec<usize>; D] {
    std::array::from_fn(|a| {
        let ratio = if dims[a] > 1 && w_dims[a] > 1 {
            (w_dims[a] - 1) as f64 / (dims[a] - 1) as f64
        } else {
            0.0
        };
        (0..dims[a])
            .map(|i| ((i as f64 * ratio).round() as usize).min(w_dims[a] - 1))
            .collect()
    })
}

/// The refinement of Eq. 20–21: ψ(x) = ψ̃(x − w_j) with w piecewise constant, w_j the vector of
/// the node of `w`'s grid nearest to x (its region χ_j, [`regions`]).
pub fn refine<const D: usize>(psi: &Grid<D>, w: &Grid<D>) -> Result<Grid<D>, DefoError> {
    let mut out = psi.zeros_like(1);
    refine_into(psi, w, &mut out)?;
    Ok(out)
}

/// [`refine`] into `out` (a grid like `psi`'s, e.g. the last call's: no new memory to fault in
/// per call).
pub fn refine_into<const D: usize>(
    psi: &Grid<D>,
    w: &Grid<D>,
    out: &mut Grid<D>,
) -> Result<(), DefoError> {
    check_scalar(psi, "surface")?;
    check_deformation(w, "refinement field")?;
    check_same_box(psi, w, "surface and refinement field")?;
    check_scalar(out, "output")?;
    check_same_grid(psi, out, "surface and the output")?;
    let st = Stencil::of(psi);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi.spacing()[a] as f32);
    let ws = Stencil::of(w);
    let (wd, data) = (w.data(), psi.data());
    let nx = st.dims()[0];
    let nearest = regions(st.dims(), ws.dims());
    // the runs of consecutive x-nodes in one region: (first node, end, region along x)
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    for (i, &k) in nearest[0].iter().enumerate() {
        match runs.last_mut() {
            Some(r) if r.2 == k => r.1 = i + 1,
            _ => runs.push((i, i + 1, k)),
        }
    }
    // one displacement per region, with the sampling terms it shares
    let shifts: Vec<kernels::Shift<D>> = wd
        .par_chunks_exact(D)
        .with_min_len(512)
        .map(|wj| kernels::Shift::new(std::array::from_fn(|a| wj[a] * inv_h[a])))
        .collect();
    let fast = kernels::avx2_fma();
    // (x, y)-planes in parallel, their rows in order
    let ny = if D > 1 { st.dims()[1] } else { 1 };
    out.data_mut()
        .par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(plane, o)| {
            let mut idx = st.unlinear(plane * nx * ny);
            // the plane's region χ_j over axes 2..D
            let j_plane: usize = (2..D).map(|a| nearest[a][idx[a]] * ws.strides[a]).sum();
            kernels::maybe_avx2(
                fast,
                #[inline(always)]
                || {
                    let mut y = 0;
                    while y < ny {
                        let j_row = if D > 1 {
                            idx[1] = y;
                            j_plane + nearest[1][y] * ws.strides[1]
                        } else {
                            0
                        };
                        // two rows of one region row at a time where they are
                        let pair = D > 1 && y + 1 < ny && nearest[1][y + 1] == nearest[1][y];
                        let rows = if pair { 2 } else { 1 };
                        let (a, b) = o[y * nx..(y + rows) * nx].split_at_mut(nx);
                        let b = if pair { Some(b) } else { None };
                        kernels::sample_rows(&st, data, &idx, &runs, &shifts, j_row, a, b);
                        y += rows;
                    }
                },
            );
        });
    Ok(())
}

mod kernels;

#[cfg(test)]
mod tests;
