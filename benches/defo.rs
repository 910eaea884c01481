//! Paper A's deformation stage at the paper's 4D size: `apply` (alignment of 3 deformations,
//! v_sum/v_inv, the forward advection of v_fin, and the advection of a 40^4 SDF by a 20^4
//! deformation) against a straightforward implementation through `Grid::sample_into` in the same
//! run; and `flow` between two 40^4 SDFs (time and loss reduction).
//!
//!     cargo bench --bench defo
//!
//! `DEFO_BENCH_APPLY_ONLY=1` skips the flow;
//! `DEFO_BENCH_PROFILE=align|set|vfin|advect|refine|refine-smooth|two-pass|two-pass-smooth|fused|fused-smooth`
//! only loops that phase 300
//! times and prints its time (for `perf record` and A/B runs of two builds); with
//! `DEFO_BENCH_MODEL=DIR` on a `defo-train fit` model's ψ0 and aligned deformations (real
//! flows, e.g. `demo-out/paper-a-4d/model` from `make paper-a-4d`), whose `refine` phases then
//! use a refinement field on the model's grid with displacements up to
//! `DEFO_BENCH_W_AMP` ψ0 cells (default 1).

use liquid::defo::flow::{optical_flow, scaled_dims, FlowParams};
use liquid::defo::{advect_sdf, align, align_into, fused_into, refine_into, Deformer, Refinement};
use liquid::io::grid::read_grid;
use liquid::metrics::sdf_l2;
use liquid::Grid;
use std::time::Instant;

/// A drop of radius r moving from c0 with velocity v over t ∈ [0, 1] (a 4D SDF on [0, 1]^4).
fn drop4(n: usize, c0: [f64; 3], v: [f64; 3], r: f64) -> Grid<4> {
    let h = 1.0 / (n - 1) as f64;
    Grid::from_fn([n; 4], [0.0; 4], [h; 4], |p| {
        let d: f64 = (0..3)
            .map(|a| (p[a] - c0[a] - v[a] * p[3]).powi(2))
            .sum::<f64>()
            .sqrt();
        (d - r) as f32
    })
    .unwrap()
}

fn smooth_field(n: usize, k: f64, amp: f64) -> Grid<4> {
    let h = 1.0 / (n - 1) as f64;
    Grid::from_fn_comps([n; 4], [0.0; 4], [h; 4], 4, |p, o| {
        for a in 0..4 {
            let s = (k * p[(a + 1) % 4] + a as f64).sin() * (k * p[(a + 2) % 4]).cos();
            o[a] = (amp * s) as f32;
        }
    })
    .unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The same steps written plainly: per-node `Grid::sample_into` (f64, bounds-clamped), a
/// forward push without the fill plan's reuse, no resampler.
fn straightforward(psi0: &Grid<4>, us: &[Grid<4>], beta: &[f32]) -> Grid<4> {
    let n = us.len();
    let mut ustar = vec![us[n - 1].clone()];
    let mut sum = us[n - 1].clone();
    for u in us[..n - 1].iter().rev() {
        let mut out = u.zeros_like(4);
        let mut v = [0f32; 4];
        for lin in 0..u.num_nodes() {
            let x = u.position(u.unlinear(lin));
            let s = sum.node(u.unlinear(lin)).to_vec();
            let p: [f64; 4] = std::array::from_fn(|a| x[a] - s[a] as f64);
            u.sample_into(p, &mut v);
            out.data_mut()[lin * 4..lin * 4 + 4].copy_from_slice(&v);
        }
        for (a, b) in sum.data_mut().iter_mut().zip(out.data()) {
            *a += b;
        }
        ustar.push(out);
    }
    ustar.reverse();
    let g = &ustar[0];
    let m = g.num_nodes();
    let (mut num, mut den) = (vec![0f64; m * 4], vec![0f64; m]);
    for lin in 0..m {
        let idx = g.unlinear(lin);
        let x = g.position(idx);
        let mut vs = [0f64; 4];
        let mut vi = [0f64; 4];
        for (u, &b) in ustar.iter().zip(beta) {
            for a in 0..4 {
                vs[a] += b as f64 * u.node(idx)[a] as f64;
                vi[a] -= (1.0 - b as f64) * u.node(idx)[a] as f64;
            }
        }
        let q = g.continuous_index(std::array::from_fn(|a| x[a] + vi[a]));
        let base: [f64; 4] = std::array::from_fn(|a| q[a].floor());
        for c in 0..16 {
            let mut w = 1.0;
            let mut t = [0usize; 4];
            let mut inside = true;
            for a in 0..4 {
                let bit = (c >> a) & 1;
                let i = base[a] as i64 + bit as i64;
                let f = q[a] - base[a];
                w *= if bit == 1 { f } else { 1.0 - f };
                inside &= i >= 0 && (i as usize) < g.dims()[a];
                t[a] = i.max(0) as usize;
            }
            if inside && w > 0.0 {
                let l = g.linear(t);
                den[l] += w;
                for a in 0..4 {
                    num[l * 4 + a] += w * vs[a];
                }
            }
        }
    }
    let mut vfin = g.zeros_like(4);
    for l in 0..m {
        if den[l] > 1e-6 {
            for a in 0..4 {
                vfin.data_mut()[l * 4 + a] = (num[l * 4 + a] / den[l]) as f32;
            }
        }
    }
    let mut out = psi0.zeros_like(1);
    let mut v = [0f32; 4];
    for lin in 0..psi0.num_nodes() {
        let x = psi0.position(psi0.unlinear(lin));
        vfin.sample_into(x, &mut v);
        // ψ0 extrapolated with slope ±1 outside the box, as the method requires
        let p: [f64; 4] = std::array::from_fn(|a| x[a] - v[a] as f64);
        let (lo, hi) = (psi0.origin(), psi0.max_corner());
        let pc: [f64; 4] = std::array::from_fn(|a| p[a].clamp(lo[a], hi[a]));
        let d = (0..4).map(|a| (p[a] - pc[a]).powi(2)).sum::<f64>().sqrt() as f32;
        let s = psi0.sample(pc);
        out.data_mut()[lin] = s + d.copysign(s);
    }
    out
}

fn main() {
    let only_apply = std::env::var("DEFO_BENCH_APPLY_ONLY").is_ok();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let psi0 = drop4(40, [0.3, 0.6, 0.3], [0.0, -0.3, 0.0], 0.15);
    let us: Vec<Grid<4>> = (0..3)
        .map(|i| smooth_field(20, 3.0 + i as f64, 0.05))
        .collect();
    let beta = [0.5f32, 0.8, 0.3];

    // DEFO_BENCH_PROFILE=align|...|fused-smooth: only that phase, 300 times (for `perf record`)
    if let Ok(phase) = std::env::var("DEFO_BENCH_PROFILE") {
        // DEFO_BENCH_MODEL=DIR: a defo-train model's ψ0 and aligned deformations instead
        let (psi0, us, ustar) = match std::env::var_os("DEFO_BENCH_MODEL") {
            Some(dir) => {
                let dir = std::path::PathBuf::from(dir);
                let read = |name: &str| {
                    let f = read_grid(&dir.join(name)).expect("model grid");
                    f.grid.as_dim::<4>().expect("a 4D model").clone()
                };
                let ustar: Vec<Grid<4>> = (1..)
                    .map(|i| dir.join(format!("ustar_{i}.npz")))
                    .take_while(|p| p.exists())
                    .map(|p| read(p.file_name().unwrap().to_str().unwrap()))
                    .collect();
                (read("psi0.npz"), ustar.clone(), ustar)
            }
            None => (psi0.clone(), us.clone(), align(&us).unwrap()),
        };
        let beta = &beta[..ustar.len()];
        let mut d = Deformer::new(psi0.clone(), ustar).unwrap();
        let (mut al, mut scratch) = (Vec::new(), Vec::new());
        let mut out = psi0.zeros_like(1);
        let mut out2 = psi0.zeros_like(1);
        d.set_beta(beta).unwrap();
        // the refinement field: 10^4 over [0, 1]^4, or the model's grid over its ψ0 (model.json's
        // cell sizes) with displacements up to one ψ0 cell
        let w = match std::env::var_os("DEFO_BENCH_MODEL") {
            None => smooth_field(10, 4.0, 0.03),
            Some(dir) => {
                let json = std::fs::read_to_string(std::path::Path::new(&dir).join("model.json"))
                    .expect("model.json");
                let json: serde_json::Value = serde_json::from_str(&json).expect("model.json");
                let cell: Vec<f64> = serde_json::from_value(json["net"]["cell"].clone()).unwrap();
                let (lo, hi) = (psi0.origin(), psi0.max_corner());
                let dims: [usize; 4] =
                    std::array::from_fn(|a| ((hi[a] - lo[a]) / cell[a]).round() as usize + 1);
                let amp = psi0.spacing()[0]
                    * std::env::var("DEFO_BENCH_W_AMP").map_or(1.0, |v| v.parse::<f64>().unwrap());
                let h: [f64; 4] = std::array::from_fn(|a| (hi[a] - lo[a]) / (dims[a] - 1) as f64);
                Grid::from_fn_comps(dims, lo, h, 4, |p, o| {
                    for a in 0..4 {
                        o[a] = (amp * (5.0 * p[(a + 1) % 4] + a as f64).sin()) as f32;
                    }
                })
                .unwrap()
            }
        };
        let vgrid = d.vfin_grid();
        let t = Instant::now();
        for _ in 0..300 {
            match phase.as_str() {
                "two-pass" => {
                    d.advect(out.data_mut());
                    refine_into(&psi0, &w, &mut out2, Refinement::Constant).unwrap()
                }
                "two-pass-smooth" => {
                    d.advect(out.data_mut());
                    refine_into(&psi0, &w, &mut out2, Refinement::Smooth).unwrap()
                }
                "fused" => {
                    fused_into(&psi0, d.vfin(), &vgrid, &w, Refinement::Constant, &mut out).unwrap()
                }
                "fused-smooth" => {
                    fused_into(&psi0, d.vfin(), &vgrid, &w, Refinement::Smooth, &mut out).unwrap()
                }
                "align" => align_into(&us, &mut al, &mut scratch).unwrap(),
                "set" => d.set_beta(beta).unwrap(),
                "vfin" => d.set_vfin(beta).unwrap(),
                "advect" => d.advect(out.data_mut()),
                "refine" => refine_into(&psi0, &w, &mut out, Refinement::Constant).unwrap(),
                "refine-smooth" => refine_into(&psi0, &w, &mut out, Refinement::Smooth).unwrap(),
                other => {
                    panic!(
                        "DEFO_BENCH_PROFILE is align, set, vfin, advect, refine, refine-smooth, two-pass, two-pass-smooth, fused or fused-smooth, not {other:?}"
                    )
                }
            }
        }
        println!("{phase}: {:.2} ms each", t.elapsed().as_secs_f64() / 0.3);
        return;
    }

    // ours: align + Deformer (v_sum, v_inv, forward advection, advection), buffers reused
    let mut times = Vec::new();
    let mut times_assembly = Vec::new();
    let (mut times_align, mut times_set) = (Vec::new(), Vec::new());
    let mut times_step = Vec::new();
    let mut out = psi0.zeros_like(1);
    let mut d = Deformer::new(psi0.clone(), align(&us).unwrap()).unwrap();
    let (mut al, mut scratch) = (Vec::new(), Vec::new());
    for _ in 0..(if only_apply { 60 } else { 15 }) {
        let t = Instant::now();
        align_into(&us, &mut al, &mut scratch).unwrap();
        let t_align = t.elapsed().as_secs_f64();
        let ta = Instant::now();
        d.set_beta(&beta).unwrap();
        let t_set = ta.elapsed().as_secs_f64();
        d.advect(out.data_mut());
        times.push(t.elapsed().as_secs_f64());
        times_step.push(ta.elapsed().as_secs_f64());
        times_assembly.push(t_align + t_set);
        times_align.push(t_align);
        times_set.push(t_set);
        std::hint::black_box(&al);
    }
    let ours = median(times);
    let assembly = median(times_assembly);
    let t = Instant::now();
    let plain = straightforward(&psi0, &us, &beta);
    let t_plain = t.elapsed().as_secs_f64();
    // away from the sides, where the straightforward version has no fill-in
    let diff = (0..psi0.num_nodes())
        .filter(|&l| psi0.unlinear(l).iter().all(|&i| (4..36).contains(&i)))
        .map(|l| (out.data()[l] - plain.data()[l]).abs())
        .fold(0f32, f32::max);

    println!("Paper A deformation stage, {cores} cores (release)");
    println!();
    println!("| step | ours (ms) | straightforward (ms) | ratio ours / straightforward | goal |");
    println!("|---|---|---|---|---|");
    println!(
        "| apply: align 3 × 20^4 + v_fin + advect 40^4 | {:.1} | {:.1} | {:.3} | < 20 ms |",
        1e3 * ours,
        1e3 * t_plain,
        ours / t_plain
    );
    println!(
        "| apply as the command runs it (deformations aligned by `align`): v_fin + advect 40^4 | {:.1} | | | < 20 ms |",
        1e3 * median(times_step)
    );
    println!(
        "| of which alignment + v_fin assembly | {:.1} | | | (phone: 21.5 ms) |",
        1e3 * assembly
    );
    println!(
        "| of which alignment alone (once per data set in practice) | {:.1} | | | |",
        1e3 * median(times_align)
    );
    println!(
        "| of which v_sum, v_inv and the forward advection of v_fin | {:.1} | | | |",
        1e3 * median(times_set)
    );
    println!(
        "(largest difference between the two results, 4 nodes or more from the sides: {diff:.2e})"
    );

    if only_apply {
        return;
    }
    // flow between two 40^4 SDFs: the drop moved by (0.1, 0, 0.05) and falling faster
    let a = psi0.clone();
    let b = drop4(40, [0.4, 0.6, 0.35], [0.0, -0.4, 0.0], 0.15);
    for res in [20, 40] {
        let dims = scaled_dims(a.dims(), res);
        let t = Instant::now();
        let (u, levels) = optical_flow(&a, &b, dims, &FlowParams::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        let w = Some(0.05);
        let before = sdf_l2(&a, &b, w);
        let after = sdf_l2(&advect_sdf(&a, &u, 1.0), &b, w);
        let cg: usize = levels.iter().map(|l| l.cg_iterations).sum();
        println!(
            "| flow 40^4 -> 40^4, deformation {res}^4 | {:.2} s | tanh loss {before:.1} -> {after:.1} ({:.1}% of before) | {} levels, {cg} CG iterations |",
            secs,
            100.0 * after / before,
            levels.len()
        );
    }
}
