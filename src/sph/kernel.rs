//! SPH kernels.

/// The cubic spline kernel with support radius `h` (W = 0 for |x| ≥ h), normalised in `D`
/// dimensions (Monaghan 1992 in the compact-support form used by SPlisHSPlasH).
#[derive(Debug, Clone, Copy)]
pub struct CubicSpline<const D: usize> {
    h: f32,
    inv_h: f32,
    sigma: f32,
}

impl<const D: usize> CubicSpline<D> {
    pub fn new(h: f32) -> Self {
        let pi = std::f32::consts::PI;
        let sigma = match D {
            1 => 4.0 / (3.0 * h),
            2 => 40.0 / (7.0 * pi * h * h),
            3 => 8.0 / (pi * h * h * h),
            _ => panic!("cubic spline kernel defined for 1, 2 and 3 dimensions"),
        };
        CubicSpline {
            h,
            inv_h: 1.0 / h,
            sigma,
        }
    }

    /// Support radius.
    pub fn support(&self) -> f32 {
        self.h
    }

    /// W(r).
    #[inline(always)]
    pub fn w(&self, r: f32) -> f32 {
        let q = r * self.inv_h;
        if q <= 0.5 {
            self.sigma * (6.0 * q * q * (q - 1.0) + 1.0)
        } else if q < 1.0 {
            let t = 1.0 - q;
            self.sigma * 2.0 * t * t * t
        } else {
            0.0
        }
    }

    /// W(0).
    pub fn w_zero(&self) -> f32 {
        self.sigma
    }

    /// ∇W at offset `x` (= x_i − x_j) with |x| = `r`; zero at r = 0.
    #[inline(always)]
    pub fn grad(&self, x: [f32; D], r: f32) -> [f32; D] {
        let q = r * self.inv_h;
        if r <= 1e-9 * self.h || q >= 1.0 {
            return [0.0; D];
        }
        let dw_dq = if q <= 0.5 {
            6.0 * q * (3.0 * q - 2.0)
        } else {
            let t = 1.0 - q;
            -6.0 * t * t
        };
        let f = self.sigma * dw_dq * self.inv_h / r;
        std::array::from_fn(|a| f * x[a])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫W = 1 and ∇W = dW/dr by finite differences, by brute-force quadrature.
    fn normalised<const D: usize>() {
        let k = CubicSpline::<D>::new(0.7);
        let n: usize = if D == 3 { 70 } else { 400 };
        let dx = 2.0 * 0.7 / n as f32;
        let mut sum = 0.0f64;
        let total = n.pow(D as u32);
        for lin in 0..total {
            let mut r2 = 0.0;
            let mut l = lin;
            for _ in 0..D {
                let c = -0.7 + (l % n) as f32 * dx + 0.5 * dx;
                r2 += c * c;
                l /= n;
            }
            sum += k.w(r2.sqrt()) as f64 * (dx as f64).powi(D as i32);
        }
        assert!((sum - 1.0).abs() < 2e-3, "D={D}: ∫W = {sum}");
        for r in [0.05f32, 0.2, 0.34, 0.36, 0.5, 0.69] {
            let e = 1e-3;
            let fd = (k.w(r + e) - k.w(r - e)) / (2.0 * e);
            let mut x = [0.0; D];
            x[0] = r;
            let g = k.grad(x, r)[0];
            assert!(
                (g - fd).abs() < 1e-2 * k.w_zero() / 0.7 + 1e-3,
                "D={D} r={r}: {g} vs {fd}"
            );
        }
    }

    #[test]
    fn cubic_spline_is_normalised_with_consistent_gradient() {
        normalised::<2>();
        normalised::<3>();
    }
}
