//! The fused generation pass: ψ(x) = ψ0(x − w(x) − v_fin(x − w(x))), ψ0 sampled once per
//! node, with v_fin read multilinearly on its own (coarser) grid at the refined position
//! x − w(x) instead of materialising ψ̃ = ψ0(x − v_fin(x)) on ψ0's nodes and sampling that
//! (the two-pass form, Eq. 11 then Eq. 20). Both are discretisations of the same continuous
//! composition ψ̃(x − w) with ψ̃ = ψ0(· − v_fin); the fused one reads ψ0 once instead of twice
//! and interpolates one SDF instead of two. Training uses the same discrete form
//! ([`fused_loss_and_grad`]) when a model's `advection` is `fused`.

use super::learn::refinement_loss;
#[cfg(test)]
use super::learn::tanh_loss;
use super::*;

/// How generation composes the advection by v_fin and the refinement by w (model.json's
/// `advection`; training uses the same one).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Advection {
    /// One pass: ψ0 sampled once at x − w(x) − v_fin(x − w(x)), v_fin multilinear on its grid.
    Fused,
    /// ψ̃ = ψ0(x − v_fin(x)) on ψ0's nodes, then ψ(x) = ψ̃(x − w(x)) (Eq. 11, then Eq. 20–21).
    /// The default: the fused pass measured no faster (reading v_fin's four components at every
    /// shifted node costs what the second SDF sampling it saves does).
    #[default]
    TwoPass,
}

impl Advection {
    pub fn name(self) -> &'static str {
        match self {
            Advection::Fused => "fused",
            Advection::TwoPass => "two-pass",
        }
    }

    /// What models written before the option existed were trained with.
    pub fn legacy() -> Self {
        Advection::TwoPass
    }
}

/// Per axis, fine index → coarse index of a grid of `v_dims` nodes over the same box (the
/// node-aligned mapping of [`Resampler`]); 0 on an axis of one node in either grid.
fn coarse_ratio<const D: usize>(dims: [usize; D], v_dims: [usize; D]) -> [f32; D] {
    std::array::from_fn(|a| {
        if dims[a] > 1 && v_dims[a] > 1 {
            ((v_dims[a] - 1) as f64 / (dims[a] - 1) as f64) as f32
        } else {
            0.0
        }
    })
}

/// The rows' shared work: with `wd` the refinement displacement of a row (component-major,
/// index units of ψ0's grid), v_fin sampled at the refined positions, the total displacement,
/// and ψ0 sampled at x − w − v_fin(x − w) into `o`.
struct RowPass<'a, const D: usize> {
    st: Stencil<D>,
    data: &'a [f32],
    vst: Stencil<D>,
    v: &'a [f32],
    ratio: [f32; D],
    inv_h: [f32; D],
}

impl<const D: usize> RowPass<'_, D> {
    #[inline(always)]
    fn row(&self, idx: &[usize; D], wd: &[f32], s: &mut RowScratch, o: &mut [f32]) {
        let nx = o.len();
        let (q, vv, disp) = (
            &mut s.q[..nx * D],
            &mut s.v[..nx * D],
            &mut s.disp[..nx * D],
        );
        for a in 0..D {
            let (qa, wa) = (&mut q[a * nx..(a + 1) * nx], &wd[a * nx..(a + 1) * nx]);
            let r = self.ratio[a];
            if a == 0 {
                for (i, (qi, &wi)) in qa.iter_mut().zip(wa).enumerate() {
                    *qi = (i as f32 - wi) * r;
                }
            } else {
                let p = idx[a] as f32;
                for (qi, &wi) in qa.iter_mut().zip(wa) {
                    *qi = (p - wi) * r;
                }
            }
        }
        kernels::sample_vec_at(&self.vst, self.v, q, vv);
        for a in 0..D {
            let s = self.inv_h[a];
            let (da, wa) = (&mut disp[a * nx..(a + 1) * nx], &wd[a * nx..(a + 1) * nx]);
            for ((d, &wi), vi) in da.iter_mut().zip(wa).zip(vv.chunks_exact(D)) {
                *d = wi + vi[a] * s;
            }
        }
        kernels::sample_sdf_row(&self.st, self.data, idx, disp, o);
    }
}

struct RowScratch {
    q: Vec<f32>,
    v: Vec<f32>,
    disp: Vec<f32>,
}

impl RowScratch {
    fn new(len: usize) -> Self {
        RowScratch {
            q: vec![0.0; len],
            v: vec![0.0; len],
            disp: vec![0.0; len],
        }
    }
}

/// ψ(x) = ψ0(x − w(x) − v(x − w(x))) for ψ0's whole grid into `out` ([`fused_planes_into`]).
pub fn fused_into<const D: usize>(
    psi0: &Grid<D>,
    v_data: &[f32],
    v_grid: &Grid<D>,
    w: &Grid<D>,
    mode: Refinement,
    out: &mut Grid<D>,
) -> Result<(), DefoError> {
    let ny = if D > 1 { psi0.dims()[1] } else { 1 };
    let planes = psi0.num_nodes() / (psi0.dims()[0] * ny);
    fused_planes_into(psi0, v_data, v_grid, w, mode, out, 0..planes)
}

/// The fused pass for the (x, y)-planes `planes` of `out` only (the other nodes are left as
/// they are): v (D components, world units) holds `v_data` on `v_grid`'s nodes (a grid over
/// ψ0's box; v_grid's own data is not read), w is read as `mode` says ([`Refinement`]), ψ0
/// extrapolated outside its box with slope ±1 and v constant outside its box.
pub fn fused_planes_into<const D: usize>(
    psi0: &Grid<D>,
    v_data: &[f32],
    v_grid: &Grid<D>,
    w: &Grid<D>,
    mode: Refinement,
    out: &mut Grid<D>,
    planes: std::ops::Range<usize>,
) -> Result<(), DefoError> {
    check_scalar(psi0, "psi0")?;
    check_deformation(v_grid, "v_fin")?;
    check_same_box(psi0, v_grid, "psi0 and v_fin")?;
    if v_data.len() != v_grid.num_nodes() * D {
        return Err(DefoError::Mismatch(format!(
            "v_fin holds {} values for {} nodes of {D} components",
            v_data.len(),
            v_grid.num_nodes()
        )));
    }
    check_deformation(w, "refinement field")?;
    check_same_box(psi0, w, "psi0 and refinement field")?;
    check_scalar(out, "output")?;
    check_same_grid(psi0, out, "psi0 and the output")?;
    let st = Stencil::of(psi0);
    let dims = st.dims();
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi0.spacing()[a] as f32);
    let pass = RowPass {
        st,
        data: psi0.data(),
        vst: Stencil::of(v_grid),
        v: v_data,
        ratio: coarse_ratio(dims, v_grid.dims()),
        inv_h,
    };
    let nx = dims[0];
    let ny = if D > 1 { dims[1] } else { 1 };
    let fast = kernels::avx2_fma();
    match mode {
        Refinement::Constant => {
            let o = &mut out.data_mut()[planes.start * nx * ny..planes.end * nx * ny];
            // w_j of each region in index units, and the region of every node along each axis
            let wq: Vec<f32> = w
                .data()
                .chunks_exact(D)
                .flat_map(|wj| (0..D).map(move |a| wj[a] * inv_h[a]))
                .collect();
            let ws = Stencil::of(w).strides();
            let nearest = regions(dims, w.dims());
            o.par_chunks_mut(nx).enumerate().for_each_init(
                || (RowScratch::new(nx * D), vec![0f32; nx * D]),
                |(s, wd), (row, o)| {
                    let idx = st.unlinear(planes.start * nx * ny + row * nx);
                    let j_row: usize = (1..D).map(|a| nearest[a][idx[a]] * ws[a]).sum();
                    kernels::maybe_avx2(
                        fast,
                        #[inline(always)]
                        || {
                            for (i, &k) in nearest[0].iter().enumerate() {
                                let j = (j_row + k * ws[0]) * D;
                                for a in 0..D {
                                    wd[a * nx + i] = wq[j + a];
                                }
                            }
                            pass.row(&idx, wd, s, o);
                        },
                    );
                },
            );
        }
        Refinement::Smooth => {
            // w resampled as the two-pass advection reads v_fin, in index units
            let mut up = Resampler::new(w.dims(), dims, D);
            let row = |s: &mut RowScratch, idx: &[usize; D], wd: &[f32], o: &mut [f32]| {
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || pass.row(idx, wd, s, o),
                )
            };
            let init = || RowScratch::new(nx * D);
            let o = out.data_mut();
            for_each_resampled_row(dims, w.data(), &mut up, &inv_h, o, planes, init, row);
        }
    }
    Ok(())
}

/// For a refinement field `w` (D components per node of a grid with `w_dims` nodes over ψ0's
/// box, read as `mode` says) and v_fin `v` on `v_grid`'s nodes: the fused ψ into `psi_out`
/// (what [`fused_into`] gives, up to the rounding of fused multiply-adds), the tanh loss against
/// `target`, and dL/dw into `grad_w` (w's layout). The gradient is exact for the discrete form:
/// ∂ψ/∂w = −(I − ∂v/∂y)ᵀ ∇ψ0(z) at y = x − w, z = y − v(y), with ∂v/∂y the Jacobian of v's
/// multilinear interpolant (zero across v's box where v is held constant).
#[allow(clippy::too_many_arguments)]
pub fn fused_loss_and_grad<const D: usize>(
    psi0: &Grid<D>,
    v: &[f32],
    v_grid: &Grid<D>,
    w: &[f32],
    w_dims: [usize; D],
    target: &[f32],
    width: f32,
    psi_out: &mut [f32],
    grad_w: &mut [f32],
    mode: Refinement,
) -> f64 {
    let st = Stencil::of(psi0);
    let vst = Stencil::of(v_grid);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi0.spacing()[a] as f32);
    let ratio = coarse_ratio(st.dims(), v_grid.dims());
    // ∂v_a/∂y_b in world units per world unit: the coarse-index derivative times ratio_b·inv_h_b
    let dscale: [f32; D] = std::array::from_fn(|b| ratio[b] * inv_h[b]);
    let data = psi0.data();
    let at = |idx: &[usize; D], wx: &[f32; D]| {
        // y = x − w (ψ0's index units), v(y) and its Jacobian, z = y − v(y)
        let y: [f32; D] = std::array::from_fn(|a| idx[a] as f32 - wx[a] * inv_h[a]);
        let c: [f32; D] = std::array::from_fn(|a| y[a] * ratio[a]);
        let (vy, jac) = vst.sample_vec_jac(v, &c);
        let z: [f32; D] = std::array::from_fn(|a| y[a] - vy[a] * inv_h[a]);
        let (psi, gp) = st.sample_sdf_grad(data, &z);
        // ∂ψ/∂w_b = −gp_b + Σ_a gp_a ∂v_a/∂y_b
        let dpsi: [f32; D] = std::array::from_fn(|b| {
            let mut s = -gp[b];
            for a in 0..D {
                s += gp[a] * jac[a][b] * dscale[b];
            }
            s
        });
        (psi, dpsi)
    };
    let dims = st.dims();
    refinement_loss(dims, w, w_dims, target, width, psi_out, grad_w, mode, at)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(n: usize, c: [f64; 2], r: f64) -> Grid<2> {
        Grid::from_fn([n, n], [0.0; 2], [1.0 / (n - 1) as f64; 2], |p| {
            (((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() - r) as f32
        })
        .unwrap()
    }

    fn field<const D: usize>(dims: [usize; D], f: impl Fn([f64; D]) -> [f64; D] + Sync) -> Grid<D> {
        let h: [f64; D] = std::array::from_fn(|a| 1.0 / (dims[a] - 1) as f64);
        Grid::from_fn_comps(dims, [0.0; D], h, D, |p, o| {
            let v = f(p);
            for a in 0..D {
                o[a] = v[a] as f32;
            }
        })
        .unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// A 4D "moving sphere" SDF on [0, 1]^4 with `n` nodes per axis.
    fn sphere4(n: usize) -> Grid<4> {
        let h = 1.0 / (n - 1) as f64;
        Grid::from_fn([n; 4], [0.0; 4], [h; 4], |p| {
            let c = [0.45 + 0.1 * p[3], 0.5, 0.5];
            let d: f64 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
            (d.sqrt() - 0.25) as f32
        })
        .unwrap()
    }

    fn smooth_v4(n: usize) -> Grid<4> {
        field([n; 4], |p| {
            std::array::from_fn(|a| 0.04 * (3.0 * p[(a + 1) % 4] + a as f64).sin())
        })
    }

    #[test]
    fn the_vector_jacobian_is_the_interpolant_s_derivative() {
        // value as sample_vec, Jacobian against central differences inside cells, zero across
        // the box where v is held constant
        let v = smooth_v4(5);
        let st = Stencil::of(&v);
        for (k, q) in [
            [0.3f32, 1.6, 2.2, 3.7],
            [2.9, 0.1, 3.4, 1.45],
            [1.5, 2.5, 0.5, 3.5],
        ]
        .iter()
        .enumerate()
        {
            let (val, jac) = st.sample_vec_jac(v.data(), q);
            assert!(
                max_diff(&val, &st.sample_vec(v.data(), q)) < 1e-6,
                "point {k}"
            );
            for b in 0..4 {
                let (mut lo, mut hi) = (*q, *q);
                lo[b] -= 1e-2;
                hi[b] += 1e-2;
                let (vl, vh) = (st.sample_vec(v.data(), &lo), st.sample_vec(v.data(), &hi));
                for a in 0..4 {
                    let fd = (vh[a] - vl[a]) / 2e-2;
                    assert!(
                        (jac[a][b] - fd).abs() < 1e-4,
                        "point {k} ∂v_{a}/∂q_{b}: {} vs {fd}",
                        jac[a][b]
                    );
                }
            }
            assert!(jac.iter().flatten().any(|&x| x.abs() > 1e-3));
        }
        let (_, jac) = st.sample_vec_jac(v.data(), &[-0.5, 1.5, 5.2, 2.5]);
        // v_a varies along axis a + 1 only: v_0 along y, which is inside
        assert!(jac.iter().all(|r| r[0] == 0.0 && r[2] == 0.0) && jac[0][1] != 0.0);
    }

    #[test]
    fn without_refinement_it_is_the_advection_by_v_fin() {
        // w = 0: ψ0(x − v(x)), which the two-pass form's advection computes on the nodes
        let psi0 = sphere4(13);
        let v = smooth_v4(6);
        let w = field([4; 4], |_| [0.0; 4]);
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = psi0.zeros_like(1);
            fused_into(&psi0, v.data(), &v, &w, mode, &mut out).unwrap();
            let adv = advect_sdf(&psi0, &v, 1.0);
            let d = max_diff(out.data(), adv.data());
            assert!(d < 2e-6, "{mode:?}: {d}");
            // and v moved the surface: the comparison is not between two copies of ψ0
            assert!(max_diff(out.data(), psi0.data()) > 0.02);
        }
    }

    #[test]
    fn without_v_fin_it_is_the_refinement_of_psi0() {
        let psi0 = sphere4(13);
        let v = field([6; 4], |_| [0.0; 4]);
        let w = field([4; 4], |p| {
            std::array::from_fn(|a| 0.05 * (4.0 * p[(a + 2) % 4] - 1.0 + a as f64).cos())
        });
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = psi0.zeros_like(1);
            fused_into(&psi0, v.data(), &v, &w, mode, &mut out).unwrap();
            let refined = refine_with(&psi0, &w, mode).unwrap();
            let d = max_diff(out.data(), refined.data());
            assert!(d < 2e-6, "{mode:?}: {d}");
            assert!(max_diff(out.data(), psi0.data()) > 0.02);
        }
    }

    #[test]
    fn constant_displacements_translate_a_disc() {
        // v = (0.1, −0.05), w = (0.03, 0.02): the disc's centre moves by their sum
        let n = 81;
        let psi0 = disc(n, [0.4, 0.55], 0.2);
        let v = field([9, 9], |_| [0.1, -0.05]);
        let w = field([5, 5], |_| [0.03, 0.02]);
        let truth = disc(n, [0.53, 0.52], 0.2);
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = psi0.zeros_like(1);
            fused_into(&psi0, v.data(), &v, &w, mode, &mut out).unwrap();
            // away from the box's sides (where ψ0 is extrapolated) and the disc's centre (where
            // the SDF's kink is smoothed by the interpolation)
            let h = 1.0 / (n - 1) as f64;
            let mut worst = 0f32;
            for iy in 15..n - 15 {
                for ix in 15..n - 15 {
                    let (x, y) = (ix as f64 * h, iy as f64 * h);
                    if ((x - 0.53).powi(2) + (y - 0.52).powi(2)).sqrt() < 0.05 {
                        continue;
                    }
                    let k = iy * n + ix;
                    worst = worst.max((out.data()[k] - truth.data()[k]).abs());
                }
            }
            assert!(worst < 2e-3, "{mode:?}: {worst}");
        }
    }

    /// dL/dw of `fused_loss_and_grad` against central differences of its own loss, at w
    /// entries `ks`; and the loss is what `fused_into` generates.
    fn check_gradient<const D: usize>(
        psi0: &Grid<D>,
        v: &Grid<D>,
        w: &Grid<D>,
        target: &Grid<D>,
        width: f32,
        ks: &[usize],
    ) {
        let (wd, nw) = (w.dims(), w.num_nodes());
        for mode in [Refinement::Constant, Refinement::Smooth] {
            let mut out = vec![0.0; psi0.num_nodes()];
            let mut g = vec![0.0; nw * D];
            let (t, vd) = (target.data(), v.data());
            let l0 =
                fused_loss_and_grad(psi0, vd, v, w.data(), wd, t, width, &mut out, &mut g, mode);
            assert!(l0 > 0.0);
            let mut gen = psi0.zeros_like(1);
            fused_into(psi0, v.data(), v, w, mode, &mut gen).unwrap();
            let d = max_diff(&out, gen.data());
            assert!(d < 2e-5, "{mode:?}: the loss's ψ is {d} from generation's");
            let mut scratch = vec![0.0; nw * D];
            for &k in ks {
                // small: a step across a kink of ψ0's interpolant (a cell face where the SDF's
                // slope changes sign) is not what the gradient at w says
                let eps = 2e-4;
                let mut at = |x: f32| {
                    let mut ww = w.data().to_vec();
                    ww[k] = x;
                    let (o, s) = (&mut out, &mut scratch);
                    fused_loss_and_grad(psi0, vd, v, &ww, wd, t, width, o, s, mode)
                };
                let wk = w.data()[k];
                let fd = (at(wk + eps) - at(wk - eps)) / (2.0 * eps as f64);
                assert!(
                    (g[k] as f64 - fd).abs() <= 0.05 * fd.abs().max(1e-2),
                    "{mode:?} w[{k}]: analytic {} vs finite differences {fd}",
                    g[k]
                );
            }
        }
    }

    #[test]
    fn refinement_gradient_matches_finite_differences_in_2d() {
        // v_fin a growth about the disc's centre (Jacobian 0.3 on the diagonal): a gradient
        // without the (I − ∂v/∂y) factor is off by that much
        let psi0 = disc(41, [0.45, 0.5], 0.2);
        let v = field([11, 11], |p| {
            [0.3 * (p[0] - 0.45), 0.3 * (p[1] - 0.5) + 0.02]
        });
        let w = field([5, 5], |p| [0.0123 + 0.0171 * p[1], 0.0147 - 0.0093 * p[0]]);
        let target = disc(41, [0.5, 0.48], 0.23);
        check_gradient(&psi0, &v, &w, &target, 0.05, &[24, 25, 14, 27, 33]);
    }

    #[test]
    fn refinement_gradient_matches_finite_differences_in_4d() {
        let psi0 = sphere4(11);
        let v = smooth_v4(5);
        let w = field([3; 4], |p| {
            std::array::from_fn(|a| 0.02 * (2.0 * p[(a + 1) % 4] + a as f64).sin())
        });
        let target = Grid::from_fn([11; 4], [0.0; 4], [0.1; 4], |p| {
            let c = [0.5 + 0.05 * p[3], 0.48, 0.52];
            let d: f64 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
            (d.sqrt() - 0.27) as f32
        })
        .unwrap();
        check_gradient(
            &psi0,
            &v,
            &w,
            &target,
            0.1,
            &[40 * 4, 40 * 4 + 3, 13 * 4 + 1, 67 * 4 + 2],
        );
    }

    #[test]
    fn the_jacobian_term_matters_in_the_gradient_check() {
        // the 2D case's gradient with v_fin's Jacobian dropped (∂ψ/∂w = −∇ψ0(z), summed over
        // one region by hand) disagrees with the loss's finite differences, so the check above
        // can fail
        let psi0 = disc(41, [0.45, 0.5], 0.2);
        let v = field([11, 11], |p| {
            [0.3 * (p[0] - 0.45), 0.3 * (p[1] - 0.5) + 0.02]
        });
        let w = field([5, 5], |p| [0.0123 + 0.0171 * p[1], 0.0147 - 0.0093 * p[0]]);
        let target = disc(41, [0.5, 0.48], 0.23);
        let (wd, nw, t) = (w.dims(), w.num_nodes(), target.data());
        let mode = Refinement::Constant;
        let (k, eps) = (2 * 12, 1e-3f32);
        let mut out = vec![0.0; psi0.num_nodes()];
        let mut g = vec![0.0; nw * 2];
        let mut at = |x: f32| {
            let mut ww = w.data().to_vec();
            ww[k] = x;
            fused_loss_and_grad(
                &psi0,
                v.data(),
                &v,
                &ww,
                wd,
                t,
                0.05,
                &mut out,
                &mut g,
                mode,
            )
        };
        let wk = w.data()[k];
        let fd = (at(wk + eps) - at(wk - eps)) / (2.0 * eps as f64);
        let (st, vst) = (Stencil::of(&psi0), Stencil::of(&v));
        let nearest = regions(psi0.dims(), wd);
        let (inv_h, ratio) = (40.0f32, 10.0 / 40.0);
        let mut no_jac = 0.0f64;
        for iy in 0..41 {
            for ix in 0..41 {
                let j = nearest[0][ix] + 5 * nearest[1][iy];
                let wj = &w.data()[j * 2..j * 2 + 2];
                let y = [ix as f32 - wj[0] * inv_h, iy as f32 - wj[1] * inv_h];
                let (vy, _) = vst.sample_vec_jac(v.data(), &[y[0] * ratio, y[1] * ratio]);
                let z = [y[0] - vy[0] * inv_h, y[1] - vy[1] * inv_h];
                let (psi, gp) = st.sample_sdf_grad(psi0.data(), &z);
                let (_, r) = tanh_loss(psi, t[iy * 41 + ix], 0.05);
                if j == k / 2 {
                    no_jac -= (r * gp[0]) as f64;
                }
            }
        }
        assert!(fd.abs() > 1e-2, "{fd}");
        assert!(
            (no_jac - fd).abs() > 0.1 * fd.abs(),
            "without {no_jac}, differences {fd}"
        );
    }
}
