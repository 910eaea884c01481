//! pc-upsample in the paper's 3D setting (appendix B widths, k_max 1280, r = 8, 32 neighbours per
//! group): patches of 900 real points (uniform in the unit ball, padded with −2), batch 4.
//! The ratio reference is scripts/bench_upsample_torch.py (the same network in PyTorch on CPU),
//! run on the same machine:
//!
//!     cargo bench --bench upsample
//!     python3 scripts/bench_upsample_torch.py
//!
//! UPSAMPLE_BENCH_REPS sets the repetitions (default 3), UPSAMPLE_BENCH_POINTS the real points
//! per patch (default 900; a patch of radius 3 input spacings holds about 120); UPSAMPLE_BENCH_STEP_ONLY=1 runs only the
//! training step (for a profiler).

use liquid::io::patches::PatchBatch;
use liquid::points::patch::PAD;
use liquid::points::upsample::loss::{LossWeights, Matching};
use liquid::points::upsample::run::{Model, ModelJson, Trainer};
use liquid::points::upsample::{Batch, NetConfig, Variant};
use std::time::Instant;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

struct Rng(u64);

impl Rng {
    fn f(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }

    fn ball(&mut self) -> [f32; 3] {
        loop {
            let p = [
                2.0 * self.f() - 1.0,
                2.0 * self.f() - 1.0,
                2.0 * self.f() - 1.0,
            ];
            if p.iter().map(|x| x * x).sum::<f32>() <= 1.0 {
                return p;
            }
        }
    }
}

fn main() {
    liquid::nn::keep_freed_memory();
    let reps: usize = std::env::var("UPSAMPLE_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let (k_max, n_max, r, b) = (1280, 10240, 8, 4);
    let k: usize = std::env::var("UPSAMPLE_BENCH_POINTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(900)
        .clamp(1, k_max);
    let mut rng = Rng(1);
    let mut pb = PatchBatch {
        dim: 3,
        frames: 3,
        k_max,
        n_max,
        features: 6,
        dt: 0.02,
        ..Default::default()
    };
    for _ in 0..b {
        let base: Vec<[f32; 3]> = (0..k).map(|_| rng.ball()).collect();
        let tgt: Vec<[f32; 3]> = (0..k * r).map(|_| rng.ball()).collect();
        for f in 0..3 {
            let s = 0.01 * (f as f32 - 1.0);
            let mut x = vec![PAD; k_max * 6];
            for (i, p) in base.iter().enumerate() {
                x[i * 6..i * 6 + 6].copy_from_slice(&[p[0] + s, p[1], p[2], 0.01, 0.0, 0.0]);
            }
            let mut y = vec![PAD; n_max * 3];
            for (i, p) in tgt.iter().enumerate() {
                y[i * 3..i * 3 + 3].copy_from_slice(&[p[0] + s, p[1], p[2]]);
            }
            pb.x.extend(x);
            pb.y.extend(y);
            pb.k.push(k as i32);
            pb.n.push((k * r) as i32);
            pb.center.extend([0.0; 3]);
            pb.center_vel.extend([0.0; 3]);
        }
        pb.radius.push(1.0);
        pb.frame.push(1);
    }
    let net = NetConfig::paper(3, 6, k_max, r, Variant::Full);
    let mut model = Model::new(ModelJson {
        format: "pc-upsample".into(),
        version: "bench".into(),
        net: net.clone(),
        loss: LossWeights {
            gamma: 5.0,
            mu: 5.0,
            nu: 0.001,
            temporal: true,
            mingling: true,
            matching: Matching::Bisect,
        },
        radius: 1.0,
        spacing: None,
        provenance: None,
        dt: 0.02,
        n_max,
        seed: 1,
        lr: 1e-3,
        decay: 0.0,
        batch: b,
        steps: 0,
        history: vec![],
    })
    .unwrap();
    // inference: frame t of each patch
    let stride = 3 * k_max * 6;
    let mut x = Vec::new();
    for p in 0..b {
        x.extend_from_slice(&pb.x[p * stride + k_max * 6..p * stride + 2 * k_max * 6]);
    }
    let step_only = std::env::var("UPSAMPLE_BENCH_STEP_ONLY").is_ok();
    let (mut t_plan, mut t_fwd) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..if step_only { 0 } else { reps } {
        let t = Instant::now();
        let batch = Batch::new(&net, x.clone());
        t_plan = t_plan.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let y = model.net.forward(&batch).unwrap();
        let _ = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        t_fwd = t_fwd.min(t.elapsed().as_secs_f64());
    }
    let inference = t_plan + t_fwd;
    let pts = (b * k * r) as f64;
    println!(
        "| inference, batch {b} (grouping + network) | {:.3} s | {:.0} points/s |",
        inference,
        pts / inference
    );
    println!("|   of which grouping (ball query, FPS, 3-NN) | {t_plan:.3} s | |");
    if std::env::var("UPSAMPLE_BENCH_INFER_ONLY").is_ok() {
        return;
    }
    if !step_only
    // the network alone on 4 patch-frames: forward, backward of Σ y·g (g fixed), Adam
    {
        use candle_nn::{AdamW, Optimizer, ParamsAdamW};
        let mut opt = AdamW::new(model.varmap.all_vars(), ParamsAdamW::default()).unwrap();
        let mut t_net = f64::INFINITY;
        for _ in 0..reps {
            let t = Instant::now();
            let batch = Batch::new(&net, x.clone());
            let y = model.net.forward(&batch).unwrap();
            let g = (y.ones_like().unwrap() * 0.01).unwrap();
            let grads = (y * g).unwrap().sum_all().unwrap().backward().unwrap();
            opt.step(&grads).unwrap();
            t_net = t_net.min(t.elapsed().as_secs_f64());
        }
        println!("| network step, batch {b} (forward, backward, Adam; as the PyTorch script) | {t_net:.3} s | |");
    }
    if std::env::var("UPSAMPLE_BENCH_DETAIL").is_ok() {
        let t = Instant::now();
        let batch = Batch::new(&net, pb.x.clone());
        let y = model.net.forward(&batch).unwrap();
        let _ = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        println!(
            "forward of 12 patch-frames {:.3} s",
            t.elapsed().as_secs_f64()
        );
        let t = Instant::now();
        liquid::points::upsample::run::evaluate(&model, &pb, b).unwrap();
        println!(
            "evaluate (forward + losses) {:.3} s",
            t.elapsed().as_secs_f64()
        );
    }
    let mut tr = Trainer::new(&model, 1e-3, 0.0).unwrap();
    let idx: Vec<usize> = (0..b).collect();
    let mut t_step = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        tr.step(&mut model, &pb, &idx).unwrap();
        t_step = t_step.min(t.elapsed().as_secs_f64());
    }
    println!("| training step, batch {b} × 3 frames (forward, losses, backward, Adam) | {t_step:.3} s | |");
}
