//! EMD assignment: the auction algorithm at the paper's 3D n_max (10,240 points) and its gap to
//! the exact optimum (Hungarian method) at n = 2,000, in the same run; Chamfer for 1M vs 1M.
//!
//!     cargo bench --bench emd

use liquid::points::emd::{assignment_cost, emd_assignment_auction, emd_assignment_exact};
use std::time::Instant;

fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut s = seed;
    let mut r = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    // a patch-like cloud: points in the unit ball, two clouds with different samples
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let p = [2.0 * r() - 1.0, 2.0 * r() - 1.0, 2.0 * r() - 1.0];
        if p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= 1.0 {
            out.push(p);
        }
    }
    out
}

fn main() {
    let eps = 1e-3;
    let (a, b) = (cloud(2000, 1), cloud(2000, 2));
    let t = Instant::now();
    let exact = assignment_cost(&a, &b, &emd_assignment_exact(&a, &b));
    let t_exact = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let au = assignment_cost(&a, &b, &emd_assignment_auction(&a, &b, eps));
    let t_au = t.elapsed().as_secs_f64();
    let (a, b) = (cloud(10240, 3), cloud(10240, 4));
    let t = Instant::now();
    let big = assignment_cost(&a, &b, &emd_assignment_auction(&a, &b, eps));
    let t_big = t.elapsed().as_secs_f64();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("EMD (mean squared matched distance), unit-ball clouds, {cores} cores, auction eps_rel = {eps}");
    println!();
    println!("| n | method | seconds | EMD | gap to exact |");
    println!("|---|---|---|---|---|");
    println!("| 2000 | exact (Hungarian, reference) | {t_exact:.3} | {exact:.6} | 0 |");
    println!(
        "| 2000 | auction | {t_au:.3} | {au:.6} | {:.3}% |",
        100.0 * (au / exact - 1.0)
    );
    println!("| 10240 | auction | {t_big:.3} | {big:.6} | – |");
    // Chamfer distance of 1M against 1M points (kd-tree nearest neighbours both ways)
    let (a, b) = (cloud(1_000_000, 5), cloud(1_000_000, 6));
    let t = Instant::now();
    let m = liquid::metrics::point_metrics(&a[..10], &b[..10], eps); // warm-up of the code path
    std::hint::black_box(m);
    let ab = liquid::metrics::nearest_sq(&a, &b);
    let ba = liquid::metrics::nearest_sq(&b, &a);
    let chamfer = ab.iter().map(|x| x.sqrt()).sum::<f64>() / 1e6
        + ba.iter().map(|x| x.sqrt()).sum::<f64>() / 1e6;
    println!();
    println!(
        "Chamfer, 1M vs 1M points: {:.3} s (value {chamfer:.6})",
        t.elapsed().as_secs_f64()
    );
}
