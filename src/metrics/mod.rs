//! The numbers the papers report, as plain functions over clouds, grids and sequences, plus the
//! reports (table, JSON, CSV) the eval-metrics tool prints.

use crate::grid::Grid;
use crate::points::emd::{assignment_cost, emd_assignment_auction_bounded, emd_assignment_exact};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::Serialize;

/// Up to this many points the EMD is solved exactly (Hungarian, O(n³): 0.9 s for clouds that
/// differ a lot at 1,000 points, 5 s at 2,000); above, by auction.
pub const EXACT_EMD_MAX: usize = 1000;

/// The auction's work budget in person–object evaluations per point (of the smaller cloud),
/// after which [`point_metrics`] keeps the last finished ε-phase: similar clouds need a few
/// hundred per point, clouds that differ a lot (a line against a drop) price wars of hundreds
/// of thousands in the last phases. 12,000 per point bounds 10k points to under 2 s on two
/// cores (scripts/bench_emd.py), where a line against a uniform cloud stops at a certified
/// gap under 1%.
pub const AUCTION_WORK_PER_POINT: u64 = 12_000;

/// Point-cloud metrics of one pair (paper B, Eq. 1 and the usual Chamfer/Hausdorff).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PointMetrics {
    pub n_a: usize,
    pub n_b: usize,
    /// Mean squared distance under the optimal bijection (on the min(n_a, n_b) best-matched
    /// points when the sizes differ).
    pub emd: f64,
    /// A certified lower bound of the EMD: `emd` itself when exact; for the auction the dual
    /// bound of its prices, so the optimum lies in [emd_lower_bound, emd].
    pub emd_lower_bound: f64,
    /// "exact" or "auction(eps_rel=…)" with the ε it reached: the requested one, or a coarser
    /// one when clouds that differ a lot made its work budget run out first.
    pub emd_method: String,
    /// Points in the EMD matching.
    pub emd_matched: usize,
    /// mean_a min_b d + mean_b min_a d.
    pub chamfer: f64,
    /// The same with squared distances.
    pub chamfer_sq: f64,
    /// max(max_a min_b d, max_b min_a d).
    pub hausdorff: f64,
    /// (n_b − n_a)², paper B's L_N for a generated cloud A against its target B.
    pub l_n: f64,
}

/// Nearest distances (squared) from every point of `from` to the set `to`. The tree finds the
/// neighbour in f32; its distance is recomputed in f64, so that coordinates whose squares
/// overflow f32 (an outlier at 1e30) still give finite metrics.
pub fn nearest_sq<const D: usize>(from: &[[f32; D]], to: &[[f32; D]]) -> Vec<f64> {
    let tree: ImmutableKdTree<f32, D> =
        ImmutableKdTree::new_from_slice(to).expect("non-empty point set");
    from.par_iter()
        .map(|q| {
            let nn = tree
                .query(q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            let p = &to[nn.item as usize];
            (0..D).map(|a| (q[a] as f64 - p[a] as f64).powi(2)).sum()
        })
        .collect()
}

/// All point metrics of A against B. `eps_rel` is the auction's accuracy for large clouds.
pub fn point_metrics<const D: usize>(a: &[[f32; D]], b: &[[f32; D]], eps_rel: f64) -> PointMetrics {
    assert!(
        !a.is_empty() && !b.is_empty(),
        "point metrics need non-empty clouds"
    );
    let (ab, ba) = (nearest_sq(a, b), nearest_sq(b, a));
    let mean =
        |v: &[f64], f: &dyn Fn(f64) -> f64| v.iter().map(|&x| f(x)).sum::<f64>() / v.len() as f64;
    let chamfer = mean(&ab, &f64::sqrt) + mean(&ba, &f64::sqrt);
    let chamfer_sq = mean(&ab, &|x| x) + mean(&ba, &|x| x);
    let hausdorff = ab.iter().chain(&ba).cloned().fold(0.0f64, f64::max).sqrt();
    let (small, large) = if a.len() <= b.len() { (a, b) } else { (b, a) };
    let budget = AUCTION_WORK_PER_POINT.saturating_mul(small.len() as u64);
    let mut lower = f64::NAN;
    let (phi, method) = if large.len() <= EXACT_EMD_MAX {
        (emd_assignment_exact(small, large), "exact".to_string())
    } else {
        let au = emd_assignment_auction_bounded(small, large, eps_rel, budget);
        lower = au.lower_bound.max(0.0) / small.len() as f64;
        (au.phi, format!("auction(eps_rel={:.1e})", au.eps_rel))
    };
    let emd = assignment_cost(small, large, &phi);
    PointMetrics {
        n_a: a.len(),
        n_b: b.len(),
        emd,
        emd_lower_bound: if lower.is_nan() { emd } else { lower.min(emd) },
        emd_method: method,
        emd_matched: small.len(),
        chamfer,
        chamfer_sq,
        hausdorff,
        l_n: (b.len() as f64 - a.len() as f64).powi(2),
    }
}

/// SDF comparison of a generated ψ against a reference φ on the same grid (paper A).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SdfMetrics {
    /// ½ Σ (ψ − φ)² over the nodes (paper A, Eq. 2).
    pub l2: f64,
    /// The same on tanh(·/w)-compressed values.
    pub l2_tanh: f64,
    /// l2 divided by the baseline's l2, if a baseline was given (paper A, fig. 4).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub l2_relative: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub l2_tanh_relative: Option<f64>,
    /// Volume (area in 2D) of the inside regions (φ < 0), node count times cell volume.
    pub volume_a: f64,
    pub volume_b: f64,
    /// Intersection over union of the inside regions.
    pub iou: f64,
    /// Mean and max distance between the zero level sets: |φ_B| at A's interface samples and
    /// |φ_A| at B's, both directions pooled.
    pub surface_mean: f64,
    pub surface_max: f64,
}

/// ½ Σ (ψ − φ)², optionally tanh-compressed with width `w`.
pub fn sdf_l2<const D: usize>(a: &Grid<D>, b: &Grid<D>, tanh_width: Option<f64>) -> f64 {
    let f = |x: f32| match tanh_width {
        Some(w) => (x as f64 / w).tanh(),
        None => x as f64,
    };
    0.5 * crate::par::sum_f64(a.data().par_iter().zip(b.data().par_iter()), |(&x, &y)| {
        (f(x) - f(y)).powi(2)
    })
}

/// Compares two SDFs of identical placement.
pub fn sdf_metrics<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    baseline: Option<&Grid<D>>,
    tanh_width: f64,
) -> SdfMetrics {
    let l2 = sdf_l2(a, b, None);
    let l2_tanh = sdf_l2(a, b, Some(tanh_width));
    let cell: f64 = a.spacing().iter().product();
    let (mut ia, mut ib, mut both, mut any) = (0usize, 0usize, 0usize, 0usize);
    for (&x, &y) in a.data().iter().zip(b.data()) {
        let (p, q) = (x < 0.0, y < 0.0);
        ia += p as usize;
        ib += q as usize;
        both += (p && q) as usize;
        any += (p || q) as usize;
    }
    let mut dists: Vec<f64> = Vec::new();
    for (g, other) in [(a, b), (b, a)] {
        for p in crate::sdf::interface_points(g) {
            dists.push(other.sample(std::array::from_fn(|k| p[k] as f64)).abs() as f64);
        }
    }
    let (surface_mean, surface_max) = if dists.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        (
            dists.iter().sum::<f64>() / dists.len() as f64,
            dists.iter().cloned().fold(0.0, f64::max),
        )
    };
    SdfMetrics {
        l2,
        l2_tanh,
        l2_relative: baseline.map(|c| l2 / sdf_l2(c, b, None)),
        l2_tanh_relative: baseline.map(|c| l2_tanh / sdf_l2(c, b, Some(tanh_width))),
        volume_a: ia as f64 * cell,
        volume_b: ib as f64 * cell,
        iou: if any > 0 {
            both as f64 / any as f64
        } else {
            1.0
        },
        surface_mean,
        surface_max,
    }
}

/// Per-frame statistics of a simulation.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SimFrame {
    pub frame: usize,
    pub time: f64,
    pub particles: usize,
    /// Mean of |ρ/ρ0 − 1| and its maximum, where the frame has densities.
    pub density_error_mean: Option<f64>,
    pub density_error_max: Option<f64>,
    /// Mean compression max(0, ρ/ρ0 − 1) (what the IISPH solver iterates on).
    pub compression_mean: Option<f64>,
    /// ½ Σ m |v|² with m = ρ0 s^D (J, or J/m in 2D).
    pub kinetic_energy: f64,
    /// Σ m |g| (y − y_min of the domain).
    pub potential_energy: f64,
    pub bbox_min: Vec<f32>,
    pub bbox_max: Vec<f32>,
    /// Dam-break scenes: front position x/a and residual column height at the wall y/a, against
    /// T = t·sqrt(2g/a) (Martin & Moyce 1952).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub front: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column_height: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t_dimensionless: Option<f64>,
    /// Martin & Moyce's measured front at this T (n² = 2 columns, T ≤ 3.33).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub front_martin_moyce: Option<f64>,
}

/// Scene facts the simulation metrics need.
#[derive(Debug, Clone)]
pub struct SimContext {
    pub rho0: f64,
    pub spacing: f64,
    pub gravity: f64,
    pub floor: f64,
    pub domain_min_x: f64,
    /// The dam-break column width a, for dam-break scenes.
    pub dam_width: Option<f64>,
    /// The column's height over its width (Martin & Moyce's n²).
    pub dam_aspect: Option<f64>,
}

/// Martin & Moyce (1952), Table 2: the surge front Z = x/a of a collapsing column of n² = 2
/// (a = 2.25 in) at T = t·sqrt(2g/a), with the initial Z = 1 at T = 0.
pub const MARTIN_MOYCE_FRONT: [(f64, f64); 16] = [
    (0.0, 1.0),
    (0.41, 1.11),
    (0.84, 1.22),
    (1.19, 1.44),
    (1.43, 1.67),
    (1.63, 1.89),
    (1.83, 2.11),
    (1.98, 2.33),
    (2.20, 2.56),
    (2.32, 2.78),
    (2.51, 3.00),
    (2.65, 3.22),
    (2.83, 3.44),
    (2.98, 3.67),
    (3.11, 3.89),
    (3.33, 4.11),
];

/// Martin & Moyce's measured front Z at T (linear between their points), for an n² = 2 column;
/// `None` beyond their last measurement (T = 3.33).
pub fn martin_moyce_front(t: f64) -> Option<f64> {
    let m = &MARTIN_MOYCE_FRONT;
    if !(t >= 0.0 && t <= m[m.len() - 1].0) {
        return None;
    }
    let i = m
        .iter()
        .position(|&(x, _)| x >= t)
        .unwrap_or(m.len() - 1)
        .max(1);
    let ((t0, z0), (t1, z1)) = (m[i - 1], m[i]);
    Some(z0 + (z1 - z0) * (t - t0) / (t1 - t0))
}

/// Statistics of one frame.
pub fn sim_frame<const D: usize>(
    k: usize,
    time: f64,
    p: &crate::particles::Particles<D>,
    ctx: &SimContext,
) -> SimFrame {
    let m = ctx.rho0 * ctx.spacing.powi(D as i32);
    let ke = 0.5
        * m
        * p.vel
            .iter()
            .map(|v| v.iter().map(|c| (*c as f64).powi(2)).sum::<f64>())
            .sum::<f64>();
    let pe = m * ctx.gravity * p.pos.iter().map(|x| x[1] as f64 - ctx.floor).sum::<f64>();
    let (lo, hi) = p.bounds().unwrap_or(([0.0; D], [0.0; D]));
    let dens = p.rho.as_ref().map(|r| {
        let e: Vec<f64> = r.iter().map(|&x| x as f64 / ctx.rho0 - 1.0).collect();
        let n = e.len().max(1) as f64;
        (
            e.iter().map(|x| x.abs()).sum::<f64>() / n,
            e.iter().map(|x| x.abs()).fold(0.0, f64::max),
            e.iter().map(|x| x.max(0.0)).sum::<f64>() / n,
        )
    });
    let (front, column, tdim) = match ctx.dam_width {
        Some(a) => {
            let s = ctx.spacing as f32;
            let r2 = (1.5 * s) * (1.5 * s);
            let grid = crate::spatial::CellGrid::build(1.5 * s, &p.pos);
            let counts: Vec<usize> = p
                .pos
                .par_iter()
                .map(|x| {
                    let mut c = 0;
                    grid.for_each_neighbor(&p.pos, *x, 1.5 * s, |_, _, d2| c += (d2 < r2) as usize);
                    c - 1
                })
                .collect();
            let x0 = ctx.domain_min_x as f32;
            let front = (0..p.len())
                .filter(|&i| counts[i] >= 3)
                .map(|i| p.pos[i][0])
                .fold(x0, f32::max);
            let column = p
                .pos
                .iter()
                .filter(|x| x[0] < x0 + 2.0 * s)
                .map(|x| x[1])
                .fold(ctx.floor as f32, f32::max);
            (
                Some((front - x0) as f64 / a),
                Some((column as f64 - ctx.floor + 0.5 * ctx.spacing) / a),
                Some(time * (2.0 * ctx.gravity / a).sqrt()),
            )
        }
        None => (None, None, None),
    };
    SimFrame {
        frame: k,
        time,
        particles: p.len(),
        density_error_mean: dens.map(|d| d.0),
        density_error_max: dens.map(|d| d.1),
        compression_mean: dens.map(|d| d.2),
        kinetic_energy: ke,
        potential_energy: pe,
        bbox_min: lo.to_vec(),
        bbox_max: hi.to_vec(),
        front,
        column_height: column,
        t_dimensionless: tdim,
        front_martin_moyce: tdim
            .filter(|_| ctx.dam_aspect.is_some_and(|n2| (n2 - 2.0).abs() < 0.1))
            .and_then(martin_moyce_front),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn martin_moyce_front_hits_the_table_and_interpolates() {
        assert_eq!(martin_moyce_front(0.0), Some(1.0));
        assert_eq!(martin_moyce_front(1.43), Some(1.67));
        assert_eq!(martin_moyce_front(3.33), Some(4.11));
        let mid = martin_moyce_front(0.5 * (2.20 + 2.32)).unwrap();
        assert!((mid - 0.5 * (2.56 + 2.78)).abs() < 1e-12, "{mid}");
        assert_eq!(martin_moyce_front(3.4), None);
        assert_eq!(martin_moyce_front(-0.1), None);
        assert_eq!(martin_moyce_front(f64::NAN), None);
    }

    #[test]
    fn point_metrics_by_hand() {
        // A = {(0,0), (1,0)}, B = {(0,1), (3,0)}: nearest A→B: 1, √2; B→A: 1, 2
        let a = [[0.0f32, 0.0], [1.0, 0.0]];
        let b = [[0.0f32, 1.0], [3.0, 0.0]];
        let m = point_metrics(&a, &b, 1e-3);
        let s2 = 2f64.sqrt();
        assert!(
            (m.chamfer - ((1.0 + s2) / 2.0 + 1.5)).abs() < 1e-6,
            "{}",
            m.chamfer
        );
        assert!((m.chamfer_sq - (1.5 + 2.5)).abs() < 1e-6);
        assert!((m.hausdorff - 2.0).abs() < 1e-6);
        // bijections: (0→0, 1→1): 1 + 4 = 5; (0→1, 1→0): 9 + 2 = 11 → mean 2.5
        assert!((m.emd - 2.5).abs() < 1e-9);
        assert_eq!(m.l_n, 0.0);
        let same = point_metrics(&a, &a, 1e-3);
        assert_eq!((same.emd, same.chamfer, same.hausdorff), (0.0, 0.0, 0.0));
        // unequal sizes: the single point of A matched to its best partner
        let m = point_metrics(&a[..1], &b, 1e-3);
        assert_eq!((m.emd_matched, m.l_n), (1, 1.0));
        assert!((m.emd - 1.0).abs() < 1e-9);
    }

    #[test]
    fn an_outlier_whose_square_overflows_f32_gives_finite_metrics() {
        // one point at 1e30 among unit points: d² ≈ 3e60 overflows f32, not f64
        let a: Vec<[f32; 3]> = vec![[0.0; 3], [1.0, 0.0, 0.0], [1e30; 3]];
        let b: Vec<[f32; 3]> = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let m = point_metrics(&a, &b, 1e-3);
        let far = (3.0f64).sqrt() * 1e30;
        assert!((m.hausdorff / far - 1.0).abs() < 1e-6, "{}", m.hausdorff);
        // A→B: 0, 0, ≈ far; B→A: 0, 0, 1 (to the origin)
        assert!(
            (m.chamfer / (far / 3.0 + 1.0 / 3.0) - 1.0).abs() < 1e-6,
            "{}",
            m.chamfer
        );
        assert!(m.chamfer_sq.is_finite() && m.emd.is_finite());
    }

    #[test]
    fn chamfer_and_hausdorff_are_symmetric_and_permutation_invariant() {
        let a: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                [
                    (i as f32 * 0.37).sin(),
                    (i as f32 * 0.11).cos(),
                    i as f32 * 0.01,
                ]
            })
            .collect();
        let b: Vec<[f32; 3]> = (0..60)
            .map(|i| {
                [
                    (i as f32 * 0.23).cos(),
                    (i as f32 * 0.19).sin(),
                    0.3 - i as f32 * 0.005,
                ]
            })
            .collect();
        let m = point_metrics(&a, &b, 1e-3);
        let r = point_metrics(&b, &a, 1e-3);
        assert!((m.chamfer - r.chamfer).abs() < 1e-9 && (m.hausdorff - r.hausdorff).abs() < 1e-9);
        assert!(
            (m.emd - r.emd).abs() < 1e-9,
            "unequal sizes: the smaller set is matched either way"
        );
        let mut p = b.clone();
        p.reverse();
        p.swap(0, 17);
        let q = point_metrics(&a, &p, 1e-3);
        assert!(
            (m.chamfer - q.chamfer).abs() < 1e-9
                && (m.emd - q.emd).abs() < 1e-9
                && m.hausdorff == q.hausdorff
        );
        let z = point_metrics(&b, &b, 1e-3);
        assert_eq!((z.chamfer, z.chamfer_sq, z.emd), (0.0, 0.0, 0.0));
    }

    #[test]
    fn sdf_metrics_of_shifted_disks() {
        let disk = |cx: f64| {
            Grid::<2>::from_fn([41, 41], [-1.0; 2], [0.05; 2], move |p| {
                (((p[0] - cx).powi(2) + p[1].powi(2)).sqrt() - 0.5) as f32
            })
            .unwrap()
        };
        let (a, b) = (disk(0.0), disk(0.1));
        let m = sdf_metrics(&a, &b, Some(&disk(0.3)), 0.1);
        let pi = std::f64::consts::PI;
        assert!(
            (m.volume_a / (pi * 0.25) - 1.0).abs() < 0.03,
            "{}",
            m.volume_a
        );
        // two disks of radius 0.5 shifted by 0.1: intersection over union of circle lenses
        let (r, d) = (0.5f64, 0.1f64);
        let lens = 2.0 * r * r * (d / (2.0 * r)).acos() - 0.5 * d * (4.0 * r * r - d * d).sqrt();
        let iou = lens / (2.0 * pi * r * r - lens);
        assert!((m.iou - iou).abs() < 0.02, "{} vs {iou}", m.iou);
        // the zero sets are 0.1 apart at most (along x) and 0.05·(1−cos) on average
        assert!(
            m.surface_max <= 0.1 + 1e-3 && m.surface_max > 0.09,
            "{}",
            m.surface_max
        );
        assert!(m.l2_relative.unwrap() < 0.5);
        assert_eq!(sdf_l2(&a, &a, None), 0.0);
    }
}
pub mod jitter;
pub mod plot;
pub mod report;
pub mod temporal;
