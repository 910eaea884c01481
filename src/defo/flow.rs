//! Variational optical flow between two SDFs (in the spirit of Thuerey 2017, "Interpolations of
//! Smoke and Liquid Simulations"): a dense deformation u with A(x − u(x)) ≈ B(x).
//!
//! On tanh-compressed SDFs I = tanh(φ / (b·h)) (b cells of the level's spacing h, so that the
//! surface region dominates), each pyramid level minimises the linearised Horn–Schunck energy
//! for an increment du of the current u (index units):
//!
//!   E(du) = Σ_x (g·du − r)² + λ_s Σ_edges |ũ_x − ũ_y|² + λ_e Σ_x |ũ_x|²,   ũ = u + du,
//!
//! with r = I_A(x − u) − I_B and g the mean of both images' central-difference gradients. Its
//! normal equations (g gᵀ + λ_e + λ_s L) du = g r − (λ_s L + λ_e) u are solved by conjugate
//! gradients with a block-Jacobi preconditioner (Sherman–Morrison per node). Levels halve every
//! axis (t too) down to `min_size` nodes; the coarse u is resampled to the next level, A is
//! re-warped before every solve, and an increment is kept only while it lowers the data error.
//! With `walls`, u is limited after every solve so that x − u(x) stays inside the domain.

use super::{check_same_grid, check_scalar, par_nodes, DefoError, Resampler, Stencil};
use crate::grid::Grid;
use rayon::prelude::*;

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowParams {
    /// λ_s, the smoothness weight (index units).
    pub smoothness: f32,
    /// λ_e, the weight pulling u towards zero where the data says nothing.
    pub damping: f32,
    /// Width of the tanh compression in cells of each level.
    pub band: f32,
    /// Pyramid levels (None: down to `min_size`).
    pub levels: Option<usize>,
    /// Smallest axis length of the coarsest level.
    pub min_size: usize,
    /// Warps (re-linearisations) per level.
    pub warps: usize,
    /// Conjugate-gradient iterations per solve.
    pub cg_iters: usize,
    /// Relative residual at which CG stops.
    pub cg_tol: f64,
    /// Limit u so that every node's source x − u(x) stays inside the domain (every axis, t too):
    /// no surface is pulled in from outside the data.
    pub walls: bool,
}

impl Default for FlowParams {
    fn default() -> Self {
        FlowParams {
            smoothness: 0.2,
            damping: 1e-4,
            band: 2.0,
            levels: None,
            min_size: 8,
            warps: 5,
            cg_iters: 200,
            cg_tol: 1e-2,
            walls: true,
        }
    }
}

impl FlowParams {
    pub fn validate(&self) -> Result<(), DefoError> {
        let ok = self.smoothness >= 0.0
            && self.damping >= 0.0
            && self.smoothness + self.damping > 0.0
            && self.band > 0.0
            && self.min_size >= 2
            && self.warps >= 1
            && self.cg_iters >= 1
            && self.cg_tol > 0.0
            && self.levels != Some(0);
        match ok {
            true => Ok(()),
            false => Err(DefoError::Invalid(format!(
                "invalid flow settings {self:?}: need smoothness, damping ≥ 0 (not both 0), band > 0, min size ≥ 2, ≥ 1 warp, level and CG iteration"
            ))),
        }
    }
}

/// What one pyramid level did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LevelReport {
    pub dims: Vec<usize>,
    /// Accepted warps.
    pub warps: usize,
    pub cg_iterations: usize,
    /// ½ Σ (I_A(x − u) − I_B)² on this level before and after.
    pub error_before: f64,
    pub error_after: f64,
}

/// The pyramid from the finest level (first) to the coarsest.
pub fn pyramid<const D: usize>(
    finest: [usize; D],
    min_size: usize,
    levels: Option<usize>,
) -> Vec<[usize; D]> {
    let mut out = vec![finest];
    loop {
        if levels.is_some_and(|l| out.len() >= l) {
            break;
        }
        let cur = *out.last().unwrap();
        let next: [usize; D] = std::array::from_fn(|a| {
            if cur[a] <= 2 {
                cur[a]
            } else {
                cur[a].div_ceil(2)
            }
        });
        let smallest = next.iter().filter(|&&n| n > 1).min().copied().unwrap_or(1);
        if next == cur || smallest < min_size {
            break;
        }
        out.push(next);
    }
    out
}

/// The spacing of a grid with `dims` nodes over the box of `g`.
pub fn spacing_for<const D: usize>(g: &Grid<D>, dims: [usize; D]) -> [f64; D] {
    std::array::from_fn(|a| {
        if dims[a] > 1 {
            g.spacing()[a] * (g.dims()[a] - 1) as f64 / (dims[a] - 1) as f64
        } else {
            g.spacing()[a]
        }
    })
}

/// Node counts for a deformation grid with `n` nodes along the longest axis of `dims` and the
/// other axes scaled alike (at least 2 nodes where the SDF has more than one).
pub fn scaled_dims<const D: usize>(dims: [usize; D], n: usize) -> [usize; D] {
    let longest = *dims.iter().max().unwrap();
    if longest <= 1 {
        return dims;
    }
    std::array::from_fn(|a| {
        if dims[a] <= 1 {
            return 1;
        }
        let m = ((dims[a] - 1) as f64 * (n.max(2) - 1) as f64 / (longest - 1) as f64).round();
        (m as usize + 1).clamp(2, dims[a].max(2))
    })
}

/// One level's images and workspace.
struct Level<const D: usize> {
    st: Stencil<D>,
    h: [f32; D],
    width: f32,
    a: Vec<f32>,
    ib: Vec<f32>,
    gb: Vec<f32>,
}

impl<const D: usize> Level<D> {
    fn new(a: &Grid<D>, b: &Grid<D>, dims: [usize; D], band: f32) -> Self {
        let h64 = spacing_for(a, dims);
        let h: [f32; D] = std::array::from_fn(|k| h64[k] as f32);
        let st = Stencil::new(dims, h64);
        let n = st.num_nodes();
        let resample = |g: &Grid<D>| {
            let mut out = vec![0.0; n];
            Resampler::new(g.dims(), dims, 1).run(g.data(), &mut out);
            out
        };
        let width = band * h[0];
        let ib: Vec<f32> = resample(b).iter().map(|&v| (v / width).tanh()).collect();
        let mut gb = vec![0.0; n * D];
        gradient_index(&st, &ib, &mut gb);
        Level {
            st,
            h,
            width,
            a: resample(a),
            ib,
            gb,
        }
    }

    /// I_A(x − u(x)) into `iw`; returns the error ½ Σ (I_w − I_B)².
    fn warp(&self, u: &[f32], iw: &mut [f32]) -> f64 {
        let st = &self.st;
        let inv_h: [f32; D] = std::array::from_fn(|k| 1.0 / self.h[k]);
        par_nodes(st.dims(), 1, iw, |lin, idx, o| {
            let q: [f32; D] = std::array::from_fn(|k| idx[k] as f32 - u[lin * D + k] * inv_h[k]);
            o[0] = (st.sample_sdf(&self.a, &q) / self.width).tanh();
        });
        0.5 * crate::par::sum_f64(iw.par_iter().zip(self.ib.par_iter()), |(&x, &y)| {
            ((x - y) as f64).powi(2)
        })
    }
}

/// Central differences (one-sided at the boundary) in index units, D values per node.
fn gradient_index<const D: usize>(st: &Stencil<D>, f: &[f32], out: &mut [f32]) {
    let (dims, strides) = (st.dims(), st.strides());
    par_nodes(dims, D, out, |lin, idx, o| {
        for a in 0..D {
            let n = dims[a];
            if n == 1 {
                o[a] = 0.0;
                continue;
            }
            let lo = if idx[a] > 0 { lin - strides[a] } else { lin };
            let hi = if idx[a] + 1 < n {
                lin + strides[a]
            } else {
                lin
            };
            let span = (hi - lo) / strides[a];
            o[a] = (f[hi] - f[lo]) / span as f32;
        }
    });
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    crate::par::sum_f64(a.par_iter().zip(b.par_iter()), |(&p, &q)| {
        p as f64 * q as f64
    })
}

/// The normal-equation operator of one level: y = (g gᵀ + λ_e + λ_s L) x.
struct Operator<'a, const D: usize> {
    st: &'a Stencil<D>,
    g: &'a [f32],
    ls: f32,
    le: f32,
}

impl<const D: usize> Operator<'_, D> {
    fn laplacian_at(&self, x: &[f32], lin: usize, idx: &[usize; D], out: &mut [f32; D]) -> f32 {
        let (dims, strides) = (self.st.dims(), self.st.strides());
        let mut deg = 0.0;
        *out = [0.0; D];
        let xc = &x[lin * D..lin * D + D];
        for a in 0..D {
            for (ok, nb) in [
                (idx[a] > 0, lin.wrapping_sub(strides[a])),
                (idx[a] + 1 < dims[a], lin + strides[a]),
            ] {
                if ok {
                    deg += 1.0;
                    for k in 0..D {
                        out[k] += xc[k] - x[nb * D + k];
                    }
                }
            }
        }
        deg
    }

    fn apply(&self, x: &[f32], y: &mut [f32]) {
        par_nodes(self.st.dims(), D, y, |lin, idx, o| {
            let mut lap = [0f32; D];
            self.laplacian_at(x, lin, idx, &mut lap);
            let g = &self.g[lin * D..lin * D + D];
            let xc = &x[lin * D..lin * D + D];
            let gx: f32 = (0..D).map(|k| g[k] * xc[k]).sum();
            for k in 0..D {
                o[k] = g[k] * gx + self.le * xc[k] + self.ls * lap[k];
            }
        });
    }

    /// z = M⁻¹ r with M the per-node block (g gᵀ + (λ_e + λ_s·deg) I).
    fn precondition(&self, r: &[f32], z: &mut [f32]) {
        let dims = self.st.dims();
        par_nodes(dims, D, z, |lin, idx, o| {
            let deg = (0..D)
                .map(|a| (idx[a] > 0) as usize + (idx[a] + 1 < dims[a]) as usize)
                .sum::<usize>() as f32;
            let c = self.le + self.ls * deg;
            let g = &self.g[lin * D..lin * D + D];
            let rc = &r[lin * D..lin * D + D];
            let g2: f32 = g.iter().map(|v| v * v).sum();
            let gr: f32 = (0..D).map(|k| g[k] * rc[k]).sum();
            let s = gr / (c + g2);
            for k in 0..D {
                o[k] = (rc[k] - g[k] * s) / c;
            }
        });
    }
}

/// Preconditioned CG for `op x = b` from x = 0; returns the iterations used.
fn conjugate_gradient<const D: usize>(
    op: &Operator<D>,
    b: &[f32],
    x: &mut [f32],
    iters: usize,
    tol: f64,
) -> usize {
    let n = b.len();
    x.iter_mut().for_each(|v| *v = 0.0);
    let mut r = b.to_vec();
    let mut z = vec![0.0; n];
    op.precondition(&r, &mut z);
    let mut p = z.clone();
    let mut ap = vec![0.0; n];
    let mut rz = dot(&r, &z);
    let b_norm = dot(b, b).sqrt();
    if b_norm == 0.0 {
        return 0;
    }
    for it in 0..iters {
        op.apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if !(pap > 0.0) {
            return it;
        }
        let alpha = (rz / pap) as f32;
        x.par_iter_mut()
            .zip(r.par_iter_mut())
            .zip(p.par_iter().zip(ap.par_iter()))
            .for_each(|((xi, ri), (&pi, &api))| {
                *xi += alpha * pi;
                *ri -= alpha * api;
            });
        if dot(&r, &r).sqrt() <= tol * b_norm {
            return it + 1;
        }
        op.precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        p.par_iter_mut()
            .zip(z.par_iter())
            .for_each(|(pi, &zi)| *pi = zi + beta * *pi);
    }
    iters
}

/// The deformation u (on a grid of `defo_dims` nodes over A's box, world units) with
/// A(x − u(x)) ≈ B(x), and a report per level (finest first).
pub fn optical_flow<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    defo_dims: [usize; D],
    p: &FlowParams,
) -> Result<(Grid<D>, Vec<LevelReport>), DefoError> {
    p.validate()?;
    check_scalar(a, "source SDF")?;
    check_scalar(b, "target SDF")?;
    check_same_grid(a, b, "source and target SDFs")?;
    for k in 0..D {
        if defo_dims[k] == 0 || (defo_dims[k] == 1) != (a.dims()[k] == 1) {
            return Err(DefoError::Invalid(format!(
                "deformation grid {defo_dims:?} does not fit the SDF grid {:?}",
                a.dims()
            )));
        }
    }
    let levels = pyramid(defo_dims, p.min_size, p.levels);
    let mut u: Vec<f32> = Vec::new();
    let mut prev_dims: Option<[usize; D]> = None;
    let mut reports = Vec::new();
    for &dims in levels.iter().rev() {
        let lv = Level::new(a, b, dims, p.band);
        let n = lv.st.num_nodes();
        let mut cur = vec![0.0; n * D];
        if let Some(pd) = prev_dims {
            Resampler::new(pd, dims, D).run(&u, &mut cur);
        }
        let mut iw = vec![0.0; n];
        let mut err = lv.warp(&cur, &mut iw);
        let mut rep = LevelReport {
            dims: dims.to_vec(),
            warps: 0,
            cg_iterations: 0,
            error_before: err,
            error_after: err,
        };
        let mut g = vec![0.0; n * D];
        let mut rhs = vec![0.0; n * D];
        let mut du = vec![0.0; n * D];
        let mut trial = vec![0.0; n * D];
        let mut ut = vec![0.0; n * D];
        let mut iw_trial = vec![0.0; n];
        for _ in 0..p.warps {
            gradient_index(&lv.st, &iw, &mut g);
            g.par_iter_mut()
                .zip(lv.gb.par_iter())
                .for_each(|(x, &y)| *x = 0.5 * (*x + y));
            let op = Operator {
                st: &lv.st,
                g: &g,
                ls: p.smoothness,
                le: p.damping,
            };
            let h = lv.h;
            ut.par_chunks_mut(D)
                .zip(cur.par_chunks(D))
                .for_each(|(t, c)| {
                    for k in 0..D {
                        t[k] = c[k] / h[k];
                    }
                });
            let (iw_ref, ib, ut_ref) = (&iw, &lv.ib, &ut);
            par_nodes(dims, D, &mut rhs, |lin, idx, o| {
                let mut lap = [0f32; D];
                op.laplacian_at(ut_ref, lin, idx, &mut lap);
                let r = iw_ref[lin] - ib[lin];
                let gn = &op.g[lin * D..lin * D + D];
                for k in 0..D {
                    o[k] = gn[k] * r - op.ls * lap[k] - op.le * ut_ref[lin * D + k];
                }
            });
            rep.cg_iterations += conjugate_gradient(&op, &rhs, &mut du, p.cg_iters, p.cg_tol);
            trial
                .par_chunks_mut(D)
                .zip(cur.par_chunks(D).zip(du.par_chunks(D)))
                .for_each(|(t, (c, d))| {
                    for k in 0..D {
                        t[k] = c[k] + d[k] * h[k];
                    }
                });
            if p.walls {
                par_nodes(dims, D, &mut trial, |_, idx, t| {
                    for k in 0..D {
                        let n = dims[k];
                        let (lo, hi) = (
                            (idx[k] as f32 - (n - 1) as f32) * h[k],
                            idx[k] as f32 * h[k],
                        );
                        t[k] = t[k].clamp(lo, hi);
                    }
                });
            }
            let e = lv.warp(&trial, &mut iw_trial);
            if !(e < err * (1.0 - 1e-4)) {
                break;
            }
            err = e;
            std::mem::swap(&mut cur, &mut trial);
            std::mem::swap(&mut iw, &mut iw_trial);
            rep.warps += 1;
        }
        rep.error_after = err;
        reports.push(rep);
        u = cur;
        prev_dims = Some(dims);
    }
    reports.reverse();
    let h = spacing_for(a, defo_dims);
    let grid = Grid::from_vec(defo_dims, a.origin(), h, D, u).expect("deformation grid");
    Ok((grid, reports))
}
