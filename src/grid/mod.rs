//! Regular grids in 2, 3 and 4 dimensions, generic over the dimension: the base of the SDF,
//! optical-flow and training stages.
//!
//! A [`Grid<D>`] stores `ncomp` float32 components per node. Axis 0 is x, then y, z, t; in
//! memory x varies fastest and the components are innermost, so the flat layout equals the
//! NPZ contract's C-order `values` array of shape `[n_{D-1}, …, n_0]` (or `[…, n_0, C]`) and
//! VTK ImageData's point order. Node `(i_0, …)` sits at `origin + i·spacing` (world units).

pub mod sparse;

use rayon::prelude::*;

/// Why a grid could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("grid has an axis with no nodes: dims {0:?}")]
    EmptyAxis(Vec<usize>),
    #[error("grid spacing must be positive and finite: {0:?}")]
    BadSpacing(Vec<f64>),
    #[error("grid origin must be finite: {0:?}")]
    BadOrigin(Vec<f64>),
    #[error("grid needs at least one component per node")]
    NoComponents,
    #[error(
        "grid data has {found} values, expected {expected} ({dims:?} nodes × {ncomp} components)"
    )]
    DataLength {
        found: usize,
        expected: usize,
        dims: Vec<usize>,
        ncomp: usize,
    },
}

/// A regular grid of `ncomp` float32 components per node in `D` dimensions.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid<const D: usize> {
    dims: [usize; D],
    origin: [f64; D],
    spacing: [f64; D],
    ncomp: usize,
    data: Vec<f32>,
}

pub type Grid2 = Grid<2>;
pub type Grid3 = Grid<3>;
pub type Grid4 = Grid<4>;

/// A grid whose dimension is decided by the data (read from a file).
#[derive(Debug, Clone, PartialEq)]
pub enum AnyGrid {
    D2(Grid<2>),
    D3(Grid<3>),
    D4(Grid<4>),
}

/// Runs `$body` with `$g` bound to the `Grid<D>` inside an [`AnyGrid`], for any dimension.
#[macro_export]
macro_rules! with_grid {
    ($grid:expr, $g:ident => $body:expr) => {
        match $grid {
            $crate::grid::AnyGrid::D2($g) => $body,
            $crate::grid::AnyGrid::D3($g) => $body,
            $crate::grid::AnyGrid::D4($g) => $body,
        }
    };
}

/// Steps `idx` to the next index of the box `lo..=hi` in x-fastest order, counting from axis
/// `first` (axes below it are left alone); false when the box is exhausted.
#[inline]
pub fn next_index<const D: usize>(
    idx: &mut [usize; D],
    lo: &[usize; D],
    hi: &[usize; D],
    first: usize,
) -> bool {
    for a in first..D {
        if idx[a] < hi[a] {
            idx[a] += 1;
            return true;
        }
        idx[a] = lo[a];
    }
    false
}

/// Central-difference gradient at node `idx` of values on a grid of `dims` nodes and `spacing`
/// (one-sided at the border, zero along an axis with a single node), in world units.
pub fn central_difference<const D: usize>(
    dims: [usize; D],
    spacing: [f64; D],
    idx: [usize; D],
    value: impl Fn([usize; D]) -> f32,
) -> [f32; D] {
    std::array::from_fn(|a| {
        let n = dims[a];
        if n == 1 {
            return 0.0;
        }
        let (lo, hi) = (idx[a].saturating_sub(1), (idx[a] + 1).min(n - 1));
        let mut il = idx;
        let mut ih = idx;
        il[a] = lo;
        ih[a] = hi;
        let d = value(ih) as f64 - value(il) as f64;
        (d / ((hi - lo) as f64 * spacing[a])) as f32
    })
}

impl AnyGrid {
    /// Wraps a grid of a dimension known only as a const parameter (2, 3 or 4).
    pub fn from_dim<const D: usize>(g: Grid<D>) -> AnyGrid {
        let b: Box<dyn std::any::Any> = Box::new(g);
        match D {
            2 => AnyGrid::D2(*b.downcast().expect("D = 2")),
            3 => AnyGrid::D3(*b.downcast().expect("D = 3")),
            4 => AnyGrid::D4(*b.downcast().expect("D = 4")),
            _ => panic!("grids have 2, 3 or 4 dimensions, not {D}"),
        }
    }

    /// The grid as `Grid<D>` if it has dimension D.
    pub fn as_dim<const D: usize>(&self) -> Option<&Grid<D>> {
        crate::with_grid!(self, g => (g as &dyn std::any::Any).downcast_ref::<Grid<D>>())
    }

    pub fn dim(&self) -> usize {
        match self {
            AnyGrid::D2(_) => 2,
            AnyGrid::D3(_) => 3,
            AnyGrid::D4(_) => 4,
        }
    }
}

impl<const D: usize> Grid<D> {
    /// A grid filled with zeros.
    pub fn zeros(
        dims: [usize; D],
        origin: [f64; D],
        spacing: [f64; D],
        ncomp: usize,
    ) -> Result<Self, GridError> {
        let n = dims.iter().product::<usize>() * ncomp;
        Self::from_vec(dims, origin, spacing, ncomp, vec![0.0; n])
    }

    /// A grid over existing data in the layout described in the module docs.
    pub fn from_vec(
        dims: [usize; D],
        origin: [f64; D],
        spacing: [f64; D],
        ncomp: usize,
        data: Vec<f32>,
    ) -> Result<Self, GridError> {
        if dims.contains(&0) {
            return Err(GridError::EmptyAxis(dims.to_vec()));
        }
        if spacing.iter().any(|h| !(h.is_finite() && *h > 0.0)) {
            return Err(GridError::BadSpacing(spacing.to_vec()));
        }
        if origin.iter().any(|o| !o.is_finite()) {
            return Err(GridError::BadOrigin(origin.to_vec()));
        }
        if ncomp == 0 {
            return Err(GridError::NoComponents);
        }
        let expected = dims.iter().product::<usize>() * ncomp;
        if data.len() != expected {
            return Err(GridError::DataLength {
                found: data.len(),
                expected,
                dims: dims.to_vec(),
                ncomp,
            });
        }
        Ok(Grid {
            dims,
            origin,
            spacing,
            ncomp,
            data,
        })
    }

    /// A scalar grid with `f(world position)` at every node, evaluated in parallel.
    pub fn from_fn<F>(
        dims: [usize; D],
        origin: [f64; D],
        spacing: [f64; D],
        f: F,
    ) -> Result<Self, GridError>
    where
        F: Fn([f64; D]) -> f32 + Sync,
    {
        let mut g = Self::zeros(dims, origin, spacing, 1)?;
        let g_ref = &g.clone_meta();
        g.data
            .par_iter_mut()
            .enumerate()
            .for_each(|(lin, v)| *v = f(g_ref.position(g_ref.unlinear(lin))));
        Ok(g)
    }

    /// A vector grid with `f(world position, out)` filling the `ncomp` components of each node.
    pub fn from_fn_comps<F>(
        dims: [usize; D],
        origin: [f64; D],
        spacing: [f64; D],
        ncomp: usize,
        f: F,
    ) -> Result<Self, GridError>
    where
        F: Fn([f64; D], &mut [f32]) + Sync,
    {
        let mut g = Self::zeros(dims, origin, spacing, ncomp)?;
        let meta = g.clone_meta();
        g.data
            .par_chunks_mut(ncomp)
            .enumerate()
            .for_each(|(lin, out)| f(meta.position(meta.unlinear(lin)), out));
        Ok(g)
    }

    /// Same placement and component count, no data (for index arithmetic in parallel loops).
    fn clone_meta(&self) -> Grid<D> {
        Grid {
            dims: self.dims,
            origin: self.origin,
            spacing: self.spacing,
            ncomp: self.ncomp,
            data: Vec::new(),
        }
    }

    /// A grid of the same placement with `ncomp` zeroed components.
    pub fn zeros_like(&self, ncomp: usize) -> Grid<D> {
        Grid::zeros(self.dims, self.origin, self.spacing, ncomp).expect("placement already valid")
    }

    /// Nodes per axis (x first).
    pub fn dims(&self) -> [usize; D] {
        self.dims
    }
    pub fn origin(&self) -> [f64; D] {
        self.origin
    }
    pub fn spacing(&self) -> [f64; D] {
        self.spacing
    }
    pub fn ncomp(&self) -> usize {
        self.ncomp
    }
    /// Number of nodes.
    pub fn num_nodes(&self) -> usize {
        self.dims.iter().product()
    }
    /// All values, in the module's layout.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }
    /// World position of the last node, per axis.
    pub fn max_corner(&self) -> [f64; D] {
        std::array::from_fn(|a| self.origin[a] + (self.dims[a] - 1) as f64 * self.spacing[a])
    }

    /// Flat node index (x fastest).
    #[inline]
    pub fn linear(&self, idx: [usize; D]) -> usize {
        let mut lin = 0;
        for a in (0..D).rev() {
            debug_assert!(idx[a] < self.dims[a]);
            lin = lin * self.dims[a] + idx[a];
        }
        lin
    }

    /// Node index of a flat index.
    #[inline]
    pub fn unlinear(&self, mut lin: usize) -> [usize; D] {
        let mut idx = [0; D];
        for a in 0..D {
            idx[a] = lin % self.dims[a];
            lin /= self.dims[a];
        }
        idx
    }

    /// World position of a node.
    #[inline]
    pub fn position(&self, idx: [usize; D]) -> [f64; D] {
        std::array::from_fn(|a| self.origin[a] + idx[a] as f64 * self.spacing[a])
    }

    /// Component `c` at a node.
    #[inline]
    pub fn get(&self, idx: [usize; D], c: usize) -> f32 {
        self.data[self.linear(idx) * self.ncomp + c]
    }

    #[inline]
    pub fn set(&mut self, idx: [usize; D], c: usize, v: f32) {
        let i = self.linear(idx) * self.ncomp + c;
        self.data[i] = v;
    }

    /// All components at a node.
    #[inline]
    pub fn node(&self, idx: [usize; D]) -> &[f32] {
        let i = self.linear(idx) * self.ncomp;
        &self.data[i..i + self.ncomp]
    }

    /// Continuous index coordinates of a world position (not clamped).
    #[inline]
    pub fn continuous_index(&self, p: [f64; D]) -> [f64; D] {
        std::array::from_fn(|a| (p[a] - self.origin[a]) / self.spacing[a])
    }

    /// The 2^D corner nodes and multilinear weights around world position `p`; positions
    /// outside the grid are clamped to its boundary (constant extrapolation).
    #[inline]
    fn stencil(&self, p: [f64; D]) -> ([usize; D], [f64; D]) {
        let u = self.continuous_index(p);
        let mut base = [0usize; D];
        let mut frac = [0f64; D];
        for a in 0..D {
            let n = self.dims[a];
            if n == 1 {
                continue;
            }
            let x = u[a].clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n - 2);
            base[a] = i;
            frac[a] = x - i as f64;
        }
        (base, frac)
    }

    /// Multilinear interpolation of every component at world position `p` into `out`.
    pub fn sample_into(&self, p: [f64; D], out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.ncomp);
        let (base, frac) = self.stencil(p);
        let mut acc = [0f64; 8];
        let nc = self.ncomp;
        let mut acc_vec;
        let acc: &mut [f64] = if nc <= 8 {
            &mut acc[..nc]
        } else {
            acc_vec = vec![0f64; nc];
            &mut acc_vec
        };
        for corner in 0..(1usize << D) {
            let mut w = 1.0;
            let mut idx = base;
            for a in 0..D {
                let bit = (corner >> a) & 1;
                if bit == 1 {
                    w *= frac[a];
                    idx[a] = (idx[a] + 1).min(self.dims[a] - 1);
                } else {
                    w *= 1.0 - frac[a];
                }
            }
            if w == 0.0 {
                continue;
            }
            let off = self.linear(idx) * nc;
            for c in 0..nc {
                acc[c] += w * self.data[off + c] as f64;
            }
        }
        for c in 0..nc {
            out[c] = acc[c] as f32;
        }
    }

    /// Multilinear interpolation of component 0 at world position `p`.
    pub fn sample(&self, p: [f64; D]) -> f32 {
        let (base, frac) = self.stencil(p);
        let mut acc = 0f64;
        for corner in 0..(1usize << D) {
            let mut w = 1.0;
            let mut idx = base;
            for a in 0..D {
                if (corner >> a) & 1 == 1 {
                    w *= frac[a];
                    idx[a] = (idx[a] + 1).min(self.dims[a] - 1);
                } else {
                    w *= 1.0 - frac[a];
                }
            }
            if w != 0.0 {
                acc += w * self.data[self.linear(idx) * self.ncomp] as f64;
            }
        }
        acc as f32
    }

    /// Central-difference gradient of component `c` at a node (one-sided at the boundary, zero
    /// along an axis with a single node), in world units.
    pub fn gradient_at(&self, idx: [usize; D], c: usize) -> [f32; D] {
        central_difference(self.dims, self.spacing, idx, |i| self.get(i, c))
    }

    /// The gradient of component 0 as a `D`-component grid of the same placement.
    pub fn gradient(&self) -> Grid<D> {
        let mut g = self.zeros_like(D);
        let meta = self.clone_meta();
        g.data.par_chunks_mut(D).enumerate().for_each(|(lin, out)| {
            out.copy_from_slice(&self.gradient_at(meta.unlinear(lin), 0));
        });
        g
    }

    /// Smallest and largest value over all components, `None` if any is NaN.
    pub fn range(&self) -> Option<(f32, f32)> {
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        for &v in &self.data {
            if v.is_nan() {
                return None;
            }
            lo = lo.min(v);
            hi = hi.max(v);
        }
        Some((lo, hi))
    }
}

impl<const D: usize> Grid<D> {
    /// The slice of a space-time grid (time the last axis) at time node `k`, a grid of the
    /// `E = D − 1` spatial axes: one grid, or for D-component vectors the spatial (D−1)-vector
    /// and the time component.
    pub fn time_slice<const E: usize>(&self, k: usize) -> Vec<Grid<E>> {
        assert_eq!(E + 1, D, "a slice drops the time axis");
        let dims = self.dims();
        let nc = self.ncomp();
        let n: usize = dims[..E].iter().product();
        let block = &self.data()[k * n * nc..(k + 1) * n * nc];
        let (o, h) = (self.origin(), self.spacing());
        let make = |nc: usize, data: Vec<f32>| {
            Grid::from_vec(
                std::array::from_fn(|a| dims[a]),
                std::array::from_fn(|a| o[a]),
                std::array::from_fn(|a| h[a]),
                nc,
                data,
            )
            .expect("slice of a valid grid")
        };
        if nc == D {
            let spatial = block
                .chunks_exact(D)
                .flat_map(|c| c[..E].to_vec())
                .collect();
            let temporal = block.chunks_exact(D).map(|c| c[E]).collect();
            vec![make(E, spatial), make(1, temporal)]
        } else {
            vec![make(nc, block.to_vec())]
        }
    }

    /// The time of node `k` along the last (time) axis of a space-time grid.
    pub fn time_of(&self, k: usize) -> f64 {
        self.origin()[D - 1] + k as f64 * self.spacing()[D - 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testutil::Lcg;

    fn linear_reproduced<const D: usize>(dims: [usize; D]) {
        let origin: [f64; D] = std::array::from_fn(|a| -0.5 + 0.1 * a as f64);
        let spacing: [f64; D] = std::array::from_fn(|a| 0.1 + 0.05 * a as f64);
        let coef: [f64; D] = std::array::from_fn(|a| 1.5 - 0.7 * a as f64);
        let f = |p: [f64; D]| 0.3 + (0..D).map(|a| coef[a] * p[a]).sum::<f64>();
        let g = Grid::from_fn(dims, origin, spacing, |p| f(p) as f32).unwrap();
        let hi = g.max_corner();
        let mut rng = Lcg(42 + D as u64);
        for _ in 0..500 {
            let p: [f64; D] =
                std::array::from_fn(|a| origin[a] + rng.next_f32() as f64 * (hi[a] - origin[a]));
            let s = g.sample(p) as f64;
            assert!((s - f(p)).abs() < 1e-5, "D={D} at {p:?}: {s} vs {}", f(p));
            let mut out = [0f32; 1];
            g.sample_into(p, &mut out);
            assert!((out[0] as f64 - f(p)).abs() < 1e-5);
        }
        // at nodes the sample is the stored value, and the gradient of a linear field is exact
        for lin in (0..g.num_nodes()).step_by(7) {
            let idx = g.unlinear(lin);
            assert_eq!(g.linear(idx), lin);
            assert!((g.sample(g.position(idx)) - g.get(idx, 0)).abs() < 1e-6);
            let grad = g.gradient_at(idx, 0);
            for a in 0..D {
                assert!(
                    (grad[a] as f64 - coef[a]).abs() < 1e-3,
                    "grad {grad:?} vs {coef:?}"
                );
            }
        }
    }

    #[test]
    fn multilinear_reproduces_linear_functions_2d_3d_4d() {
        linear_reproduced([7, 5]);
        linear_reproduced([6, 4, 5]);
        linear_reproduced([5, 4, 3, 6]);
    }

    #[test]
    fn central_differences_of_quadratic_are_exact_inside() {
        // f = x² + 3 y z − t²; ∂f = (2x, 3z, 3y, −2t) exactly for central differences
        let g = Grid::<4>::from_fn(
            [6, 5, 5, 4],
            [-1.0, 0.0, 0.5, -0.3],
            [0.25, 0.2, 0.3, 0.1],
            |p| (p[0] * p[0] + 3.0 * p[1] * p[2] - p[3] * p[3]) as f32,
        )
        .unwrap();
        let grad = g.gradient();
        assert_eq!(grad.ncomp(), 4);
        for lin in 0..g.num_nodes() {
            let idx = g.unlinear(lin);
            if (0..4).any(|a| idx[a] == 0 || idx[a] == g.dims()[a] - 1) {
                continue;
            }
            let p = g.position(idx);
            let want = [2.0 * p[0], 3.0 * p[2], 3.0 * p[1], -2.0 * p[3]];
            for a in 0..4 {
                assert!(
                    (grad.get(idx, a) as f64 - want[a]).abs() < 1e-4,
                    "{idx:?} axis {a}"
                );
            }
        }
    }

    #[test]
    fn vector_sampling_and_clamping() {
        let g = Grid::<2>::from_fn_comps([3, 2], [0.0, 0.0], [1.0, 1.0], 2, |p, out| {
            out[0] = p[0] as f32;
            out[1] = 10.0 * p[1] as f32;
        })
        .unwrap();
        let mut out = [0f32; 2];
        g.sample_into([1.5, 0.25], &mut out);
        assert_eq!(out, [1.5, 2.5]);
        // outside the grid the boundary value is held
        g.sample_into([-3.0, 9.0], &mut out);
        assert_eq!(out, [0.0, 10.0]);
        // memory layout: x fastest, components innermost
        assert_eq!(
            g.data(),
            &[0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 10.0, 1.0, 10.0, 2.0, 10.0]
        );
    }

    #[test]
    fn dimension_generic_wrapping() {
        let g = Grid::<3>::zeros([2, 3, 4], [0.0; 3], [1.0; 3], 1).unwrap();
        let a = AnyGrid::from_dim(g.clone());
        assert_eq!(a.dim(), 3);
        assert_eq!(a.as_dim::<3>(), Some(&g));
        assert!(a.as_dim::<2>().is_none() && a.as_dim::<4>().is_none());
    }

    #[test]
    fn invalid_grids_are_rejected() {
        assert!(matches!(
            Grid::<2>::zeros([0, 3], [0.0; 2], [1.0; 2], 1),
            Err(GridError::EmptyAxis(_))
        ));
        assert!(matches!(
            Grid::<2>::zeros([2, 3], [0.0; 2], [1.0, -1.0], 1),
            Err(GridError::BadSpacing(_))
        ));
        assert!(matches!(
            Grid::<3>::from_vec([2, 2, 2], [0.0; 3], [1.0; 3], 1, vec![0.0; 7]),
            Err(GridError::DataLength {
                found: 7,
                expected: 8,
                ..
            })
        ));
    }
}
