//! I/O throughput for a 1M-point 3D frame (pos, vel, rho, p: 32 MB of float32) in NPZ, binary
//! PLY and VTP, against numpy's `np.savez` / `np.load` of the same arrays in the same run.
//!
//!     cargo bench --bench io            # or: make bench-io
//!
//! Prints a Markdown table for BENCHMARKS.md. Each figure is the median of 9 runs; files go to
//! a temporary directory. numpy's read touches every array (`np.load` alone is lazy).

use liquid::io::frame::{read_frame, write_frame};
use liquid::Particles;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

const N: usize = 1_000_000;
const RUNS: usize = 9;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time<F: FnMut()>(mut f: F) -> f64 {
    let mut t = Vec::new();
    for _ in 0..RUNS {
        let s = Instant::now();
        f();
        t.push(s.elapsed().as_secs_f64());
    }
    median(t)
}

fn frame() -> Particles<3> {
    let mut s = 12345u64;
    let mut r = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let pos = (0..N).map(|_| [r(), r(), r()]).collect();
    let vel = (0..N).map(|_| [r() - 0.5, r() - 0.5, r() - 0.5]).collect();
    let rho = Some((0..N).map(|_| 1000.0 + r()).collect());
    let p = Some((0..N).map(|_| r() * 100.0).collect());
    Particles {
        pos,
        vel,
        rho,
        p,
        id: None,
        source: None,
        branch: None,
        patch: None,
    }
}

const NUMPY: &str = r#"
import sys, time, numpy as np
d, n, runs = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(0)
a = dict(pos=rng.random((n, 3), dtype=np.float32), vel=rng.random((n, 3), dtype=np.float32),
         rho=rng.random(n, dtype=np.float32), p=rng.random(n, dtype=np.float32))
def med(f):
    t = []
    for _ in range(runs):
        s = time.perf_counter(); f(); t.append(time.perf_counter() - s)
    return sorted(t)[len(t) // 2]
path = d + "/np.npz"
w = med(lambda: np.savez(path, **a))
def load():
    with np.load(path) as z:
        for k in z.files:
            z[k].sum()
r = med(load)
print(w, r)
"#;

fn main() {
    let dir = std::env::temp_dir().join(format!("liquid-bench-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = frame();
    let np = Command::new("python3")
        .args([
            "-c",
            NUMPY,
            dir.to_str().unwrap(),
            &N.to_string(),
            &RUNS.to_string(),
        ])
        .output()
        .expect("python3 with numpy is needed for the reference");
    assert!(
        np.status.success(),
        "numpy reference failed: {}",
        String::from_utf8_lossy(&np.stderr)
    );
    let s = String::from_utf8_lossy(&np.stdout);
    let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
    let (np_w, np_r) = (v[0], v[1]);

    let bench = |name: &str, ext: &str| -> (String, f64, f64, u64) {
        let path = dir.join(format!("frame.{ext}"));
        let w = time(|| write_frame(&path, &p).unwrap());
        let r = time(|| {
            std::hint::black_box(read_frame(&path).unwrap());
        });
        (
            name.to_string(),
            w,
            r,
            std::fs::metadata(&path).unwrap().len(),
        )
    };
    let rows = [
        bench("NPZ (ours)", "npz"),
        bench("PLY binary (ours)", "ply"),
    ];
    let vtp_path = dir.join("frame.vtp");
    let vtp_w = time(|| write_frame(&vtp_path, &p).unwrap());
    let vtp_r = time(|| {
        std::hint::black_box(liquid::io::vtk::read_vtp(&vtp_path).unwrap());
    });
    let vtp_size = std::fs::metadata(&vtp_path).unwrap().len();
    let np_size = std::fs::metadata(dir.join("np.npz")).unwrap().len();

    println!(
        "1M-point 3D frame (pos, vel, rho, p; float32), median of {RUNS}, {} cores",
        cores()
    );
    println!();
    println!("| format | write s | read s | write / numpy savez | read / numpy load | size MB |");
    println!("|---|---|---|---|---|---|");
    println!(
        "| numpy np.savez / np.load (reference) | {np_w:.3} | {np_r:.3} | 1.00 | 1.00 | {:.1} |",
        mb(np_size)
    );
    for (name, w, r, size) in rows {
        println!(
            "| {name} | {w:.3} | {r:.3} | {:.2} | {:.2} | {:.1} |",
            w / np_w,
            r / np_r,
            mb(size)
        );
    }
    println!(
        "| VTP (ours, vtkio) | {vtp_w:.3} | {vtp_r:.3} | {:.2} | {:.2} | {:.1} |",
        vtp_w / np_w,
        vtp_r / np_r,
        mb(vtp_size)
    );
    let _ = std::fs::remove_dir_all(Path::new(&dir));
}

fn mb(b: u64) -> f64 {
    b as f64 / 1e6
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
