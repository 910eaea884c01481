//! numpy loads what we write and we load what numpy writes (scripts/npy_interop.py).
//! Needs python3 with numpy; `make test` sets LIQUID_REQUIRE_NUMPY=1 so that a missing numpy
//! fails instead of skipping.
use super::{have, ramp_f32, required, workdir};
use liquid::io::frame::{read_frame, write_frame};
use liquid::io::grid::{read_grid, write_grid};
use liquid::io::npy::{read_npy, AnyArray, NpzIn};
use liquid::{AnyGrid, Cloud, Grid, Particles};
use ndarray::ArrayD;
use std::process::Command;

fn python_with_numpy() -> bool {
    let ok = have("python3", &["-c", "import numpy"]);
    if !ok {
        assert!(
            !required("LIQUID_REQUIRE_NUMPY"),
            "python3 with numpy is required (LIQUID_REQUIRE_NUMPY=1)"
        );
        eprintln!("skipping numpy interop: python3 with numpy not found");
    }
    ok
}

fn script(mode: &str, dir: &std::path::Path) {
    let s = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/npy_interop.py");
    let out = Command::new("python3")
        .arg(s)
        .arg(mode)
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "npy_interop.py {mode} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn ramp_i(n: usize) -> Vec<i64> {
    (0..n as i64).map(|k| -k).collect()
}

#[test]
fn numpy_reads_our_files() {
    if !python_with_numpy() {
        return;
    }
    let d = workdir("np-read");
    let n = 7;
    let pos3: Vec<[f32; 3]> = (0..n)
        .map(|i| [0.25 * i as f32, 0.5 * i as f32, 0.75 * i as f32])
        .collect();
    let v = ramp_f32(n * 3);
    let p3 = Particles {
        pos: pos3.clone(),
        vel: v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
        rho: Some(ramp_f32(n)),
        p: Some(ramp_f32(n)),
        id: Some(ramp_i(n)),
        source: Some(ramp_i(n)),
        branch: None,
        patch: None,
    };
    write_frame(&d.join("rust_frame3.npz"), &p3).unwrap();
    write_frame(
        &d.join("rust_frame2.npz"),
        &Particles::at_rest(pos3.iter().map(|x| [x[0], x[1]]).collect()),
    )
    .unwrap();
    let g = Grid::<3>::from_vec(
        [6, 5, 4],
        [0.5, -1.0, 2.0],
        [0.1, 0.2, 0.3],
        3,
        ramp_f32(360),
    )
    .unwrap();
    write_grid(&d.join("rust_grid3v.npz"), &g, Some(&[0.25, 0.75])).unwrap();
    let i32a = ArrayD::from_shape_vec(vec![3, 4], (0..12).map(|k: i32| -k).collect()).unwrap();
    liquid::io::npy::write_npy(&d.join("rust_i32.npy"), &AnyArray::I32(i32a)).unwrap();
    let f64a =
        ArrayD::from_shape_vec(vec![2, 3, 4], (0..24).map(|k| 0.5 * k as f64).collect()).unwrap();
    liquid::io::npy::write_npy(&d.join("rust_f64.npy"), &AnyArray::F64(f64a)).unwrap();
    script("check", &d);
}

#[test]
fn we_read_numpy_files() {
    if !python_with_numpy() {
        return;
    }
    let d = workdir("np-write");
    script("write", &d);
    let ramp =
        |shape: &[usize]| ArrayD::from_shape_vec(shape, ramp_f32(shape.iter().product())).unwrap();
    assert_eq!(
        read_npy(&d.join("c_f32.npy")).unwrap(),
        AnyArray::F32(ramp(&[4, 3]))
    );
    // Fortran order: converted to C order, values by index unchanged
    let f = read_npy(&d.join("fortran_f64.npy")).unwrap().into_f64();
    assert!(f.is_standard_layout());
    assert_eq!(f.shape(), &[3, 5]);
    for i in 0..3 {
        for j in 0..5 {
            assert_eq!(f[[i, j]], (10 * i + j) as f64);
        }
    }
    // big-endian: read correctly (byte-swapped), not rejected
    assert_eq!(
        read_npy(&d.join("big_f32.npy")).unwrap(),
        AnyArray::F32(ramp(&[6, 2]))
    );
    let big = read_npy(&d.join("big_i64.npy")).unwrap();
    assert_eq!(
        big,
        AnyArray::I64(ArrayD::from_shape_vec(vec![7], ramp_i(7)).unwrap())
    );
    let msg = read_npy(&d.join("u8.npy")).unwrap_err().to_string();
    assert!(
        msg.ends_with(
            "u8.npy: array has dtype uint8, expected float32, float64, int16, int32 or int64"
        ),
        "{msg}"
    );
    for name in ["frame.npz", "frame_compressed.npz"] {
        let c = read_frame(&d.join(name)).unwrap();
        let Cloud::D3(p) = c else {
            panic!("3D frame expected")
        };
        assert_eq!(p.len(), 5);
        assert_eq!(p.pos[4], [1.0, 2.0, 3.0]);
        assert_eq!(p.vel[1], [1.5, 2.0, 2.5]);
        assert_eq!(p.rho.as_deref(), Some(&ramp_f32(5)[..]));
        assert_eq!(p.id.as_deref(), Some(&ramp_i(5)[..]));
        assert!(p.p.is_none());
    }
    let g = read_grid(&d.join("grid4.npz")).unwrap();
    let AnyGrid::D4(g) = g.grid else {
        panic!("4D grid expected")
    };
    assert_eq!(g.dims(), [6, 5, 4, 3]);
    assert_eq!(g.spacing(), [0.1, 0.2, 0.3, 0.4]);
    // numpy's values[t, z, y, x] = 0.5 · flat index
    assert_eq!(
        g.get([5, 4, 3, 2], 0),
        0.5 * (((2 * 4 + 3) * 5 + 4) * 6 + 5) as f32
    );
    let z = NpzIn::open(&d.join("frame.npz")).unwrap();
    assert_eq!(z.names(), &["pos", "vel", "rho", "id"]);
    assert_eq!(z.read("id").unwrap().dtype(), "int64");
}
