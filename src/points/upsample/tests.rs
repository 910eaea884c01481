use super::loss::{assignment, patch_loss, LossTerms, LossWeights, Matching};
use super::run::{evaluate, Model, ModelJson};
use super::*;
use crate::io::patches::PatchBatch;
use crate::spatial::SplitMix64;
use crate::testutil::Lcg;

fn small(k_max: usize, variant: Variant) -> NetConfig {
    NetConfig::paper(2, 4, k_max, 4, variant).scaled(0.125)
}

/// A patch of `k` random points in the unit disc with random velocities, padded to k_max.
fn random_patch(k: usize, k_max: usize, seed: u64) -> Vec<f32> {
    let mut r = Lcg(seed);
    let mut x = vec![PAD; k_max * 4];
    let mut i = 0;
    while i < k {
        let p = [2.0 * r.next_f32() - 1.0, 2.0 * r.next_f32() - 1.0];
        if p[0] * p[0] + p[1] * p[1] > 1.0 {
            continue;
        }
        x[i * 4..i * 4 + 4].copy_from_slice(&[p[0], p[1], 0.1 * r.next_f32(), -0.1 * r.next_f32()]);
        i += 1;
    }
    x
}

fn out(net: &UpsampleNet, x: Vec<f32>) -> Vec<f32> {
    let b = Batch::new(&net.cfg, x);
    net.forward(&b)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn padding_rows_never_change_real_outputs() {
    let vm = candle_nn::VarMap::new();
    let net = UpsampleNet::new(&vm, &small(24, Variant::Full), 1).unwrap();
    let x = random_patch(13, 24, 2);
    let base = out(&net, x.clone());
    assert_eq!(base.len(), 13 * 4 * 2, "ñ = r·k points");
    // padding rows with arbitrary velocities beyond the −2 markers
    let mut y = x.clone();
    let mut r = Lcg(3);
    for row in y.chunks_exact_mut(4).skip(13) {
        row[2] = 50.0 * r.next_f32();
        row[3] = -7.0;
    }
    assert_eq!(out(&net, y), base);
    // more padding rows (a larger k_max; the weights do not depend on it)
    let vm2 = candle_nn::VarMap::new();
    let net2 = UpsampleNet::new(&vm2, &small(40, Variant::Full), 1).unwrap();
    let mut z = vec![PAD; 40 * 4];
    z[..13 * 4].copy_from_slice(&x[..13 * 4]);
    assert_eq!(out(&net2, z.clone()), base);
    // padding between the real rows
    let mut w = vec![PAD; 40 * 4];
    for i in 0..13 {
        let j = 3 * i;
        w[j * 4..j * 4 + 4].copy_from_slice(&x[i * 4..i * 4 + 4]);
    }
    assert_eq!(out(&net2, w), base);
    // the previous-work variant is not masked: the padding enters as points at the origin
    let vm3 = candle_nn::VarMap::new();
    let prev = UpsampleNet::new(&vm3, &small(24, Variant::PreviousWork), 1).unwrap();
    assert_eq!(out(&prev, x).len(), 24 * 4 * 2, "a fixed r·k_max outputs");
}

#[test]
fn permuting_inputs_permutes_output_groups() {
    let vm = candle_nn::VarMap::new();
    let net = UpsampleNet::new(&vm, &small(24, Variant::Full), 4).unwrap();
    let x = random_patch(17, 24, 5);
    let base = out(&net, x.clone());
    let perm = crate::spatial::shuffled(17, 6);
    let mut y = x.clone();
    for (i, &p) in perm.iter().enumerate() {
        y[i * 4..i * 4 + 4].copy_from_slice(&x[p * 4..p * 4 + 4]);
    }
    let got = out(&net, y);
    let g = 4 * 2; // r points of D coordinates per input point
    for (i, &p) in perm.iter().enumerate() {
        for a in 0..g {
            let (u, v) = (got[i * g + a], base[p * g + a]);
            assert!((u - v).abs() < 1e-5, "point {i} (was {p}): {u} vs {v}");
        }
    }
    // the loss of the permuted output against the same targets is the same
    let tgt: Vec<[f32; 2]> = (0..40).map(|i| [0.05 * i as f32 - 1.0, 0.3]).collect();
    let w = weights(Matching::Auction);
    let as_pts = |v: &[f32]| -> Vec<[f32; 2]> { v.chunks(2).map(|c| [c[0], c[1]]).collect() };
    let (a, b) = (as_pts(&base), as_pts(&got));
    let la = patch_loss([&a, &a, &a], [&tgt, &tgt, &tgt], 4, &w, None);
    let lb = patch_loss([&b, &b, &b], [&tgt, &tgt, &tgt], 4, &w, None);
    assert!(
        (la.l_s - lb.l_s).abs() < 1e-6 * la.l_s.max(1.0),
        "{la:?} {lb:?}"
    );
}

#[test]
fn farthest_points_spread_and_start_at_the_centre() {
    let pos = [0.9f32, 0.0, 0.05, 0.0, -0.9, 0.0, 0.1, 0.1, 0.0, 0.8];
    let fps = farthest_points(&pos, 2, 3);
    assert_eq!(fps[0], 1, "nearest to the origin first");
    assert_eq!(fps[1], 2, "then the farthest from it");
    assert_eq!(fps[2], 0);
}

fn weights(m: Matching) -> LossWeights {
    LossWeights {
        gamma: 1.0,
        mu: 2.0,
        nu: 0.5,
        temporal: true,
        mingling: true,
        matching: m,
    }
}

#[test]
fn assignment_with_replicated_targets_uses_every_target() {
    let gen: Vec<[f32; 2]> = (0..10).map(|i| [i as f32 * 0.1, 0.0]).collect();
    let tgt: Vec<[f32; 2]> = (0..4).map(|i| [i as f32 * 0.3, 0.01]).collect();
    let phi = assignment(&gen, &tgt, Matching::Bisect);
    let mut uses = [0; 4];
    for &j in &phi {
        uses[j] += 1;
    }
    assert!(uses.iter().all(|&u| (2..=3).contains(&u)), "{uses:?}");
    // equal sizes: a bijection
    let phi = assignment(
        &gen,
        &gen.iter().rev().copied().collect::<Vec<_>>(),
        Matching::Bisect,
    );
    let mut seen = phi.clone();
    seen.sort();
    assert_eq!(seen, (0..10).collect::<Vec<_>>());
    assert_eq!(phi[0], 9);
}

#[test]
fn loss_gradients_match_finite_differences() {
    let mut r = Lcg(11);
    let tgt: [Vec<[f32; 2]>; 3] = std::array::from_fn(|f| {
        (0..6)
            .map(|i| {
                [
                    i as f32 * 0.3 + 0.02 * f as f32,
                    (i % 2) as f32 * 0.4 - 0.01 * f as f32,
                ]
            })
            .collect()
    });
    // generated points near their targets (so that φ is unique and stable), r = 2
    let gen: [Vec<[f32; 2]>; 3] = std::array::from_fn(|f| {
        tgt[f]
            .iter()
            .map(|t| {
                [
                    t[0] + 0.05 * (r.next_f32() - 0.5),
                    t[1] + 0.05 * (r.next_f32() - 0.5),
                ]
            })
            .collect()
    });
    let w = weights(Matching::Auction);
    let eval = |g: &[Vec<[f32; 2]>; 3]| -> LossTerms {
        patch_loss(
            [&g[0], &g[1], &g[2]],
            [&tgt[0], &tgt[1], &tgt[2]],
            2,
            &w,
            None,
        )
    };
    let mut grad: [Vec<[f32; 2]>; 3] = std::array::from_fn(|_| vec![[0.0; 2]; 6]);
    {
        let [a, b, c] = &mut grad;
        let t = patch_loss(
            [&gen[0], &gen[1], &gen[2]],
            [&tgt[0], &tgt[1], &tgt[2]],
            2,
            &w,
            Some([a, b, c]),
        );
        assert!(t.l_s > 0.0 && t.l_ev > 0.0 && t.l_ea > 0.0 && t.l_m > 0.0);
        let want = t.l_s + t.l_ev + 2.0 * t.l_ea + 0.5 * t.l_m;
        assert!((t.total - want).abs() < 1e-9);
    }
    for f in 0..3 {
        for i in [0, 3, 5] {
            for a in 0..2 {
                let h = 1e-3;
                let (mut p, mut m) = (gen.clone(), gen.clone());
                p[f][i][a] += h;
                m[f][i][a] -= h;
                let fd = (eval(&p).total - eval(&m).total) / (2.0 * h as f64);
                let g = grad[f][i][a] as f64;
                assert!(
                    (fd - g).abs() < 2e-3 * (1.0 + fd.abs()),
                    "frame {f} point {i}.{a}: fd {fd} vs {g}"
                );
            }
        }
    }
}

#[test]
fn approxmatch_is_near_the_exact_emd_for_equal_sets() {
    let mut r = Lcg(21);
    let a: Vec<[f32; 2]> = (0..40).map(|_| [r.next_f32(), r.next_f32()]).collect();
    let b: Vec<[f32; 2]> = (0..40).map(|_| [r.next_f32(), r.next_f32()]).collect();
    let mut w = weights(Matching::Auction);
    w.temporal = false;
    w.mingling = false;
    let exact = patch_loss([&a, &a, &a], [&b, &b, &b], 1, &w, None).l_s;
    w.matching = Matching::Approx;
    let soft = patch_loss([&a, &a, &a], [&b, &b, &b], 1, &w, None).l_s;
    // a soft plan's cost is at least the optimum, and annealing brings it close
    eprintln!("exact {exact}, approx {soft}");
    assert!(
        soft >= exact * 0.999 && soft < exact * 2.5,
        "exact {exact}, approx {soft}"
    );
    // identical sets: both are (almost) zero
    let same = patch_loss([&a, &a, &a], [&a, &a, &a], 1, &w, None).l_s;
    assert!(same < 0.1 * exact, "{same}");
}

/// Synthetic 2D patches: liquid below a random line through the unit disc, rotating about the
/// centre by ω per frame; targets on a lattice of spacing h, inputs on one of spacing 2h (r = 4).
pub(crate) fn synthetic(patches: usize, seed: u64) -> PatchBatch {
    let (h, k_max, n_max) = (0.14f32, 48, 192);
    let mut rng = SplitMix64(seed);
    let mut u = || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
    let mut b = PatchBatch {
        dim: 2,
        frames: 3,
        k_max,
        n_max,
        features: 4,
        dt: 0.02,
        ..Default::default()
    };
    for _ in 0..patches {
        let ang = std::f32::consts::TAU * u();
        let nrm = [ang.cos(), ang.sin()];
        let off = 0.4 * u() - 0.2;
        let omega = 0.08 * (u() - 0.5);
        let shift = [u(), u()];
        let lattice = |s: f32| -> Vec<[f32; 2]> {
            let m = (1.0 / s) as i32 + 1;
            let mut v = Vec::new();
            for i in -m..=m {
                for j in -m..=m {
                    let p = [(i as f32 + shift[0]) * s, (j as f32 + shift[1]) * s];
                    let d = p[0] * nrm[0] + p[1] * nrm[1] - off;
                    if p[0] * p[0] + p[1] * p[1] <= 0.95 && d < 0.0 {
                        v.push(p);
                    }
                }
            }
            v
        };
        let rot = |p: [f32; 2], f: f32| {
            let (s, c) = ((omega * f).sin(), (omega * f).cos());
            [c * p[0] - s * p[1], s * p[0] + c * p[1]]
        };
        let (lo, hi) = (lattice(2.0 * h), lattice(h));
        for f in 0..3 {
            let t = f as f32 - 1.0;
            let mut x = vec![PAD; k_max * 4];
            for (i, p) in lo.iter().take(k_max).enumerate() {
                let q = rot(*p, t);
                let v = [rot(*p, t + 1.0)[0] - q[0], rot(*p, t + 1.0)[1] - q[1]];
                x[i * 4..i * 4 + 4].copy_from_slice(&[q[0], q[1], v[0], v[1]]);
            }
            let mut y = vec![PAD; n_max * 2];
            for (i, p) in hi.iter().take(n_max).enumerate() {
                let q = rot(*p, t);
                y[i * 2..i * 2 + 2].copy_from_slice(&q);
            }
            b.x.extend(x);
            b.y.extend(y);
            b.k.push(lo.len().min(k_max) as i32);
            b.n.push(hi.len().min(n_max) as i32);
            b.center.extend([0.0, 0.0]);
            b.center_vel.extend([0.0, 0.0]);
        }
        b.radius.push(1.0);
        b.frame.push(1);
    }
    b
}

fn train(variant: Variant, data: &PatchBatch, steps: usize) -> Model {
    let net = NetConfig::paper(2, 4, data.k_max, 4, variant).scaled(0.25);
    let full = variant == Variant::Full;
    let mut m = Model::new(ModelJson {
        format: "pc-upsample".into(),
        version: "test".into(),
        net,
        loss: LossWeights {
            gamma: 10.0,
            mu: 10.0,
            nu: 0.001,
            temporal: full,
            mingling: full,
            matching: Matching::Bisect,
        },
        radius: 1.0,
        spacing: None,
        provenance: None,
        dt: data.dt,
        n_max: data.n_max,
        seed: 7,
        lr: 3e-3,
        decay: 0.0,
        batch: 4,
        steps: 0,
        history: vec![],
    })
    .unwrap();
    super::run::train_steps(&mut m, data, steps, 4, 3e-3).unwrap();
    m
}

#[test]
fn short_training_lowers_the_losses_and_the_temporal_terms_beat_previous_work() {
    let data = synthetic(24, 1);
    let held = synthetic(8, 2);
    let full0 = {
        let m = train(Variant::Full, &data, 0);
        evaluate(&m, &held, 8).unwrap()
    };
    let full = train(Variant::Full, &data, 150);
    let prev = train(Variant::PreviousWork, &data, 150);
    let (tf, tp) = (
        evaluate(&full, &held, 8).unwrap(),
        evaluate(&prev, &held, 8).unwrap(),
    );
    eprintln!("untrained {full0:?}\nfull {tf:?}\nprevious {tp:?}");
    assert!(tf.l_s < 0.95 * full0.l_s, "L_S {} -> {}", full0.l_s, tf.l_s);
    assert!(
        tf.l_s < 0.5 * tp.l_s,
        "L_S: full {} vs previous work {}",
        tf.l_s,
        tp.l_s
    );
    assert!(tf.l_ev < full0.l_ev && tf.l_ea < full0.l_ea && tf.l_m < full0.l_m);
    assert!(
        tf.l_ev < tp.l_ev && tf.l_ea < tp.l_ea,
        "temporal terms: full {tf:?} previous {tp:?}"
    );
    assert!(tf.l_n < tp.l_n, "variable output size");
}

/// `NetConfig::weights` counts exactly what the network registers (model.json is checked
/// against model.safetensors with it), for the paper's network and a scaled one.
#[test]
fn the_weight_count_is_what_the_network_holds() {
    for cfg in [
        NetConfig::paper(3, 6, 64, 8, Variant::Full),
        small(32, Variant::PreviousWork),
    ] {
        let vm = VarMap::new();
        UpsampleNet::new(&vm, &cfg, 1).unwrap();
        let held: usize = vm
            .all_vars()
            .iter()
            .map(|v| v.as_tensor().elem_count())
            .sum();
        assert_eq!(cfg.weights(), held as f64);
    }
}

#[test]
fn a_model_scales_its_patches_to_the_sequence_spacing() {
    use super::run::{patch_scale, PatchScale};
    let data = synthetic(4, 1);
    let mut m = train(Variant::Full, &data, 0).json;
    let seq = std::path::Path::new("lo");
    // a model without its training spacing: its radius and Δt as they are
    let same = PatchScale {
        scale: 1.0,
        radius: 1.0,
        dt: data.dt,
    };
    assert_eq!(patch_scale(&m, seq, 0.37, None).unwrap(), same);
    // trained at s_m = 0.25 with R = 1 (4 spacings): at s = 1, R = 4 and Δt·√4
    m.spacing = Some(0.25);
    let p = patch_scale(&m, seq, 1.0, None).unwrap();
    assert!(
        (p.scale - 4.0).abs() < 1e-12 && (p.radius - 4.0).abs() < 1e-6,
        "{p:?}"
    );
    assert!((p.dt - 2.0 * data.dt).abs() < 1e-7, "{p:?}");
    let p = patch_scale(&m, seq, 0.125, None).unwrap();
    assert!((p.radius - 0.5).abs() < 1e-6 && (p.dt - data.dt / 2f32.sqrt()).abs() < 1e-7);
    // beyond 1/4-8x: refused with the reason, naming the sequence, unless the radius is given
    for s in [2.01, 0.06] {
        let e = patch_scale(&m, seq, s, None).unwrap_err().to_string();
        assert!(
            e.starts_with("lo: particle spacing") && e.contains("training spacing 0.25"),
            "{e}"
        );
        assert!(e.contains(&format!("--radius {:.4}", 4.0 * s)), "{e}");
        let p = patch_scale(&m, seq, s, Some(4.0 * s as f32)).unwrap();
        assert!((p.scale - s / 0.25).abs() < 1e-9, "{p:?}");
    }
    // an explicit radius: within 25% of 4 spacings kept, else refused with the one to give
    assert_eq!(patch_scale(&m, seq, 0.5, Some(2.2)).unwrap().radius, 2.2);
    let e = patch_scale(&m, seq, 0.5, Some(1.0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2.00 input spacings") && e.contains("4.00") && e.contains("2.0000"),
        "{e}"
    );
}

/// `run`'s fields at generated points: velocity, density and pressure each from its own input
/// column (rho before p), with p absent when the input has none.
#[test]
fn generated_points_take_the_input_fields_in_their_own_columns() {
    use crate::points::patch::Tracked;
    let s = 0.1f32;
    let pos: Vec<[f32; 3]> = (0..1000)
        .map(|i| {
            [
                (i % 10) as f32 * s,
                ((i / 10) % 10) as f32 * s,
                (i / 100) as f32 * s,
            ]
        })
        .collect();
    let vel: Vec<[f32; 3]> = pos.iter().map(|x| [1.0, -2.0, 0.5 + x[2]]).collect();
    let mut fr = Tracked::new(pos.clone(), vel, None).unwrap();
    fr.rho = Some(vec![1000.0; pos.len()]);
    fr.p = Some(vec![7.0; pos.len()]);
    // inside the lattice, where the z-linear velocity component is averaged symmetrically
    let q = vec![[0.45, 0.45, 0.45], [0.5, 0.42, 0.4]];
    let (v, rho, p) = super::run::input_fields(&fr, &[0, 0], &q, 2.0 * s);
    for (i, x) in q.iter().enumerate() {
        assert!(
            (v[i][0] - 1.0).abs() < 1e-5 && (v[i][1] + 2.0).abs() < 1e-5,
            "{:?}",
            v[i]
        );
        assert!((v[i][2] - (0.5 + x[2])).abs() < 0.01, "{:?} at {x:?}", v[i]);
    }
    assert_eq!(rho.unwrap(), vec![1000.0; 2]);
    assert_eq!(p.unwrap(), vec![7.0; 2]);
    fr.rho = None;
    let (_, rho, p) = super::run::input_fields(&fr, &[0, 0], &q, 2.0 * s);
    assert!(rho.is_none());
    assert_eq!(
        p.unwrap(),
        vec![7.0; 2],
        "p in the first scalar column when rho is absent"
    );
}
