//! Multilinear sampling in index space with the SDF extrapolation ∂ψ/∂n = ±1 outside the
//! domain (paper A, "Special care is required for boundary conditions"), and the analytic
//! gradient of the interpolant.

use super::*;

/// Addressing of a `D`-dimensional node grid for multilinear sampling in continuous index
/// coordinates (node i of axis a at q_a = i).
#[derive(Debug, Clone, Copy)]
pub struct Stencil<const D: usize> {
    pub(super) dims: [usize; D],
    pub(super) hi: [f32; D],
    pub(super) imax: [usize; D],
    pub(super) strides: [usize; D],
    pub(super) offsets: [usize; MAX_CORNERS],
    pub(super) spacing: [f32; D],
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
    pub(super) fn locate(&self, q: &[f32; D]) -> (usize, [f32; D]) {
        let (base, frac, _) = self.locate_outside(q);
        (base, frac)
    }

    /// [`Self::locate`] and the squared world distance from `q` to the grid box.
    #[inline(always)]
    pub(super) fn locate_outside(&self, q: &[f32; D]) -> (usize, [f32; D], f32) {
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
    pub(super) fn locate_on(&self, a: usize, q: f32) -> (usize, f32, f32) {
        let x = q.clamp(0.0, self.hi[a]);
        let i = (x as usize).min(self.imax[a]);
        (i, x - i as f32, (q - x) * self.spacing[a])
    }

    /// The 2^D multilinear weights; bit a of the corner number selects the upper node on axis a.
    #[inline(always)]
    pub(super) fn weights(frac: &[f32; D]) -> [f32; MAX_CORNERS] {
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
    pub(super) fn dweights(frac: &[f32; D], axis: usize) -> [f32; MAX_CORNERS] {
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
    pub(super) fn outside(&self, q: &[f32; D]) -> (f32, [f32; D]) {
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
    pub(super) fn blend(&self, data: &[f32], base: usize, frac: &[f32; D]) -> f32 {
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

    /// [`Self::sample_vec`] and its Jacobian per unit of index: `jac[a][b]` = ∂v_a/∂q_b, zero
    /// along an axis where `q` lies outside the grid (the field is held constant there) or
    /// that has one node. Each x-pair of corners is blended once (value and x-difference), then
    /// weighted over axes 1..D and by those weights' derivatives.
    #[inline(always)]
    pub fn sample_vec_jac(&self, data: &[f32], q: &[f32; D]) -> ([f32; D], [[f32; D]; D]) {
        let (base, frac) = self.locate(q);
        let inside: [bool; D] =
            std::array::from_fn(|b| self.dims[b] > 1 && q[b] >= 0.0 && q[b] <= self.hi[b]);
        let (mut v, mut jac) = ([0f32; D], [[0f32; D]; D]);
        let f0 = frac[0];
        for c in 0..(1usize << (D - 1)) {
            // the pair's weight over axes 1..D and its derivative along each of them
            let mut wc = 1.0f32;
            let mut dw = [1.0f32; D];
            for a in 1..D {
                let up = (c >> (a - 1)) & 1 == 1;
                let (w, d) = if up {
                    (frac[a], 1.0)
                } else {
                    (1.0 - frac[a], -1.0)
                };
                wc *= w;
                for (b, x) in dw.iter_mut().enumerate().skip(1) {
                    *x *= if b == a { d } else { w };
                }
            }
            let lo = (base + self.offsets[c << 1]) * D;
            let hi = (base + self.offsets[(c << 1) | 1]) * D;
            for k in 0..D {
                let (p0, p1) = (data[lo + k], data[hi + k]);
                let diff = p1 - p0;
                let blend = p0 + f0 * diff;
                v[k] += wc * blend;
                jac[k][0] += wc * diff;
                for b in 1..D {
                    jac[k][b] += dw[b] * blend;
                }
            }
        }
        for row in jac.iter_mut() {
            for (x, &ins) in row.iter_mut().zip(&inside) {
                if !ins {
                    *x = 0.0;
                }
            }
        }
        (v, jac)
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
