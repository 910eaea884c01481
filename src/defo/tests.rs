use super::flow::{optical_flow, pyramid, scaled_dims, FlowParams};
use super::*;
use crate::metrics::sdf_l2;

fn unit_grid<const D: usize>(n: usize, ncomp: usize) -> Grid<D> {
    Grid::zeros([n; D], [0.0; D], [1.0 / (n - 1) as f64; D], ncomp).unwrap()
}

fn sphere<const D: usize>(n: usize, c: [f64; D], r: f64) -> Grid<D> {
    let g = unit_grid::<D>(n, 1);
    Grid::from_fn(g.dims(), g.origin(), g.spacing(), |p| {
        ((0..D).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>().sqrt() - r) as f32
    })
    .unwrap()
}

fn field<const D: usize>(n: usize, f: impl Fn([f64; D]) -> [f64; D] + Sync) -> Grid<D> {
    let g = unit_grid::<D>(n, D);
    Grid::from_fn_comps(g.dims(), g.origin(), g.spacing(), D, |p, o| {
        let v = f(p);
        for a in 0..D {
            o[a] = v[a] as f32;
        }
    })
    .unwrap()
}

#[test]
fn stencil_is_exact_for_linear_fields_in_4d() {
    let g = Grid::<4>::from_fn([5, 4, 3, 6], [0.0; 4], [0.5, 1.0, 2.0, 0.25], |p| {
        (1.0 + 2.0 * p[0] - p[1] + 0.5 * p[2] + 3.0 * p[3]) as f32
    })
    .unwrap();
    let st = Stencil::of(&g);
    for q in [[0.3f32, 1.7, 0.2, 4.9], [3.99, 0.0, 1.5, 2.5]] {
        let p: [f64; 4] = std::array::from_fn(|a| q[a] as f64 * g.spacing()[a]);
        let exact = 1.0 + 2.0 * p[0] - p[1] + 0.5 * p[2] + 3.0 * p[3];
        assert!((st.sample(g.data(), &q) as f64 - exact).abs() < 1e-4);
        let (v, grad) = st.sample_sdf_grad(g.data(), &q);
        assert!((v as f64 - exact).abs() < 1e-4);
        for (a, want) in [2.0, -1.0, 0.5, 3.0].iter().enumerate() {
            assert!((grad[a] - want).abs() < 1e-3, "{grad:?}");
        }
    }
}

#[test]
fn sdf_extrapolation_has_unit_normal_slope() {
    // A plane SDF ψ = x − 0.5 on [0, 1]²: outside the box it continues with slope ±1.
    let g = Grid::<2>::from_fn([11, 11], [0.0; 2], [0.1; 2], |p| (p[0] - 0.5) as f32).unwrap();
    let st = Stencil::of(&g);
    // 3 cells right of the box (x = 1.3): ψ = 0.5 + 0.3.
    assert!((st.sample_sdf(g.data(), &[13.0, 5.0]) - 0.8).abs() < 1e-5);
    // 2 cells left (x = −0.2), inside the liquid: ψ = −0.5 − 0.2.
    let (v, grad) = st.sample_sdf_grad(g.data(), &[-2.0, 5.0]);
    assert!((v + 0.7).abs() < 1e-5);
    assert!(
        (grad[0] - 1.0).abs() < 1e-5 && grad[1].abs() < 1e-5,
        "{grad:?}"
    );
    // Gradient against finite differences at an outside corner point.
    let q = [12.3f32, -1.7];
    let (_, g0) = st.sample_sdf_grad(g.data(), &q);
    for a in 0..2 {
        let (mut lo, mut hi) = (q, q);
        lo[a] -= 0.01;
        hi[a] += 0.01;
        let fd = (st.sample_sdf(g.data(), &hi) - st.sample_sdf(g.data(), &lo)) / (0.02 * 0.1);
        assert!((fd - g0[a]).abs() < 1e-2, "axis {a}: {fd} vs {}", g0[a]);
    }
}

#[test]
fn resampler_is_exact_for_linear_fields() {
    let src = field::<3>(9, |p| [p[0] + 2.0 * p[1], -p[2], 0.5 + p[0] * 0.0]);
    for to in [[17, 5, 9], [4, 4, 4], [9, 9, 9]] {
        let mut out = vec![0.0; to.iter().product::<usize>() * 3];
        Resampler::new(src.dims(), to, 3).run(src.data(), &mut out);
        let st = Stencil::new(to, [1.0; 3]);
        for lin in 0..st.num_nodes() {
            let idx = st.unlinear(lin);
            let p: [f64; 3] = std::array::from_fn(|a| idx[a] as f64 / (to[a] - 1) as f64);
            let want = [p[0] + 2.0 * p[1], -p[2], 0.5];
            for k in 0..3 {
                assert!((out[lin * 3 + k] as f64 - want[k]).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn forward_advection_conserves_weight_keeps_constants_and_fills_every_node() {
    let n = 17;
    let g = unit_grid::<2>(n, 2);
    // Contraction towards the centre: every target inside, the border receives nothing.
    let vinv = field::<2>(n, |p| [0.3 * (0.5 - p[0]), 0.3 * (0.5 - p[1])]);
    let mut fa = ForwardAdvection::<2>::new(g.dims(), g.spacing());
    fa.prepare(vinv.data());
    let total: f64 = fa.received().iter().map(|&w| w as f64).sum();
    assert!(
        (total - (n * n) as f64).abs() < 1e-3,
        "pushed weight {total}"
    );
    assert!(fa.filled_in() > 0, "the border should need fill-in");
    let c = [0.25f32, -1.5];
    let constant: Vec<f32> = (0..n * n).flat_map(|_| c).collect();
    let mut out = vec![f32::NAN; n * n * 2];
    fa.push(&constant, &mut out);
    for v in out.chunks(2) {
        assert!(
            (v[0] - c[0]).abs() < 1e-5 && (v[1] - c[1]).abs() < 1e-5,
            "{v:?}"
        );
    }
}

#[test]
fn slab_parallel_scatter_equals_the_per_worker_buffers() {
    // a 4D swirl reaching up to ~1.5 planes along t, and one reaching too far for slabs
    let n = 14;
    for amp in [0.12, 0.9] {
        let vinv = field::<4>(n, |p| {
            [
                amp * (3.0 * p[1]).sin(),
                amp * (2.0 * p[3]).cos() * 0.5,
                -amp * p[0] * 0.3,
                amp * (4.0 * p[2] + p[0]).sin(),
            ]
        });
        let vals = field::<4>(n, |p| [p[0], p[1] * p[2], 1.0 - p[3], (5.0 * p[0]).sin()]);
        let mut fa = ForwardAdvection::<4>::new(vinv.dims(), vinv.spacing());
        fa.prepare(vinv.data());
        let slab = fa.slab;
        assert_eq!(slab.is_some(), amp < 0.5, "{amp}: {slab:?}");
        let mut with_slabs = vec![0f32; vals.data().len()];
        fa.push(vals.data(), &mut with_slabs);
        let w_slabs = fa.received().to_vec();
        fa.slab = None;
        let mut w = std::mem::take(&mut fa.weight);
        fa.scatter(None, 1, &mut w);
        fa.weight = w;
        let mut buffers = vec![0f32; vals.data().len()];
        fa.push(vals.data(), &mut buffers);
        for (a, b) in w_slabs.iter().zip(fa.received()) {
            assert!((a - b).abs() < 1e-5, "weights {a} vs {b}");
        }
        for (a, b) in with_slabs.iter().zip(&buffers) {
            assert!((a - b).abs() < 1e-5, "values {a} vs {b}");
        }
    }
}

#[test]
fn forward_advection_by_whole_cells_is_a_shift() {
    // v_fin(x + v_inv) = v_sum(x) with v_inv = +2 cells in x: v_fin(i) = v_sum(i − 2).
    let n = 12;
    let g = unit_grid::<2>(n, 2);
    let h = g.spacing()[0] as f32;
    let vinv: Vec<f32> = (0..n * n).flat_map(|_| [2.0 * h, 0.0]).collect();
    let vsum: Vec<f32> = (0..n * n)
        .flat_map(|l| [(l % n) as f32, (l / n) as f32])
        .collect();
    let mut fa = ForwardAdvection::<2>::new(g.dims(), g.spacing());
    fa.prepare(&vinv);
    let mut out = vec![0.0; n * n * 2];
    fa.push(&vsum, &mut out);
    for j in 0..n {
        for i in 2..n {
            let l = j * n + i;
            assert!((out[2 * l] - (i - 2) as f32).abs() < 1e-4);
            assert!((out[2 * l + 1] - j as f32).abs() < 1e-4);
        }
        // Columns 0 and 1 received nothing; fill-in extends column 2.
        assert!((out[2 * (j * n)] - 0.0).abs() < 1e-4);
    }
    assert_eq!(fa.filled_in(), 2 * n);
}

#[test]
fn alignment_follows_eq_7() {
    let n = 9;
    let c2 = [0.25, 0.0];
    let u1 = field::<2>(n, |p| [p[0], 2.0 * p[1]]);
    let u2 = field::<2>(n, |_| c2);
    let al = align(&[u1.clone(), u2.clone()]).unwrap();
    assert_eq!(al[1], u2);
    // u*_1(x) = u_1(x − u_2), clamped to the box for the first columns.
    let st = Stencil::of(&al[0]);
    for lin in 0..st.num_nodes() {
        let idx = st.unlinear(lin);
        let x = (idx[0] as f64 / 8.0 - 0.25).max(0.0);
        let y = idx[1] as f64 / 8.0;
        assert!((al[0].data()[2 * lin] as f64 - x).abs() < 1e-5);
        assert!((al[0].data()[2 * lin + 1] as f64 - 2.0 * y).abs() < 1e-5);
    }
}

/// Inside area (cells) and centroid of the liquid of a 2D SDF.
fn blob(g: &Grid<2>) -> (f64, [f64; 2]) {
    let (mut n, mut c) = (0.0, [0.0; 2]);
    let st = Stencil::of(g);
    for (lin, &v) in g.data().iter().enumerate() {
        if v < 0.0 {
            let p = g.position(st.unlinear(lin));
            n += 1.0;
            c[0] += p[0];
            c[1] += p[1];
        }
    }
    (n * g.spacing()[0] * g.spacing()[1], [c[0] / n, c[1] / n])
}

fn iou(a: &Grid<2>, b: &Grid<2>) -> f64 {
    let (mut both, mut any) = (0, 0);
    for (&x, &y) in a.data().iter().zip(b.data()) {
        both += (x < 0.0 && y < 0.0) as usize;
        any += (x < 0.0 || y < 0.0) as usize;
    }
    both as f64 / any as f64
}

#[test]
fn aligned_deformations_give_a_full_drop_half_way_but_sequential_ones_do_not() {
    // Appendix A, fig. 10: u_1 moves a drop from (0.3, 0.5) to (0.7, 0.5); u_2 doubles its
    // radius around its final position. β = (0.5, 1) must give a drop of radius 0.2 at (0.5, 0.5).
    let psi0 = sphere::<2>(81, [0.3, 0.5], 0.1);
    let u1 = field::<2>(41, |_| [0.4, 0.0]);
    let u2 = field::<2>(41, |p| {
        let d = [p[0] - 0.7, p[1] - 0.5];
        let r = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let t = ((r - 0.25) / 0.15).clamp(0.0, 1.0);
        let s = 0.5 * (1.0 - t * t * (3.0 - 2.0 * t));
        [s * d[0], s * d[1]]
    });
    let target = sphere::<2>(81, [0.5, 0.5], 0.2);
    let full = Deformer::new(psi0.clone(), align(&[u1.clone(), u2.clone()]).unwrap())
        .unwrap()
        .deform(&[1.0, 1.0])
        .unwrap();
    assert!(iou(&full, &sphere::<2>(81, [0.7, 0.5], 0.2)) > 0.95);

    let mut d = Deformer::new(psi0.clone(), align(&[u1.clone(), u2.clone()]).unwrap()).unwrap();
    let aligned = d.deform(&[0.5, 1.0]).unwrap();
    let (area, c) = blob(&aligned);
    let want = std::f64::consts::PI * 0.04;
    assert!((area / want - 1.0).abs() < 0.05, "area {area} vs {want}");
    assert!(
        (c[0] - 0.5).abs() < 0.01 && (c[1] - 0.5).abs() < 0.01,
        "{c:?}"
    );
    assert!(iou(&aligned, &target) > 0.95, "{}", iou(&aligned, &target));

    let naive = apply_sequential(&psi0, &[u1, u2], &[0.5, 1.0]).unwrap();
    let (area_n, _) = blob(&naive);
    assert!(iou(&naive, &target) < 0.6, "{}", iou(&naive, &target));
    assert!(
        area_n / want < 0.8,
        "the naive result should not be a full-size drop"
    );
}

#[test]
fn beta_derivative_is_the_pushed_aligned_field() {
    // For a constant v_inv (all β equal) the forward advection is a shift, so ∂v_fin/∂β_i is u*_i
    // shifted like v_sum: check against a finite difference of v_fin in the interior.
    let psi0 = sphere::<2>(33, [0.5, 0.5], 0.2);
    let u1 = field::<2>(17, |p| [0.1 * p[1], 0.05]);
    let u2 = field::<2>(17, |p| [0.02, 0.1 * p[0]]);
    let mut d = Deformer::new(psi0, align(&[u1, u2]).unwrap()).unwrap();
    let beta = [0.4f32, 0.7];
    d.set_beta(&beta).unwrap();
    let mut dv = vec![0.0; 17 * 17 * 2];
    d.dvfin_dbeta(0, &mut dv);
    let eps = 1e-3;
    d.set_beta(&[beta[0] + eps, beta[1]]).unwrap();
    let hi = d.vfin().to_vec();
    d.set_beta(&[beta[0] - eps, beta[1]]).unwrap();
    let lo = d.vfin().to_vec();
    let st = Stencil::new([17, 17], [1.0; 2]);
    let mut worst: f32 = 0.0;
    for lin in 0..st.num_nodes() {
        let idx = st.unlinear(lin);
        if idx.iter().any(|&i| !(3..14).contains(&i)) {
            continue;
        }
        for k in 0..2 {
            let fd = (hi[2 * lin + k] - lo[2 * lin + k]) / (2.0 * eps);
            worst = worst.max((fd - dv[2 * lin + k]).abs());
        }
    }
    // The Jacobian J_V of Eq. 16 is dropped (Eq. 17–18): small but not zero.
    assert!(worst < 0.02, "worst difference {worst}");
}

#[test]
fn refinement_is_piecewise_constant() {
    let psi = sphere::<2>(21, [0.5, 0.5], 0.2);
    let w = field::<2>(6, |_| [0.1, 0.0]);
    let out = refine(&psi, &w).unwrap();
    // A constant w is a plain translation: ψ(x) = ψ̃(x − 0.1 e_x).
    // (Exact where x − 0.1 stays inside the box; outside, ψ̃ is extrapolated along x only.)
    let shifted = sphere::<2>(21, [0.6, 0.5], 0.2);
    for (lin, (a, b)) in out.data().iter().zip(shifted.data()).enumerate() {
        if lin % 21 >= 2 {
            assert!((a - b).abs() < 0.01, "node {lin}: {a} vs {b}");
        }
    }
}

/// A linear refinement field on a plane: the smooth refinement gives the exactly shifted plane
/// (multilinear interpolation reproduces a linear w, and sampling a plane is exact), the
/// constant one a staircase whose steps are w's change over half a region.
#[test]
fn smooth_refinement_has_no_steps() {
    let n = 33;
    let h = 1.0 / (n - 1) as f64;
    let psi = Grid::<2>::from_fn([n, n], [0.0; 2], [h; 2], |p| (p[0] - 0.5) as f32).unwrap();
    let w = Grid::<2>::from_fn_comps([5, 5], [0.0; 2], [0.25; 2], 2, |p, o| {
        o[0] = (0.1 * p[1]) as f32;
        o[1] = 0.0;
    })
    .unwrap();
    let worst = |mode| {
        let out = refine_with(&psi, &w, mode).unwrap();
        let mut worst = 0f64;
        for (lin, &v) in out.data().iter().enumerate() {
            let (x, y) = ((lin % n) as f64 * h, (lin / n) as f64 * h);
            worst = worst.max((v as f64 - (x - 0.1 * y - 0.5)).abs());
        }
        worst
    };
    let (smooth, constant) = (worst(Refinement::Smooth), worst(Refinement::Constant));
    assert!(smooth < 1e-5, "smooth: {smooth}");
    // regions are 0.25 wide: the held w is off by up to 0.1 × 0.125
    assert!((constant - 0.0125).abs() < 2e-3, "constant: {constant}");
}

/// `refine` against a node-by-node brute force: the nearest node j of w's grid found by
/// scanning all of them (world distance), then ψ̃ sampled at x − w_j. Grids of unequal sides
/// whose boxes differ in spacing per axis; w of amplitude `amp` (world units, the box is the
/// unit cube): large, most blocks leave the grid (the row-by-row sampler), small, most stay
/// inside (the separable block sampler).
fn refine_brute_force<const D: usize>(dims: [usize; D], w_dims: [usize; D], amp: f64) {
    let spacing: [f64; D] = std::array::from_fn(|a| 1.0 / (dims[a] - 1) as f64);
    let psi = Grid::<D>::from_fn(dims, [0.0; D], spacing, |p| {
        let r: f64 = p
            .iter()
            .map(|x| (x - 0.45) * (x - 0.45))
            .sum::<f64>()
            .sqrt();
        (r - 0.3 + 0.04 * (9.0 * p[0]).sin() * (5.0 * p[D - 1]).cos()) as f32
    })
    .unwrap();
    let w_spacing: [f64; D] = std::array::from_fn(|a| 1.0 / (w_dims[a] - 1) as f64);
    let w = Grid::<D>::from_fn_comps(w_dims, [0.0; D], w_spacing, D, |p, o| {
        for (a, v) in o.iter_mut().enumerate() {
            *v = (amp * (4.0 * p[(a + 1) % D] + a as f64).sin() * (3.0 * p[a]).cos()) as f32;
        }
    })
    .unwrap();
    let out = refine(&psi, &w).unwrap();
    let st = Stencil::of(&psi);
    let ws = Stencil::of(&w);
    let mut worst = 0f32;
    for lin in 0..psi.num_nodes() {
        let idx = st.unlinear(lin);
        let x: [f64; D] = std::array::from_fn(|a| idx[a] as f64 * spacing[a]);
        let mut best = (f64::MAX, 0);
        for j in 0..w.num_nodes() {
            let jdx = ws.unlinear(j);
            let d2: f64 = (0..D)
                .map(|a| (jdx[a] as f64 * w_spacing[a] - x[a]).powi(2))
                .sum();
            // ties (a node half-way between two) go to the upper node, as rounding does
            if d2 < best.0 - 1e-12 || (d2 - best.0).abs() <= 1e-12 {
                best = (d2, j);
            }
        }
        let wj = &w.data()[best.1 * D..best.1 * D + D];
        let q: [f32; D] = std::array::from_fn(|a| idx[a] as f32 - wj[a] / spacing[a] as f32);
        worst = worst.max((out.data()[lin] - st.sample_sdf(psi.data(), &q)).abs());
    }
    assert!(worst < 2e-6, "{dims:?} / {w_dims:?}: {worst}");
}

#[test]
fn refinement_matches_brute_force() {
    for amp in [0.3, 0.02] {
        refine_brute_force([23, 9], [6, 4], amp);
        refine_brute_force([17, 8, 7], [5, 3, 4], amp);
        refine_brute_force([21, 6, 5, 7], [6, 3, 2, 3], amp);
    }
    // regions longer than eight nodes along x, a 1D grid
    refine_brute_force([41, 12], [3, 5], 0.01);
    refine_brute_force([30], [4], 0.02);
}

fn translation_check<const D: usize>(n: usize, defo_n: usize, t: [f64; D], r: f64) {
    let c: [f64; D] = std::array::from_fn(|_| 0.5);
    let ct: [f64; D] = std::array::from_fn(|a| c[a] + t[a]);
    let a = sphere::<D>(n, c, r);
    let b = sphere::<D>(n, ct, r);
    let dims = scaled_dims(a.dims(), defo_n);
    let (u, reports) = optical_flow(&a, &b, dims, &FlowParams::default()).unwrap();
    assert_eq!(u.dims(), dims);
    let tn = t.iter().map(|v| v * v).sum::<f64>().sqrt();
    // In a band of two SDF cells around B's surface the flow is the translation within 10%.
    let h = a.spacing()[0];
    let mut worst: f64 = 0.0;
    let mut count = 0;
    let st = Stencil::of(&b);
    for (lin, &v) in b.data().iter().enumerate() {
        if v.abs() as f64 > 2.0 * h {
            continue;
        }
        let p = b.position(st.unlinear(lin));
        let mut got = vec![0f32; D];
        u.sample_into(p, &mut got);
        let err = (0..D)
            .map(|k| (got[k] as f64 - t[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(err / tn);
        count += 1;
    }
    assert!(count > 0);
    eprintln!("{D}D: worst relative error {worst} over {count} band nodes");
    assert!(
        worst < 0.10,
        "{D}D: worst relative error {worst}, levels {reports:?}"
    );
    let w = 2.0 * h;
    let before = sdf_l2(&a, &b, Some(w));
    let after = sdf_l2(&advect_sdf(&a, &u, 1.0), &b, Some(w));
    eprintln!("{D}D: tanh loss {before} -> {after} ({reports:?})");
    assert!(after < 0.1 * before, "{D}D: loss {before} -> {after}");
}

#[test]
fn flow_recovers_a_translation_2d() {
    translation_check::<2>(64, 64, [0.09, -0.06], 0.2);
}

#[test]
fn flow_recovers_a_translation_3d_on_a_coarser_deformation_grid() {
    translation_check::<3>(40, 20, [0.08, -0.05, 0.04], 0.22);
}

#[test]
fn flow_recovers_a_space_time_translation_4d() {
    translation_check::<4>(16, 16, [0.1, 0.0, -0.07, 0.08], 0.3);
}

#[test]
fn pyramid_halves_down_to_the_minimum() {
    assert_eq!(
        pyramid([40, 40, 1], 8, None),
        vec![[40, 40, 1], [20, 20, 1], [10, 10, 1]]
    );
    assert_eq!(pyramid([40, 20], 8, Some(2)), vec![[40, 20], [20, 10]]);
    assert_eq!(scaled_dims([40, 40, 40, 40], 20), [20, 20, 20, 20]);
    assert_eq!(scaled_dims([81, 41], 41), [41, 21]);
}

#[test]
fn mismatched_inputs_are_rejected() {
    let a = sphere::<2>(16, [0.5, 0.5], 0.2);
    let b = sphere::<2>(17, [0.5, 0.5], 0.2);
    let e = optical_flow(&a, &b, [8, 8], &FlowParams::default()).unwrap_err();
    assert!(e.to_string().contains("different grid sizes"), "{e}");
    let u = unit_grid::<2>(8, 3);
    let e = align(std::slice::from_ref(&u)).unwrap_err();
    assert!(e.to_string().contains("2 components"), "{e}");
    let w = unit_grid::<2>(8, 2);
    let e = Deformer::new(a.clone(), vec![w.clone()])
        .unwrap()
        .set_beta(&[1.0, 2.0]);
    assert!(e.unwrap_err().to_string().contains("2 weights"));
    let mut d = Deformer::new(a.clone(), vec![w.clone()]).unwrap();
    let e = d.deform(&[1.0, 2.0]).unwrap_err();
    assert!(e.to_string().contains("2 weights"), "{e}");
    let e = d.deform(&[f32::NAN]).unwrap_err();
    assert!(e.to_string().contains("β_1 is NaN"), "{e}");
    let shifted = Grid::zeros([8, 8], [0.1, 0.0], [1.0 / 7.0; 2], 2).unwrap();
    let e = Deformer::new(a, vec![shifted]).unwrap_err();
    assert!(e.to_string().contains("different boxes"), "{e}");
}

/// `deform` (v_fin straight from the u*_i, no table of targets) against `set_beta` + `advect`
/// (the training path): the same v_fin and ψ̃ up to the order of the scatter's sums, in 1D–4D,
/// for weights inside and outside [0, 1], deformations reaching outside the grid (empty
/// nodes filled in), and grids with and without the slab-parallel scatter.
fn fused_matches_tabled<const D: usize>(n: usize, defo_n: usize, amp: f64) -> [bool; 2] {
    let psi0 = sphere::<D>(n, [0.45; D], 0.3);
    let us: Vec<Grid<D>> = (0..3)
        .map(|i| {
            field::<D>(defo_n, |p| {
                std::array::from_fn(|a| {
                    amp * (3.0 * p[(a + 1) % D] + i as f64 + a as f64).sin() * (2.0 * p[a]).cos()
                })
            })
        })
        .collect();
    let mut d = Deformer::new(psi0.clone(), align(&us).unwrap()).unwrap();
    let mut seen = [false; 2];
    for beta in [[0.2f32, 0.7, 1.0], [1.3, -0.4, 0.5]] {
        let fused = d.deform(&beta).unwrap();
        let vfin_fused = d.vfin().to_vec();
        // (filled in, slab-parallel) in the fused call
        seen[0] |= d.forward_advection().filled_in() > 0;
        seen[1] |= d.forward_advection().slab_thickness().is_some();
        d.set_beta(&beta).unwrap();
        let mut tabled = psi0.zeros_like(1);
        d.advect(tabled.data_mut());
        let worst_v = vfin_fused
            .iter()
            .zip(d.vfin())
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let worst = fused
            .data()
            .iter()
            .zip(tabled.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst_v < 1e-5 && worst < 1e-5,
            "{D}D {beta:?}: {worst_v} {worst}"
        );
    }
    seen
}

#[test]
fn fused_forward_advection_matches_the_tabled_one() {
    let large = [
        fused_matches_tabled::<1>(40, 30, 0.2),
        fused_matches_tabled::<2>(30, 24, 0.25),
        fused_matches_tabled::<3>(14, 12, 0.25),
        fused_matches_tabled::<4>(9, 9, 0.1),
    ];
    assert!(large.iter().all(|s| s[0]), "fill-in not covered: {large:?}");
    // small deformations: the slab-parallel scatter
    for seen in [
        fused_matches_tabled::<2>(30, 40, 0.02),
        fused_matches_tabled::<4>(16, 16, 0.02),
    ] {
        assert!(seen[1], "slab-parallel scatter not covered");
    }
}

#[test]
fn slab_thickness_balances_the_two_rounds() {
    // 20 planes, at least 4 thick, 2 workers: 4 slabs of 5 (2 + 2) beat 5 of 4 (3 + 2)
    assert_eq!(slab_thickness(20, 4, 2), Some(5));
    // already balanced: the minimum
    assert_eq!(slab_thickness(16, 4, 2), Some(4));
    // one worker: any split costs the whole; the thinnest
    assert_eq!(slab_thickness(20, 4, 1), Some(4));
    // too thick for two slabs per parity
    assert_eq!(slab_thickness(12, 4, 2), None);
    assert_eq!(slab_thickness(3, 1, 2), None);
}
