//! The losses and gradients paper A trains its networks with (appendix B), as grid operations:
//!
//! - [`Deformer::loss_and_beta_grad`]: L = ½ Σ (tanh(ψ̃/w) − tanh(φ/w))² for ψ̃ = ψ0(x − v_fin)
//!   and dL/dβ_i = Σ_x r(x) · (−∇ψ0(x − v_fin) · ∂v_fin/∂β_i(x)) (Eq. 13, 14), with
//!   ∂v_fin/∂β_i carried by the same forward advection as v_fin (Eq. 18) — or, for the comparison
//!   of appendix fig. 15, by a plain backward advection u*_i(x − v_inv(x)).
//! - [`refine_loss_and_grad`]: L for ψ = ψ̃(x − w_j) (Eq. 20–21) and dL/dw_j =
//!   −Σ_{x ∈ region j} r(x) ∇ψ̃(x − w_j) (Eq. 22). Algorithm 1 advects a finite-difference
//!   gradient of ψ̃; we use the exact gradient of the multilinear interpolant that ψ is sampled
//!   from (with the ±1 extrapolation), so that dL/dw is the derivative of the loss we evaluate:
//!   with the finite-difference version, training on the 4D drop sweep (41³ × 40, the drop 4
//!   cells wide) diverged at the paper's learning rate.
//!
//! r(x) is the derivative of the loss with respect to ψ at x: (tanh(ψ/w) − tanh(φ/w)) ·
//! (1 − tanh²(ψ/w)) / w.

use super::{par_nodes, Deformer, Stencil};
use crate::grid::Grid;
use rayon::prelude::*;

/// How ∂v_fin/∂β_i is estimated.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum BetaGradient {
    /// u*_i pushed by the forward advection of Eq. 10 (Eq. 18): the paper's method.
    Forward,
    /// u*_i(x − v_inv(x)), a regular backward advection (does not converge, appendix fig. 15).
    Backward,
}

/// ½ (tanh(ψ/w) − tanh(φ/w))² and its derivative with respect to ψ.
#[inline(always)]
pub fn tanh_loss(psi: f32, phi: f32, width: f32) -> (f64, f32) {
    let inv = 1.0 / width;
    let a = (psi * inv).tanh();
    let b = (phi * inv).tanh();
    let r = a - b;
    (0.5 * (r as f64) * (r as f64), r * (1.0 - a * a) * inv)
}

/// The tanh loss of two grids of identical layout.
pub fn grid_loss(psi: &[f32], phi: &[f32], width: f32) -> f64 {
    crate::par::sum_f64(psi.par_iter().zip(phi.par_iter()), |(&a, &b)| {
        tanh_loss(a, b, width).0
    })
}

impl<const D: usize> Deformer<D> {
    /// For weights β: ψ̃ into `psi_out`, the tanh loss against `target` (ψ0's layout) and
    /// dL/dβ.
    pub fn loss_and_beta_grad(
        &mut self,
        beta: &[f32],
        target: &[f32],
        width: f32,
        mode: BetaGradient,
        psi_out: &mut [f32],
    ) -> Result<(f64, Vec<f64>), super::DefoError> {
        self.set_beta(beta)?;
        let n = self.ustar.len();
        let m = self.vfin.len();
        self.dv.resize_with(n, Vec::new);
        for i in 0..n {
            let mut dv = std::mem::take(&mut self.dv[i]);
            dv.resize(m, 0.0);
            match mode {
                BetaGradient::Forward => self.fa.push(self.ustar[i].data(), &mut dv),
                BetaGradient::Backward => {
                    let g = &self.ustar[i];
                    let st = Stencil::of(g);
                    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / g.spacing()[a] as f32);
                    let vinv = &self.vinv;
                    par_nodes(g.dims(), D, &mut dv, |lin, idx, o| {
                        let q: [f32; D] =
                            std::array::from_fn(|a| idx[a] as f32 - vinv[lin * D + a] * inv_h[a]);
                        o.copy_from_slice(&st.sample_vec(g.data(), &q));
                    });
                }
            }
            self.dv[i] = dv;
        }
        let psi0 = &self.psi0;
        let st = Stencil::of(psi0);
        let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi0.spacing()[a] as f32);
        let nx = st.dims()[0];
        let (up, vfin, dvs) = (&self.up, &self.vfin, &self.dv);
        let nxc = up.from[0];
        let (loss, grad, ..) = crate::par::fold_ordered(
            psi_out
                .par_chunks_mut(nx)
                .zip(target.par_chunks(nx))
                .enumerate(),
            || {
                (
                    0.0f64,
                    vec![0.0f64; n],
                    vec![0f32; nxc * D],
                    vec![0f32; nx * D],
                    vec![vec![0f32; nx * D]; n],
                )
            },
            |(mut l, mut g, mut line, mut row_v, mut row_dv), (row, (out, phi))| {
                let mut idx = st.unlinear(row * nx);
                up.row(vfin, &idx, &mut line, &mut row_v);
                for (i, r) in row_dv.iter_mut().enumerate() {
                    up.row(&dvs[i], &idx, &mut line, r);
                }
                for (k, (o, &ph)) in out.iter_mut().zip(phi).enumerate() {
                    idx[0] = k;
                    let v = &row_v[k * D..k * D + D];
                    let q: [f32; D] = std::array::from_fn(|a| idx[a] as f32 - v[a] * inv_h[a]);
                    let (psi, grad_psi) = st.sample_sdf_grad(psi0.data(), &q);
                    *o = psi;
                    let (lk, r) = tanh_loss(psi, ph, width);
                    l += lk;
                    if r != 0.0 {
                        for (i, rd) in row_dv.iter().enumerate() {
                            let d = &rd[k * D..k * D + D];
                            let dot: f32 = (0..D).map(|a| grad_psi[a] * d[a]).sum();
                            g[i] -= (r * dot) as f64;
                        }
                    }
                }
                (l, g, line, row_v, row_dv)
            },
            |(la, mut ga, line, row_v, row_dv), (lb, gb, ..)| {
                for (a, b) in ga.iter_mut().zip(gb) {
                    *a += b;
                }
                (la + lb, ga, line, row_v, row_dv)
            },
        );
        Ok((loss, grad))
    }
}

/// Corners of a multilinear blend in up to 4 dimensions.
const MAX_BLEND: usize = 16;

/// For a refinement field `w` (D components per node of a grid with `w_dims` nodes over ψ̃'s
/// box): ψ = ψ̃(x − w(x)) into `psi_out` (w(x) = w_j of x's region, or w blended multilinearly
/// from its 2^D nodes around x: `mode`), the tanh loss against `target`, and dL/dw into
/// `grad_w` (w's layout; with `Smooth` each node's share is its blending weight).
#[allow(clippy::too_many_arguments)]
pub fn refine_loss_and_grad<const D: usize>(
    psi_t: &Grid<D>,
    w: &[f32],
    w_dims: [usize; D],
    target: &[f32],
    width: f32,
    psi_out: &mut [f32],
    grad_w: &mut [f32],
    mode: super::Refinement,
) -> f64 {
    let st = Stencil::of(psi_t);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi_t.spacing()[a] as f32);
    let data = psi_t.data();
    let at = |idx: &[usize; D], wx: &[f32; D]| {
        let q: [f32; D] = std::array::from_fn(|a| idx[a] as f32 - wx[a] * inv_h[a]);
        let (psi, gp) = st.sample_sdf_grad(data, &q);
        (psi, gp.map(|g| -g))
    };
    refinement_loss(
        st.dims(),
        w,
        w_dims,
        target,
        width,
        psi_out,
        grad_w,
        mode,
        at,
    )
}

/// The loss and dL/dw of a refinement over a grid of `dims` nodes, shared by both advection
/// forms: at every node x, w(x) (world units) as `mode` reads it, `at(x, w(x))` = (ψ(x),
/// ∂ψ(x)/∂w(x)), the tanh loss against `target`, and r·∂ψ/∂w scattered to w's nodes by their
/// blending weights (one node of weight 1 with `Constant`). Rows in parallel, their parts added
/// in order (the same bits for any thread count).
#[allow(clippy::too_many_arguments)]
pub(crate) fn refinement_loss<const D: usize>(
    dims: [usize; D],
    w: &[f32],
    w_dims: [usize; D],
    target: &[f32],
    width: f32,
    psi_out: &mut [f32],
    grad_w: &mut [f32],
    mode: super::Refinement,
    at: impl Fn(&[usize; D], &[f32; D]) -> (f32, [f32; D]) + Sync,
) -> f64 {
    let st = Stencil::new(dims, [1.0; D]);
    let wst = Stencil::new(w_dims, [1.0; D]);
    let nearest = super::regions(dims, w_dims);
    let blend = super::blend_tables(dims, w_dims);
    let smooth = mode == super::Refinement::Smooth;
    let corners = 1usize << D;
    let nx = dims[0];
    let nw = wst.num_nodes();
    let parts: Vec<(f64, Vec<f32>)> = psi_out
        .par_chunks_mut(nx)
        .zip(target.par_chunks(nx))
        .enumerate()
        .fold_chunks(
            crate::par::part_len(target.len().div_ceil(nx.max(1))),
            || (0.0f64, vec![0f32; nw * D]),
            |(mut l, mut g), (row, (out, phi))| {
                let mut idx = st.unlinear(row * nx);
                let mut js = [0usize; MAX_BLEND];
                let mut lam = [0f32; MAX_BLEND];
                for (k, (o, &ph)) in out.iter_mut().zip(phi).enumerate() {
                    idx[0] = k;
                    // w(x) and the refinement nodes it is made of, with their weights
                    let mut wx = [0f32; D];
                    let n_js = if smooth {
                        for c in 0..corners {
                            let (mut j, mut lw) = (0, 1.0f32);
                            for a in 0..D {
                                let (n, f) = blend[a][idx[a]][(c >> a) & 1];
                                j += n * wst.strides()[a];
                                lw *= f;
                            }
                            js[c] = j;
                            lam[c] = lw;
                            for a in 0..D {
                                wx[a] += lw * w[j * D + a];
                            }
                        }
                        corners
                    } else {
                        let j: usize = (0..D).map(|a| nearest[a][idx[a]] * wst.strides()[a]).sum();
                        js[0] = j;
                        lam[0] = 1.0;
                        wx.copy_from_slice(&w[j * D..j * D + D]);
                        1
                    };
                    let (psi, dpsi) = at(&idx, &wx);
                    *o = psi;
                    let (lk, r) = tanh_loss(psi, ph, width);
                    l += lk;
                    if r != 0.0 {
                        for t in 0..n_js {
                            if lam[t] != 0.0 {
                                for b in 0..D {
                                    g[js[t] * D + b] += r * lam[t] * dpsi[b];
                                }
                            }
                        }
                    }
                }
                (l, g)
            },
        )
        .collect();
    let loss = parts.iter().map(|p| p.0).sum();
    let grads: Vec<Vec<f32>> = parts.into_iter().map(|p| p.1).collect();
    if grads.is_empty() {
        grad_w.fill(0.0);
    } else {
        grad_w.copy_from_slice(&crate::par::add_vectors(&grads));
    }
    loss
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::defo::{align, Deformer, Refinement};

    fn disc(n: usize, c: [f64; 2], r: f64) -> Grid<2> {
        Grid::from_fn([n, n], [0.0; 2], [1.0 / (n - 1) as f64; 2], |p| {
            (((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() - r) as f32
        })
        .unwrap()
    }

    fn field(n: usize, f: impl Fn([f64; 2]) -> [f64; 2] + Sync) -> Grid<2> {
        Grid::from_fn_comps([n, n], [0.0; 2], [1.0 / (n - 1) as f64; 2], 2, |p, o| {
            let v = f(p);
            o[0] = v[0] as f32;
            o[1] = v[1] as f32;
        })
        .unwrap()
    }

    #[test]
    fn beta_gradient_matches_finite_differences() {
        // ψ0 a disc, u1 a translation, u2 a growth about the moved centre; target in between.
        let psi0 = disc(49, [0.35, 0.5], 0.12);
        let u1 = field(25, |_| [0.25, 0.0]);
        let u2 = field(25, |p| [0.08 * (p[0] - 0.6), 0.08 * (p[1] - 0.5)]);
        let target = disc(49, [0.5, 0.5], 0.15);
        let mut d = Deformer::new(psi0, align(&[u1, u2]).unwrap()).unwrap();
        let w = 0.05;
        let beta = [0.4f32, 0.6];
        let mut psi = vec![0.0; 49 * 49];
        let (l0, g) = d
            .loss_and_beta_grad(&beta, target.data(), w, BetaGradient::Forward, &mut psi)
            .unwrap();
        assert!(l0 > 0.0);
        for i in 0..2 {
            let eps = 1e-3;
            let mut loss_at = |b: f32| {
                let mut bb = beta;
                bb[i] = b;
                d.loss_and_beta_grad(&bb, target.data(), w, BetaGradient::Forward, &mut psi)
                    .unwrap()
                    .0
            };
            let fd = (loss_at(beta[i] + eps) - loss_at(beta[i] - eps)) / (2.0 * eps as f64);
            // the Jacobian J_V of v_fin is dropped (Eq. 17): exact up to a factor ≈ (1 + J),
            // here J ≈ 0.08 from u_2's growth
            assert!(
                (g[i] - fd).abs() <= 0.15 * fd.abs().max(1e-3 * l0),
                "β_{i}: analytic {} vs finite differences {fd}",
                g[i]
            );
            assert_eq!(g[i].signum(), fd.signum());
        }
    }

    #[test]
    fn refinement_gradient_matches_finite_differences_in_4d() {
        let n = 11;
        let h = 1.0 / (n - 1) as f64;
        // tilted planes: the central-difference gradient of Eq. 22 is exact for them, so the
        // analytic gradient must match finite differences up to the ±1 extrapolation at the sides
        let plane = |c: f64| {
            Grid::<4>::from_fn(
                [n, n, n, n - 1],
                [0.0; 4],
                [h, h, h, 1.0 / (n - 2) as f64],
                move |p| (0.5 * p[0] + 0.3 * p[1] - 0.6 * p[2] + 0.4 * p[3] - c) as f32,
            )
            .unwrap()
        };
        let psi = plane(0.3);
        let target = plane(0.33);
        let wd = [3, 3, 3, 3];
        let nw = 81;
        let mut w = vec![0.0f32; nw * 4];
        for (k, v) in w.iter_mut().enumerate() {
            *v = 0.01 * ((k % 7) as f32 - 3.0);
        }
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = vec![0.0; psi.num_nodes()];
            let mut g = vec![0.0; nw * 4];
            let l0 = refine_loss_and_grad(&psi, &w, wd, target.data(), 0.1, &mut out, &mut g, mode);
            assert!(l0 > 0.0);
            let mut scratch = vec![0.0; nw * 4];
            for &k in &[40 * 4, 40 * 4 + 3, 13 * 4 + 1, 67 * 4 + 2] {
                let eps = 2e-3;
                let mut at = |v: f32| {
                    let mut ww = w.clone();
                    ww[k] = v;
                    let (t, o, s) = (target.data(), &mut out, &mut scratch);
                    refine_loss_and_grad(&psi, &ww, wd, t, 0.1, o, s, mode)
                };
                let fd = (at(w[k] + eps) - at(w[k] - eps)) / (2.0 * eps as f64);
                assert!(
                    (g[k] as f64 - fd).abs() <= 0.2 * fd.abs().max(1e-2),
                    "{mode:?} w[{k}]: analytic {} vs finite differences {fd}",
                    g[k]
                );
            }
        }
    }

    #[test]
    fn refinement_gradient_matches_finite_differences() {
        let psi = disc(33, [0.5, 0.5], 0.2);
        let target = disc(33, [0.55, 0.48], 0.2);
        let wd = [5, 5];
        let mut w = vec![0.01f32; 25 * 2];
        w[12 * 2] = 0.03;
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = vec![0.0; 33 * 33];
            let mut g = vec![0.0; 50];
            let l0 =
                refine_loss_and_grad(&psi, &w, wd, target.data(), 0.05, &mut out, &mut g, mode);
            assert!(l0 > 0.0);
            // the loss is what generation gives: ψ = refine_with(ψ̃, w, mode)
            let wg = Grid::from_vec(wd, [0.0; 2], [0.25; 2], 2, w.clone()).unwrap();
            let gen = crate::defo::refine_with(&psi, &wg, mode).unwrap();
            let lg: f64 = gen
                .data()
                .iter()
                .zip(target.data())
                .map(|(&a, &b)| tanh_loss(a, b, 0.05).0)
                .sum();
            assert!((lg - l0).abs() <= 1e-4 * l0, "{mode:?}: {lg} vs {l0}");
            let mut scratch = vec![0.0; 50];
            for &k in &[12 * 2, 12 * 2 + 1, 7 * 2, 13 * 2 + 1] {
                let eps = 2e-3;
                let mut at = |v: f32| {
                    let mut ww = w.clone();
                    ww[k] = v;
                    let (t, o, s) = (target.data(), &mut out, &mut scratch);
                    refine_loss_and_grad(&psi, &ww, wd, t, 0.05, o, s, mode)
                };
                let fd = (at(w[k] + eps) - at(w[k] - eps)) / (2.0 * eps as f64);
                assert!(
                    (g[k] as f64 - fd).abs() <= 0.2 * fd.abs().max(1e-2),
                    "{mode:?} w[{k}]: analytic {} vs finite differences {fd}",
                    g[k]
                );
            }
        }
    }
}
