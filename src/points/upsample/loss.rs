//! Paper B's losses on one patch over frames t − 1, t, t + 1 (Eq. 1–6), with their gradients
//! with respect to the generated points, in plain Rust: the EMD matching φ is found once per
//! patch at frame t outside the autograd graph and held fixed (as for the gradient of any
//! assignment-based loss), so the network's backward pass only needs dL/dỹ.
//!
//! - L_S (Eq. 1) = (1/ñ) Σ |ỹ_i^t − φ(ỹ_i^t)|², the mean squared matched distance at frame t.
//! - L_EV, L_EA (Eq. 4, 5): the generated velocity / acceleration against those of the matched
//!   ground-truth particles (targets are index-aligned over the three frames, so
//!   φ(ỹ_i^{t±1}) = y_{φ(i)}^{t±1}), means over the ñ points.
//! - L_M (Eq. 6) on frame t's groups of r points.
//! - L_2V, L_2A (Eq. 2, 3) and L_N = (ñ − n)² are reported, not trained (`run` reports L_N
//!   relative to n_max², the scale of Table 1's values).
//!
//! Unequal sizes: with ñ ≤ n, φ maps the outputs to distinct targets (the best-matched subset);
//! with ñ > n the targets are replicated ⌈ñ/n⌉ times, so every target takes at most that many
//! outputs and none is left out.
//!
//! [`Matching::Approx`] is the soft "approxmatch" of Fan et al. 2017 that the original code used:
//! a transport plan M annealed over rounds; each output is pulled to its soft target
//! Σ_k M_ik y_k / Σ_k M_ik with weight Σ_k M_ik (the same gradient as Σ_k M_ik |ỹ_i − y_k|²).

use crate::points::emd::{emd_assignment_auction, emd_assignment_bisect, emd_assignment_exact};

/// The EMD matching used by the losses.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Matching {
    /// A bijection by recursive bisection with exact leaves and swap polishing (exact up to
    /// its leaf size; `emd_assignment_bisect`).
    Bisect,
    /// A bijection: the exact Hungarian method up to `EXACT_MAX` (128) points, the auction
    /// algorithm above (slow when many outputs coincide, as an untrained network's do).
    Auction,
    /// Exact up to `EVAL_EXACT_MAX` (1500) points, bisection above: what `eval` reports.
    Eval,
    /// Fan et al.'s soft approxmatch (dense, O(ñ·n) per round).
    Approx,
}

/// Final ε of the auction relative to (squared diameter)/n: the matched cost is within 1% of the
/// patch's squared diameter over n of the optimum, ample for a training signal, and an order of
/// magnitude fewer bidding rounds than eval-metrics' 1e-3 when the untrained network's r copies
/// of a point sit on top of each other.
pub const AUCTION_EPS: f64 = 1e-2;

/// Up to this many points the assignment is solved exactly.
pub const EXACT_MAX: usize = 128;

/// Up to this many points `eval`'s assignment is exact.
pub const EVAL_EXACT_MAX: usize = 1500;

/// Weights and switches of L = L_S + γ L_EV + μ L_EA + ν L_M.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossWeights {
    pub gamma: f32,
    pub mu: f32,
    pub nu: f32,
    /// Train the temporal terms (the previous-work variant does not).
    pub temporal: bool,
    pub mingling: bool,
    pub matching: Matching,
}

impl LossWeights {
    /// For reporting Table 1 (no gradients taken): the exact EMD of `eval`, no weights.
    pub fn evaluation() -> Self {
        LossWeights {
            gamma: 0.0,
            mu: 0.0,
            nu: 0.0,
            temporal: false,
            mingling: false,
            matching: Matching::Eval,
        }
    }
}

/// Table 1's terms for one patch (or averaged over patches).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossTerms {
    pub l_s: f64,
    pub l_n: f64,
    pub l_m: f64,
    pub l_2v: f64,
    pub l_2a: f64,
    pub l_ev: f64,
    pub l_ea: f64,
    /// The trained total.
    pub total: f64,
}

impl LossTerms {
    pub fn add(&mut self, o: &LossTerms) {
        self.l_s += o.l_s;
        self.l_n += o.l_n;
        self.l_m += o.l_m;
        self.l_2v += o.l_2v;
        self.l_2a += o.l_2a;
        self.l_ev += o.l_ev;
        self.l_ea += o.l_ea;
        self.total += o.total;
    }

    pub fn scale(&mut self, s: f64) {
        for v in [
            &mut self.l_s,
            &mut self.l_n,
            &mut self.l_m,
            &mut self.l_2v,
            &mut self.l_2a,
            &mut self.l_ev,
            &mut self.l_ea,
            &mut self.total,
        ] {
            *v *= s;
        }
    }

    pub fn mean(items: &[LossTerms]) -> LossTerms {
        let mut m = LossTerms::default();
        for t in items {
            m.add(t);
        }
        if !items.is_empty() {
            m.scale(1.0 / items.len() as f64);
        }
        m
    }
}

/// The matched targets of every output at the three frames and each output's weight.
struct Matched<const D: usize> {
    target: [Vec<[f32; D]>; 3],
    mass: Vec<f32>,
    /// Added to L_S: Σ_i Σ_k M_ik |y_k − s_i|² / Σ M for the soft matching (0 for a bijection).
    spread: f64,
}

fn sq<const D: usize>(a: [f32; D]) -> f64 {
    a.iter().map(|&v| (v as f64) * (v as f64)).sum()
}

fn sub<const D: usize>(a: [f32; D], b: [f32; D]) -> [f32; D] {
    std::array::from_fn(|k| a[k] - b[k])
}

/// φ (indices into `tgt`) for `gen` at one frame (a bijective `how`).
pub fn assignment<const D: usize>(gen: &[[f32; D]], tgt: &[[f32; D]], how: Matching) -> Vec<usize> {
    let n = tgt.len();
    if n == 0 {
        return vec![];
    }
    let copies = gen.len().div_ceil(n).max(1);
    let rep: Vec<[f32; D]> = if copies > 1 {
        tgt.iter().cycle().take(copies * n).copied().collect()
    } else {
        tgt.to_vec()
    };
    let phi = match how {
        _ if rep.len() <= EXACT_MAX => emd_assignment_exact(gen, &rep),
        Matching::Eval if rep.len() <= EVAL_EXACT_MAX => emd_assignment_exact(gen, &rep),
        Matching::Auction => emd_assignment_auction(gen, &rep, AUCTION_EPS),
        _ => emd_assignment_bisect(gen, &rep),
    };
    phi.into_iter().map(|j| j % n).collect()
}

fn hard<const D: usize>(gen: &[[f32; D]], tgt: [&[[f32; D]]; 3], how: Matching) -> Matched<D> {
    let phi = assignment(gen, tgt[1], how);
    Matched {
        target: std::array::from_fn(|f| phi.iter().map(|&j| tgt[f][j]).collect()),
        mass: vec![1.0; gen.len()],
        spread: 0.0,
    }
}

/// Fan et al.'s approxmatch: annealed soft transport between `gen` and `tgt[1]`.
fn approx<const D: usize>(gen: &[[f32; D]], tgt: [&[[f32; D]]; 3]) -> Matched<D> {
    let (n, m) = (gen.len(), tgt[1].len());
    let big = n.max(m) as f32;
    let mut remain_l = vec![big / n as f32; n];
    let mut remain_r = vec![big / m as f32; m];
    let d: Vec<f32> = gen
        .iter()
        .flat_map(|g| tgt[1].iter().map(move |y| sq(sub(*g, *y)) as f32))
        .collect();
    let mut plan = vec![0f32; n * m];
    let mut w = vec![0f32; n * m];
    for j in (-2..=8).rev() {
        let level = if j == -2 { 0.0 } else { -(4f32.powi(j)) };
        for i in 0..n {
            let row = &mut w[i * m..(i + 1) * m];
            let mut s = 0.0;
            for k in 0..m {
                row[k] = (level * d[i * m + k]).exp() * remain_r[k];
                s += row[k];
            }
            let ratio = remain_l[i] / (s + 1e-9);
            row.iter_mut().for_each(|v| *v *= ratio);
        }
        let mut col = vec![0f32; m];
        for i in 0..n {
            for k in 0..m {
                col[k] += w[i * m + k];
            }
        }
        let ratio_r: Vec<f32> = (0..m)
            .map(|k| (remain_r[k] / (col[k] + 1e-9)).min(1.0))
            .collect();
        col.fill(0.0);
        for i in 0..n {
            let mut s = 0.0;
            for k in 0..m {
                let v = w[i * m + k] * ratio_r[k];
                plan[i * m + k] += v;
                col[k] += v;
                s += v;
            }
            remain_l[i] = (remain_l[i] - s).max(0.0);
        }
        for k in 0..m {
            remain_r[k] = (remain_r[k] - col[k]).max(0.0);
        }
    }
    let mass: Vec<f32> = (0..n)
        .map(|i| plan[i * m..(i + 1) * m].iter().sum())
        .collect();
    let target: [Vec<[f32; D]>; 3] = std::array::from_fn(|f| {
        (0..n)
            .map(|i| {
                let mut s = [0f32; D];
                for k in 0..m {
                    for a in 0..D {
                        s[a] += plan[i * m + k] * tgt[f][k][a];
                    }
                }
                s.map(|v| v / mass[i].max(1e-12))
            })
            .collect()
    });
    let total: f64 = mass.iter().map(|&v| v as f64).sum();
    let mut spread = 0.0;
    for i in 0..n {
        for k in 0..m {
            spread += plan[i * m + k] as f64 * sq(sub(tgt[1][k], target[1][i]));
        }
    }
    // normalise the mass to mean 1 per output, so that L_S stays a mean over the ñ points
    let norm = n as f64 / total.max(1e-12);
    Matched {
        target,
        mass: mass.iter().map(|&v| (v as f64 * norm) as f32).collect(),
        spread: spread / total.max(1e-12),
    }
}

/// L_M (Eq. 6) over groups of `r` consecutive points; `scale`·dL_M/dỹ is added to `grad`.
fn mingling<const D: usize>(p: &[[f32; D]], r: usize, scale: f32, grad: &mut [[f32; D]]) -> f64 {
    let g_count = p.len().div_ceil(r.max(1));
    if g_count == 0 {
        return 0.0;
    }
    let mut total = 0.0;
    for (g, gg) in p.chunks(r).zip(grad.chunks_mut(r)) {
        let c: [f32; D] =
            std::array::from_fn(|a| g.iter().map(|x| x[a]).sum::<f32>() / g.len() as f32);
        let mut u = Vec::with_capacity(g.len());
        let mut s = 0.0f64;
        for x in g {
            let dlt = sub(*x, c);
            let len = sq(dlt).sqrt();
            s += len;
            let inv = if len > 1e-12 { 1.0 / len as f32 } else { 0.0 };
            u.push(dlt.map(|v| v * inv));
        }
        let s = s.max(1e-6);
        total += g.len() as f64 / s;
        // d(|ψ|/S)/dx_h = −|ψ|/S² (u_h − ū), for the mean over groups
        let ubar: [f32; D] =
            std::array::from_fn(|a| u.iter().map(|v| v[a]).sum::<f32>() / g.len() as f32);
        let coef = -(g.len() as f64 / (s * s)) as f32 * scale / g_count as f32;
        for (o, uh) in gg.iter_mut().zip(&u) {
            for a in 0..D {
                o[a] += coef * (uh[a] - ubar[a]);
            }
        }
    }
    total / g_count as f64
}

/// The loss terms of one patch: `gen[f]` the ñ generated points and `tgt[f]` the n target
/// points at frames t − 1, t, t + 1; with `grad`, dL/dỹ is added to `grad[f]`.
pub fn patch_loss<const D: usize>(
    gen: [&[[f32; D]]; 3],
    tgt: [&[[f32; D]]; 3],
    r: usize,
    w: &LossWeights,
    grad: Option<[&mut [[f32; D]]; 3]>,
) -> LossTerms {
    let nt = gen[1].len();
    let n = tgt[1].len();
    let mut t = LossTerms {
        l_n: (nt as f64 - n as f64).powi(2),
        ..Default::default()
    };
    if nt == 0 || n == 0 {
        return t;
    }
    let mt = match w.matching {
        Matching::Approx => approx(gen[1], tgt),
        how => hard(gen[1], tgt, how),
    };
    let inv = 1.0 / nt as f64;
    let mut gs: [Vec<[f32; D]>; 3] = std::array::from_fn(|_| vec![[0f32; D]; nt]);
    let (wv, wa) = if w.temporal {
        (w.gamma, w.mu)
    } else {
        (0.0, 0.0)
    };
    let c = (2.0 * inv) as f32;
    for i in 0..nt {
        let y: [[f32; D]; 3] = std::array::from_fn(|f| mt.target[f][i]);
        let m = mt.mass[i];
        let e_s = sub(gen[1][i], y[1]);
        t.l_s += m as f64 * sq(e_s);
        let gv = sub(gen[2][i], gen[1][i]);
        let ga: [f32; D] =
            std::array::from_fn(|a| gen[2][i][a] - 2.0 * gen[1][i][a] + gen[0][i][a]);
        let yv = sub(y[2], y[1]);
        let ya: [f32; D] = std::array::from_fn(|a| y[2][a] - 2.0 * y[1][a] + y[0][a]);
        let e_v = sub(gv, yv);
        let e_a = sub(ga, ya);
        t.l_2v += sq(gv);
        t.l_2a += sq(ga);
        t.l_ev += m as f64 * sq(e_v);
        t.l_ea += m as f64 * sq(e_a);
        for a in 0..D {
            let s = c * m * e_s[a];
            let v = c * m * wv * e_v[a];
            let ac = c * m * wa * e_a[a];
            gs[1][i][a] += s - v - 2.0 * ac;
            gs[2][i][a] += v + ac;
            gs[0][i][a] += ac;
        }
    }
    t.l_s = t.l_s * inv + mt.spread;
    t.l_2v *= inv;
    t.l_2a *= inv;
    t.l_ev *= inv;
    t.l_ea *= inv;
    let nu = if w.mingling { w.nu } else { 0.0 };
    t.l_m = mingling(gen[1], r, nu, &mut gs[1]);
    t.total = t.l_s + wv as f64 * t.l_ev + wa as f64 * t.l_ea + nu as f64 * t.l_m;
    if let Some(out) = grad {
        for (o, g) in out.into_iter().zip(&gs) {
            for (o, g) in o.iter_mut().zip(g) {
                for a in 0..D {
                    o[a] += g[a];
                }
            }
        }
    }
    t
}
