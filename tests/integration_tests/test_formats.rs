//! Round trips for every format and dtype, and clear errors for bad input.
use super::{ramp_f32, workdir};
use liquid::io::frame::{read_frame, write_frame};
use liquid::io::grid::{read_grid, write_grid, write_grid_vtk};
use liquid::io::npy::{AnyArray, NpzOut};
use liquid::io::sequence::{list_frames, Meta, Sequence, SequenceWriter};
use liquid::io::vtk::{read_pvd, read_vti, read_vtp, ArrayData};
use liquid::{AnyGrid, Cloud, Grid, Particles};
use std::path::Path;

fn sample_particles<const D: usize>(n: usize, full: bool) -> Particles<D> {
    let pos = (0..n)
        .map(|i| std::array::from_fn(|a| i as f32 * (a + 1) as f32 * 0.25))
        .collect();
    let v = ramp_f32(n * D);
    let vel = v.chunks(D).map(|c| std::array::from_fn(|a| c[a])).collect();
    let mut p = Particles {
        pos,
        vel,
        ..Default::default()
    };
    if full {
        p.rho = Some(ramp_f32(n));
        p.p = Some(ramp_f32(n).iter().map(|x| -x).collect());
        p.id = Some((0..n as i64).map(|k| -k).collect());
        p.source = Some((0..n as i64).map(|k| -k).collect());
    }
    p
}

#[test]
fn frame_npz_round_trip_2d_3d() {
    let d = workdir("frame-npz");
    let p3 = sample_particles::<3>(11, true);
    write_frame(&d.join("a.npz"), &p3).unwrap();
    assert_eq!(read_frame(&d.join("a.npz")).unwrap(), Cloud::D3(p3));
    let p2 = sample_particles::<2>(9, false);
    write_frame(&d.join("b.npz"), &p2).unwrap();
    assert_eq!(read_frame(&d.join("b.npz")).unwrap(), Cloud::D2(p2));
}

#[test]
fn frame_ply_round_trip_binary_and_ascii() {
    let d = workdir("frame-ply");
    // PLY carries x y z vx vy vz rho p and the int properties id and source
    let mut p3 = sample_particles::<3>(13, true);
    write_frame(&d.join("a.ply"), &p3).unwrap();
    let bytes = std::fs::read(d.join("a.ply")).unwrap();
    assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    let head = String::from_utf8_lossy(&bytes[..400]).to_string();
    assert!(
        head.contains("property int id\nproperty int source\n"),
        "{head}"
    );
    assert_eq!(read_frame(&d.join("a.ply")).unwrap(), Cloud::D3(p3.clone()));
    liquid::io::ply::write_ply(&d.join("b.ply"), &p3, true).unwrap();
    let text = std::fs::read_to_string(d.join("b.ply")).unwrap();
    assert!(text.starts_with("ply\nformat ascii 1.0\n"), "{text}");
    assert_eq!(read_frame(&d.join("b.ply")).unwrap(), Cloud::D3(p3.clone()));
    // an id beyond PLY's 32-bit int is refused, naming the file
    p3.id.as_mut().unwrap()[3] = 1 << 40;
    let e = liquid::io::ply::write_ply(&d.join("big.ply"), &p3, false).unwrap_err();
    assert!(
        e.to_string()
            .contains("big.ply: 'id' value 1099511627776 does not fit"),
        "{e}"
    );
    assert!(!d.join("big.ply").exists());
    // 2D clouds are written with z = 0 and come back as 2D
    let p2 = sample_particles::<2>(5, false);
    write_frame(&d.join("c.ply"), &p2).unwrap();
    assert_eq!(read_frame(&d.join("c.ply")).unwrap(), Cloud::D2(p2));
    // a flat z = 0 cloud without that comment (written elsewhere) is not taken for 3D silently
    let flat = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    std::fs::write(d.join("flat.ply"), flat).unwrap();
    let e = read_frame(&d.join("flat.ply")).unwrap_err().to_string();
    assert!(
        e.contains("flat.ply: every vertex has z = 0") && e.contains("liquid-dim 2"),
        "{e}"
    );
}

#[test]
fn frame_vtp_has_points_verts_and_arrays() {
    let d = workdir("frame-vtp");
    let p2 = sample_particles::<2>(6, true);
    write_frame(&d.join("a.vtp"), &p2).unwrap();
    let v = read_vtp(&d.join("a.vtp")).unwrap();
    assert_eq!(v.points.len(), 6);
    assert_eq!(
        v.verts, 6,
        "one verts cell per point or ParaView draws nothing"
    );
    assert_eq!(v.points[3], [0.75, 1.5, 0.0]);
    let names: Vec<_> = v
        .arrays
        .iter()
        .map(|a| (a.name.as_str(), a.ncomp))
        .collect();
    assert_eq!(
        names,
        [
            ("velocity", 3),
            ("density", 1),
            ("pressure", 1),
            ("id", 1),
            ("source", 1)
        ]
    );
    assert_eq!(
        v.arrays[0].data.to_f64()[..6],
        [0.0, 0.5, 0.0, 1.0, 1.5, 0.0]
    );
    assert_eq!(
        v.arrays[3].data,
        ArrayData::I64(vec![0, -1, -2, -3, -4, -5])
    );
}

fn ramp_grid<const D: usize>(dims: [usize; D], ncomp: usize) -> Grid<D> {
    let n = dims.iter().product::<usize>() * ncomp;
    let origin = std::array::from_fn(|a| a as f64 * 0.5 - 1.0);
    let spacing = std::array::from_fn(|a| 0.1 * (a + 1) as f64);
    Grid::from_vec(dims, origin, spacing, ncomp, ramp_f32(n)).unwrap()
}

#[test]
fn grid_npz_round_trip_2d_3d_4d_scalar_and_vector() {
    let d = workdir("grid-npz");
    let check = |g: AnyGrid, alpha: Option<Vec<f64>>| {
        let p = d.join("g.npz");
        liquid::with_grid!(&g, x => write_grid(&p, x, alpha.as_deref())).unwrap();
        let back = read_grid(&p).unwrap();
        assert_eq!(back.grid, g);
        assert_eq!(back.alpha, alpha);
    };
    check(AnyGrid::D2(ramp_grid([5, 4], 1)), None);
    check(AnyGrid::D2(ramp_grid([5, 4], 2)), Some(vec![0.5]));
    check(AnyGrid::D3(ramp_grid([3, 4, 5], 1)), Some(vec![0.1, 0.9]));
    check(AnyGrid::D3(ramp_grid([3, 4, 5], 3)), None);
    check(AnyGrid::D4(ramp_grid([3, 4, 2, 5], 1)), None);
    check(
        AnyGrid::D4(ramp_grid([3, 4, 2, 5], 4)),
        Some(vec![0.0, 1.0, 0.5]),
    );
}

#[test]
fn grid_values_layout_matches_contract() {
    // values[z, y, x] of a 3D grid: x fastest, as numpy sees it
    let d = workdir("grid-layout");
    let g = Grid::<3>::from_fn([4, 3, 2], [0.0; 3], [1.0; 3], |p| {
        (p[0] + 10.0 * p[1] + 100.0 * p[2]) as f32
    })
    .unwrap();
    write_grid(&d.join("g.npz"), &g, None).unwrap();
    let z = liquid::io::npy::NpzIn::open(&d.join("g.npz")).unwrap();
    let v = z.read("values").unwrap();
    assert_eq!(v.shape(), &[2, 3, 4]);
    let v = v.into_f32();
    assert_eq!(v[[1, 2, 3]], 123.0);
}

#[test]
fn grid_vti_and_4d_series() {
    let d = workdir("grid-vtk");
    let g2 = ramp_grid([5, 4], 2);
    let path = write_grid_vtk(&d.join("v2"), &AnyGrid::D2(g2), "u").unwrap();
    let v = read_vti(&path).unwrap();
    assert_eq!(v.dims, [5, 4, 1]);
    assert_eq!(v.arrays[0].ncomp, 3, "2D vectors padded to 3 components");
    assert_eq!(
        v.arrays[0].data.to_f64()[..6],
        [0.0, 0.5, 0.0, 1.0, 1.5, 0.0]
    );
    assert!((v.origin[0] + 1.0).abs() < 1e-6 && (v.spacing[1] - 0.2).abs() < 1e-6);

    let g4 = ramp_grid([3, 4, 2, 5], 4);
    let pvd = write_grid_vtk(&d.join("u4"), &AnyGrid::D4(g4.clone()), "u").unwrap();
    assert_eq!(pvd, d.join("u4.pvd"));
    let entries = read_pvd(&pvd).unwrap();
    assert_eq!(entries.len(), 5);
    for (k, (t, file)) in entries.iter().enumerate() {
        assert!((t - (g4.origin()[3] + k as f64 * 0.4)).abs() < 1e-12);
        let v = read_vti(file).unwrap();
        assert_eq!(v.dims, [3, 4, 2]);
        let names: Vec<_> = v
            .arrays
            .iter()
            .map(|a| (a.name.as_str(), a.ncomp))
            .collect();
        assert_eq!(names, [("u", 3), ("u_t", 1)]);
        // node (1, 0, 0) of slice k: flat 4D index (k·24 + 1)·4 + c
        let base = ((k * 24 + 1) * 4) as f64 * 0.5;
        assert_eq!(
            v.arrays[0].data.to_f64()[3..6],
            [base, base + 0.5, base + 1.0]
        );
        assert_eq!(v.arrays[1].data.to_f64()[1], base + 1.5);
    }
}

fn meta(dim: usize) -> Meta {
    Meta::new("test", dim, 0.04, 0.01, vec![0.0; dim], vec![1.0; dim])
}

#[test]
fn sequence_round_trip_with_vtk() {
    let d = workdir("seq");
    let dir = d.join("run");
    let mut w = SequenceWriter::create(&dir, meta(2), true).unwrap();
    let frames: Vec<_> = (0..4)
        .map(|k| sample_particles::<2>(5 + k, k % 2 == 0))
        .collect();
    for (i, f) in frames.iter().enumerate() {
        w.write(i, f).unwrap();
    }
    let s = Sequence::open(&dir).unwrap();
    assert_eq!(s.len(), 4);
    assert_eq!(s.meta().dim, 2);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(s.read(i).unwrap(), Cloud::D2(f.clone()));
    }
    let pvd = read_pvd(&dir.join("frames.pvd")).unwrap();
    assert_eq!(pvd.len(), 4);
    assert!((pvd[3].0 - 0.12).abs() < 1e-12);
    assert_eq!(pvd[3].1, dir.join("frame_00003.vtp"));
    assert!(std::fs::read_to_string(dir.join("frames.pvd"))
        .unwrap()
        .contains("file=\"frame_00003.vtp\""));
}

fn err_of<T: std::fmt::Debug>(r: Result<T, liquid::io::IoError>) -> String {
    r.expect_err("expected an error").to_string()
}

fn assert_only(dir: &Path, names: &[&str]) {
    let mut found: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    found.sort();
    assert_eq!(found, names, "unexpected files in {}", dir.display());
}

#[test]
fn sequence_errors_gap_missing_meta_missing_dir_dim() {
    let d = workdir("seq-bad");
    let dir = d.join("run");
    let mut w = SequenceWriter::create(&dir, meta(3), false).unwrap();
    for i in [0, 1, 2, 4] {
        w.write(i, &sample_particles::<3>(3, false)).unwrap();
    }
    let msg = err_of(list_frames(&dir));
    assert!(msg.contains("frame_00003.npz is missing"), "{msg}");
    assert!(msg.contains("found 4 frames, numbers 0 to 4"), "{msg}");
    std::fs::remove_file(dir.join("frame_00004.npz")).unwrap();
    assert_eq!(list_frames(&dir).unwrap().len(), 3);
    // a 2D frame in a 3D sequence
    write_frame(
        &dir.join("frame_00003.npz"),
        &sample_particles::<2>(3, false),
    )
    .unwrap();
    let msg = err_of(Sequence::open(&dir).unwrap().read(3));
    assert!(
        msg.ends_with("frame_00003.npz: frame is 2D but meta.json says dim = 3"),
        "{msg}"
    );
    std::fs::remove_file(dir.join("meta.json")).unwrap();
    let msg = err_of(Sequence::open(&dir));
    assert!(
        msg.contains(
            "meta.json: missing: a sequence directory needs its meta.json; for data made elsewhere"
        ),
        "{msg}"
    );
    let msg = err_of(Sequence::open(&d.join("nope")));
    assert!(msg.ends_with("nope: no such directory"), "{msg}");
    let msg = err_of(list_frames(&d));
    assert!(msg.contains("no frame_NNNNN.npz (or .ply) files"), "{msg}");
    // an invalid meta.json is named with what is wrong
    std::fs::write(dir.join("meta.json"), r#"{"tool":"x","version":"0","dim":4,"dt_frame":0.1,"spacing":0.1,"domain_min":[0],"domain_max":[1]}"#).unwrap();
    let msg = err_of(Sequence::open(&dir));
    assert!(
        msg.ends_with("meta.json: 'dim' is 4, expected 2 or 3"),
        "{msg}"
    );
    std::fs::write(dir.join("meta.json"), "{ not json").unwrap();
    assert!(err_of(Sequence::open(&dir)).contains("meta.json: invalid JSON"));
}

fn npz_with(path: &Path, arrays: &[(&str, AnyArray)]) {
    let mut z = NpzOut::create(path, false).unwrap();
    for (n, a) in arrays {
        z.add(n, a).unwrap();
    }
    z.finish().unwrap();
}

fn f32a(shape: &[usize]) -> AnyArray {
    let n = shape.iter().product();
    AnyArray::F32(ndarray::ArrayD::from_shape_vec(shape, ramp_f32(n)).unwrap())
}

#[test]
fn bad_frames_give_one_line_errors() {
    let d = workdir("bad-frames");
    let frames = d.join("frames");
    std::fs::create_dir(&frames).unwrap();
    let p = frames.join("frame_00003.npz");
    npz_with(&p, &[("pos", f32a(&[120, 4]))]);
    let msg = err_of(read_frame(&p));
    assert!(
        msg.ends_with(
            "frames/frame_00003.npz: array 'pos' has shape [120, 4], expected [N, 2] or [N, 3]"
        ),
        "{msg}"
    );

    npz_with(&p, &[("pos", f32a(&[10, 3])), ("vel", f32a(&[9, 3]))]);
    assert!(err_of(read_frame(&p))
        .ends_with("array 'vel' has shape [9, 3], expected [10, 3] like 'pos'"));

    npz_with(&p, &[("pos", f32a(&[10, 3])), ("id", f32a(&[10]))]);
    assert!(
        err_of(read_frame(&p)).ends_with("array 'id' has dtype float32, expected int32 or int64")
    );

    let mut nan = ndarray::ArrayD::<f32>::zeros(ndarray::IxDyn(&[4, 2]));
    nan[[3, 1]] = f32::NAN;
    npz_with(&p, &[("pos", AnyArray::F32(nan))]);
    let msg = err_of(read_frame(&p));
    assert!(
        msg.ends_with("frame_00003.npz: 'pos' of particle 3 is not finite: [0.0, NaN]"),
        "{msg}"
    );

    npz_with(&p, &[("pos", f32a(&[0, 3]))]);
    assert!(err_of(read_frame(&p)).ends_with("frame_00003.npz: frame has no particles"));

    npz_with(&p, &[("vel", f32a(&[3, 3]))]);
    assert!(err_of(read_frame(&p)).ends_with("no array 'pos' (the file has: vel)"));

    // truncated archive and empty file
    npz_with(&p, &[("pos", f32a(&[100, 3]))]);
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let msg = err_of(read_frame(&p));
    assert!(
        msg.contains("frame_00003.npz: not a valid NPZ archive"),
        "{msg}"
    );
    std::fs::write(&p, b"").unwrap();
    assert!(err_of(read_frame(&p)).ends_with("frame_00003.npz: file is empty"));

    // NPY positions: truncated data, wrong shape
    let q = d.join("pos.npy");
    liquid::io::npy::write_npy(&q, &f32a(&[50, 3])).unwrap();
    let bytes = std::fs::read(&q).unwrap();
    std::fs::write(&q, &bytes[..bytes.len() - 7]).unwrap();
    assert!(err_of(read_frame(&q)).contains("pos.npy: file is truncated"));
    liquid::io::npy::write_npy(&q, &f32a(&[50])).unwrap();
    assert!(
        err_of(read_frame(&q)).ends_with("array 'pos' has shape [50], expected [N, 2] or [N, 3]")
    );
    // a header that claims 10^12 rows in a small file is an error before anything is
    // allocated (it was an allocation abort: issue 21.4), as .npy and inside an NPZ
    liquid::io::npy::write_npy(&q, &f32a(&[4, 2])).unwrap();
    let small = std::fs::read(&q).unwrap();
    // the header (bytes 10..10 + len) with the shape grown and as many padding spaces dropped
    let hlen = u16::from_le_bytes([small[8], small[9]]) as usize;
    let header = std::str::from_utf8(&small[10..10 + hlen]).unwrap();
    let grown = header.replacen("(4, 2)", "(1000000000000, 2)", 1);
    let extra = grown.len() - header.len();
    let grown = grown.replacen(&" ".repeat(extra + 1), " ", 1);
    assert_eq!(grown.len(), header.len());
    let lie = [&small[..10], grown.as_bytes(), &small[10 + hlen..]].concat();
    std::fs::write(&q, &lie).unwrap();
    let e = err_of(read_frame(&q));
    assert!(
        e.contains("pos.npy: the header's shape needs 8000000000000 bytes of data"),
        "{e}"
    );
    let z = d.join("lie.npz");
    {
        use std::io::Write;
        let mut w = zip::ZipWriter::new(std::fs::File::create(&z).unwrap());
        let o = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        w.start_file("pos.npy", o).unwrap();
        w.write_all(&lie).unwrap();
        w.finish().unwrap();
    }
    let e = err_of(read_frame(&z));
    assert!(
        e.contains("lie.npz: array 'pos': the header's shape needs"),
        "{e}"
    );

    // PLY: truncated binary body, missing file, unknown extension
    let r = d.join("a.ply");
    write_frame(&r, &sample_particles::<3>(20, true)).unwrap();
    let bytes = std::fs::read(&r).unwrap();
    std::fs::write(&r, &bytes[..bytes.len() - 30]).unwrap();
    assert!(
        err_of(read_frame(&r)).contains("a.ply: PLY"),
        "{}",
        err_of(read_frame(&r))
    );
    assert!(err_of(read_frame(&d.join("missing.npz")))
        .ends_with("missing.npz: no such file or directory"));
    assert!(err_of(read_frame(&d.join("x.csv"))).contains("unknown particle file type '.csv'"));
    for msg in [err_of(read_frame(&r)), err_of(read_frame(&p))] {
        assert_eq!(msg.lines().count(), 1, "{msg}");
    }
}

#[test]
fn bad_grids_are_rejected() {
    let d = workdir("bad-grids");
    let p = d.join("g.npz");
    let f64a =
        |v: Vec<f64>| AnyArray::F64(ndarray::ArrayD::from_shape_vec(vec![v.len()], v).unwrap());
    npz_with(
        &p,
        &[
            ("values", f32a(&[4, 5])),
            ("origin", f64a(vec![0.0; 3])),
            ("spacing", f64a(vec![1.0; 3])),
        ],
    );
    let msg = err_of(read_grid(&p));
    assert!(msg.ends_with("array 'values' has shape [4, 5], expected 3 axes (scalar) or 4 axes (vector), since 'origin' has 3 entries"), "{msg}");
    npz_with(
        &p,
        &[
            ("values", f32a(&[4, 5])),
            ("origin", f64a(vec![0.0; 2])),
            ("spacing", f64a(vec![1.0])),
        ],
    );
    assert!(err_of(read_grid(&p))
        .ends_with("array 'spacing' has shape [1], expected [2] like 'origin'"));
    npz_with(
        &p,
        &[
            ("values", f32a(&[4, 5])),
            ("origin", f64a(vec![0.0; 2])),
            ("spacing", f64a(vec![1.0, -1.0])),
        ],
    );
    assert!(err_of(read_grid(&p)).contains("spacing must be positive"));
    npz_with(
        &p,
        &[
            ("values", f32a(&[4, 5])),
            ("origin", f64a(vec![0.0; 5])),
            ("spacing", f64a(vec![1.0; 5])),
        ],
    );
    assert!(err_of(read_grid(&p))
        .contains("array 'origin' has shape [5], expected [D] with D = 2, 3 or 4"));
}

#[test]
fn failed_writes_leave_no_output() {
    let d = workdir("bad-writes");
    let p = sample_particles::<3>(4, false);
    // missing output directory
    let msg = err_of(write_frame(&d.join("no/such/dir/f.npz"), &p));
    assert!(msg.contains("does not exist"), "{msg}");
    // an inconsistent frame is refused before anything is written
    let mut bad = p.clone();
    bad.rho = Some(vec![1.0; 3]);
    let msg = err_of(write_frame(&d.join("f.npz"), &bad));
    assert!(
        msg.contains(
            "refusing to write an inconsistent frame: 'rho' has 3 entries but 'pos' has 4"
        ),
        "{msg}"
    );
    let mut nan = p.clone();
    nan.pos[2][1] = f32::NAN;
    assert!(err_of(write_frame(&d.join("f.npz"), &nan)).contains("not finite"));
    assert_only(&d, &[]);
    // an existing file is replaced only by a complete one
    write_frame(&d.join("f.npz"), &p).unwrap();
    assert!(write_frame(&d.join("f.npz"), &bad).is_err());
    assert_eq!(read_frame(&d.join("f.npz")).unwrap(), Cloud::D3(p));
    assert_only(&d, &["f.npz"]);
}
