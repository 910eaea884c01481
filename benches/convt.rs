//! The N-d transposed convolution custom op in the defo-train issue's 4D setting:
//! 32·5^4 → 16·10^4 → 4·20^4 (kernel 4, stride 2), forward + backward through candle.
//! Reference named in the issue: a composition of one matmul plus index_add in candle,
//! measured at ~1 s forward + backward on this machine type.
//!
//!     cargo bench --bench convt

use candle_core::{Device, Tensor, Var};
use liquid::nn::convt::ConvTranspose;
use std::time::Instant;

fn var(n: usize, shape: &[usize], seed: u64) -> Var {
    let mut s = seed;
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.1
        })
        .collect();
    Var::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The reference: the same transposed convolution from candle ops (one matmul, then the valid
/// (input, tap) rows gathered and index_add-ed onto their output voxels), autograd by candle.
fn composed(c: &ConvTranspose, x: &Tensor, w: &Tensor) -> Tensor {
    let d = c.input.len();
    let nin: usize = c.input.iter().product();
    let out = c.output();
    let nout: usize = out.iter().product();
    let taps = c.kernel.pow(d as u32);
    // x [1, C_in, …] → [N_in, C_in]; w [C_in, C_out, K^D] → [C_in, K^D·C_out]
    let xm = x.reshape((c.c_in, nin)).unwrap().t().unwrap();
    let wm = w
        .transpose(1, 2)
        .unwrap()
        .reshape((c.c_in, taps * c.c_out))
        .unwrap();
    let p = xm
        .matmul(&wm)
        .unwrap()
        .reshape((nin * taps, c.c_out))
        .unwrap();
    let (mut rows, mut dest) = (Vec::new(), Vec::new());
    for xi in 0..nin {
        let mut r = xi;
        let idx: Vec<usize> = c
            .input
            .iter()
            .map(|&n| {
                let v = r % n;
                r /= n;
                v
            })
            .collect();
        for k in 0..taps {
            let mut kr = k;
            let (mut lin, mut stride, mut ok) = (0usize, 1usize, true);
            for a in 0..d {
                let ka = kr % c.kernel;
                kr /= c.kernel;
                let y = (idx[a] * c.stride + ka) as isize - c.padding as isize;
                if y < 0 || y as usize >= out[a] {
                    ok = false;
                    break;
                }
                lin += y as usize * stride;
                stride *= out[a];
            }
            if ok {
                rows.push((xi * taps + k) as u32);
                dest.push(lin as u32);
            }
        }
    }
    let rows = Tensor::from_vec(rows.clone(), rows.len(), &Device::Cpu).unwrap();
    let dest = Tensor::from_vec(dest.clone(), dest.len(), &Device::Cpu).unwrap();
    let src = p.index_select(&rows, 0).unwrap();
    let y = Tensor::zeros((nout, c.c_out), candle_core::DType::F32, &Device::Cpu).unwrap();
    let y = y.index_add(&dest, &src, 0).unwrap();
    let mut shape = vec![1, c.c_out];
    shape.extend(out.iter().rev());
    y.t().unwrap().contiguous().unwrap().reshape(shape).unwrap()
}

/// A 4D transposed convolution of the networks' shape: kernel 4, stride 2, padding 1.
fn layer(n: usize, c_in: usize, c_out: usize) -> ConvTranspose {
    ConvTranspose {
        input: vec![n; 4],
        c_in,
        c_out,
        kernel: 4,
        stride: 2,
        padding: 1,
    }
}

/// The median time of `reps` runs of `f`, and its last result.
fn timed(reps: usize, f: impl Fn() -> f64) -> (f64, f64) {
    let mut times = Vec::new();
    let mut last = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        last = f();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[reps / 2], last)
}

fn main() {
    let c1 = layer(5, 32, 16);
    let c2 = layer(10, 16, 4);
    let x = var(32 * 625, &[1, 32, 5, 5, 5, 5], 1);
    let w1 = var(32 * 16 * 256, &[32, 16, 256], 2);
    let w2 = var(16 * 4 * 256, &[16, 4, 256], 3);
    let run = |custom: bool| {
        let (h, y);
        if custom {
            h = c1
                .apply(x.as_tensor(), w1.as_tensor())
                .unwrap()
                .relu()
                .unwrap();
            y = c2.apply(&h, w2.as_tensor()).unwrap();
        } else {
            h = composed(&c1, x.as_tensor(), w1.as_tensor()).relu().unwrap();
            y = composed(&c2, &h, w2.as_tensor());
        }
        let loss = y.sqr().unwrap().sum_all().unwrap();
        let g = loss.backward().unwrap();
        let gw = g
            .get(w1.as_tensor())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        loss.to_scalar::<f32>().unwrap() as f64 + gw.to_scalar::<f32>().unwrap() as f64
    };
    let (t, a) = timed(5, || run(true));
    let (r, b) = timed(5, || run(false));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "4D transposed convolutions 32·5^4 → 16·10^4 → 4·20^4, forward + backward, {cores} cores"
    );
    println!();
    println!("| implementation | seconds (median of 5) | ratio to the reference |");
    println!("|---|---|---|");
    println!(
        "| nn::convt custom op (rayon forward/backward) | {t:.3} | {:.3} |",
        t / r
    );
    println!("| candle ops: matmul + index_select + index_add (reference) | {r:.3} | 1 |");
    println!("(loss + |∂L/∂w1|² agree: {a:.6e} vs {b:.6e})");

    // inference: defo-train generate's deformation network for one α (32·3^4 → 16·6^4 →
    // 4·12^4), forward only, median of 31
    let g1 = layer(3, 32, 16);
    let g2 = layer(6, 16, 4);
    // ReLU'd activations: about half zero, as in the network
    let xg = var(32 * 81, &[1, 32, 3, 3, 3, 3], 4)
        .as_tensor()
        .relu()
        .unwrap();
    let (v1, v2) = (
        var(32 * 16 * 256, &[32, 16, 256], 5),
        var(16 * 4 * 256, &[16, 4, 256], 6),
    );
    let forward = |custom: bool| {
        let y = if custom {
            let h = g1.apply(&xg, v1.as_tensor()).unwrap().relu().unwrap();
            g2.apply(&h, v2.as_tensor()).unwrap()
        } else {
            let h = composed(&g1, &xg, v1.as_tensor()).relu().unwrap();
            composed(&g2, &h, v2.as_tensor())
        };
        y.sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64
    };
    let ((tf, yf), (rf, yr)) = (timed(31, || forward(true)), timed(31, || forward(false)));
    println!();
    println!("generate's deformation network 32·3^4 → 16·6^4 → 4·12^4, forward only, batch 1");
    println!();
    println!("| implementation | ms (median of 31) | ratio to the reference |");
    println!("|---|---|---|");
    println!("| nn::convt custom op | {:.2} | {:.3} |", 1e3 * tf, tf / rf);
    println!(
        "| candle ops: matmul + index_select + index_add (reference) | {:.2} | 1 |",
        1e3 * rf
    );
    println!("(outputs agree: {yf:.6e} vs {yr:.6e})");
}
