//! OpenVDB outputs (`--vdb`, `-o NAME.vdb`), read by OpenVDB's own reader (Debian's
//! python3-openvdb, scripts/vdb_check.py) and, where it is installed, imported by Blender as a
//! volume and meshed (scripts/blender_vdb.py). pyopenvdb is required under
//! LIQUID_REQUIRE_OPENVDB=1, Blender under LIQUID_REQUIRE_BLENDER=1 (as .ci/run sets both).
use super::{have, required, run_tool, workdir};
use liquid::io::frame::write_frame;
use liquid::io::sequence::{Meta, SequenceWriter};
use liquid::{AnyGrid, Particles};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(name)
}

/// A Python that imports pyopenvdb (Debian's lives in /usr/bin/python3, which a pyenv
/// `python3` on PATH may hide).
fn openvdb_python() -> Option<&'static str> {
    let found = ["/usr/bin/python3", "python3"].into_iter().find(|py| {
        Command::new(py)
            .args(["-c", "import pyopenvdb"])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if found.is_none() {
        assert!(
            !required("LIQUID_REQUIRE_OPENVDB"),
            "pyopenvdb is required (LIQUID_REQUIRE_OPENVDB=1): apt-get install python3-openvdb"
        );
        eprintln!("skipping the OpenVDB check: no python3 with pyopenvdb");
    }
    found
}

/// scripts/vdb_check.py's report on `vdb` against the grid `npz` (time node `t` of a 4D one).
fn check(py: &str, vdb: &Path, npz: &Path, t: Option<usize>) -> Value {
    let mut c = Command::new(py);
    c.arg(script("vdb_check.py")).arg(vdb).arg(npz).arg("1000");
    if let Some(t) = t {
        c.arg(t.to_string());
    }
    let out = c.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "vdb_check.py {}: {text}{}",
        vdb.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

/// OpenVDB read `vdb` as our grid: one level set named "surface" whose 1,000 random voxels
/// equal the .npz (φ in the band, ±background with φ's sign outside it), background 3 voxels,
/// the transform origin + h·ijk, active exactly in the band.
fn assert_same(r: &Value, h: f64) {
    assert_eq!(r["grids"], 1, "{r}");
    assert_eq!(r["name"], "surface", "{r}");
    assert_eq!(r["class"], "level set", "{r}");
    assert_eq!(r["bad"], 0, "voxels that differ: {r}");
    let bg = r["background"].as_f64().unwrap();
    assert!(
        (bg - 3.0 * h).abs() < 1e-6 * h,
        "background {bg} vs 3h = {}",
        3.0 * h
    );
    for v in r["voxel_size"].as_array().unwrap() {
        assert!((v.as_f64().unwrap() - h).abs() < 1e-12, "{r}");
    }
    assert!(r["world_error"].as_f64().unwrap() < 1e-9, "{r}");
    assert_eq!(r["active"], r["band"], "{r}");
    assert!(r["active"].as_u64().unwrap() > 500, "a real band: {r}");
}

fn ball(c: [f32; 3], r: f32) -> Particles<3> {
    Particles::at_rest(liquid::testutil::lattice_ball(c, r, 0.04, 0.5, 3))
}

#[test]
fn sdf_from_particles_writes_level_sets_that_openvdb_reads_exactly() {
    let d = workdir("vdb-frame");
    write_frame(&d.join("ball.npz"), &ball([0.5, 0.45, 0.5], 0.25)).unwrap();
    let grid = ["--res", "50", "--bounds", "0,0,0,1,1,1", "-q"];
    let with = |extra: &[&str]| {
        let mut a = vec!["ball.npz"];
        a.extend_from_slice(extra);
        a.extend_from_slice(&grid);
        run_tool("sdf-from-particles", &d, &a)
    };
    let out = with(&["-o", "sdf.npz", "--vdb", "sdf.vdb"]);
    super::ok_json(&out);
    // -o NAME.vdb writes only the level set, and the same bytes (the UUID follows the content)
    let out = with(&["-o", "only.vdb"]);
    super::ok_json(&out);
    assert!(!d.join("only.npz").exists());
    assert_eq!(
        std::fs::read(d.join("sdf.vdb")).unwrap(),
        std::fs::read(d.join("only.vdb")).unwrap()
    );
    // the narrow band (--sparse) goes out as a level set too
    let out = with(&["-o", "band.npz", "--sparse", "--vdb", "band.vdb"]);
    super::ok_json(&out);
    let Some(py) = openvdb_python() else { return };
    let out = Command::new(py)
        .arg(script("vdb_check.py"))
        .arg(d.join("band.vdb"))
        .arg("-")
        .output()
        .unwrap();
    let band: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(band["class"], "level set", "{band}");
    let r = check(py, &d.join("sdf.vdb"), &d.join("sdf.npz"), None);
    // the same surface: the band's active voxels within 10% of the dense grid's
    let (a, b) = (
        band["active"].as_f64().unwrap(),
        r["active"].as_f64().unwrap(),
    );
    assert!(
        (a - b).abs() < 0.1 * b,
        "sparse {a} vs dense {b} active voxels"
    );
    assert_same(&r, 0.02);
    assert!(r["creator"]
        .as_str()
        .unwrap()
        .contains("sdf-from-particles"));
    // the box of the liquid's nodes; the zero crossings lie within a cell of it
    let g = liquid::io::grid::read_grid(&d.join("sdf.npz"))
        .unwrap()
        .grid;
    let AnyGrid::D3(g) = g else {
        panic!("a 3D grid")
    };
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    let (n, o, h) = (g.dims(), g.origin(), g.spacing());
    for (i, &v) in g.data().iter().enumerate() {
        if v < 0.0 {
            let ijk = [i % n[0], i / n[0] % n[1], i / (n[0] * n[1])];
            for a in 0..3 {
                let x = o[a] + h[a] * ijk[a] as f64;
                lo[a] = lo[a].min(x);
                hi[a] = hi[a].max(x);
            }
        }
    }
    blender_imports(&d.join("sdf.vdb"), lo, hi, 0.02);
}

/// Blender imports `vdb` as a volume with the float grid "surface", and its Volume to Mesh
/// modifier makes a surface just outside the liquid's nodes' box [lo, hi].
fn blender_imports(vdb: &Path, lo: [f64; 3], hi: [f64; 3], h: f64) {
    if !have("blender", &["--version"]) {
        assert!(
            !required("LIQUID_REQUIRE_BLENDER"),
            "Blender is required (LIQUID_REQUIRE_BLENDER=1)"
        );
        eprintln!("skipping the Blender import: no blender");
        return;
    }
    let out = Command::new("blender")
        .args(["-b", "--factory-startup", "--python"])
        .arg(script("blender_vdb.py"))
        .arg("--")
        .arg(vdb)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("BLENDER_VDB "))
        .unwrap_or_else(|| {
            panic!(
                "blender printed no result: {text}{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    let r: Value = serde_json::from_str(line).unwrap();
    assert_eq!(r["grids"], serde_json::json!([["surface", "FLOAT"]]), "{r}");
    assert!(r["vertices"].as_u64().unwrap() > 200, "{r}");
    for a in 0..3 {
        let (l, u) = (
            r["bbox"][0][a].as_f64().unwrap(),
            r["bbox"][1][a].as_f64().unwrap(),
        );
        // the zero crossings lie between the liquid's last node and the next: [lo − h, lo] and
        // [hi, hi + h]; Blender's mesh sits half a voxel further along +x, +y, +z (measured:
        // Blender takes index coordinates as voxel corners, OpenVDB as voxel centres)
        let (l, u) = (l - 0.5 * h, u - 0.5 * h);
        let eps = 1e-3 * h;
        assert!(
            l >= lo[a] - h - eps && l <= lo[a] + eps,
            "axis {a}: {r} vs {lo:?}"
        );
        assert!(
            u >= hi[a] - eps && u <= hi[a] + h + eps,
            "axis {a}: {r} vs {hi:?}"
        );
    }
}

#[test]
fn space_time_grids_and_sequences_become_numbered_series() {
    let d = workdir("vdb-series");
    let meta = Meta::new("test", 3, 0.1, 0.04, vec![0.0; 3], vec![1.0; 3]);
    let mut w = SequenceWriter::create(&d.join("run"), meta, false).unwrap();
    for k in 0..4 {
        w.write(k, &ball([0.3 + 0.1 * k as f32, 0.5, 0.5], 0.2))
            .unwrap();
    }
    std::fs::create_dir(d.join("vdb")).unwrap();
    let grid = ["--res", "25", "--bounds", "0,0,0,1,1,1", "-q"];
    let go = |extra: &[&str]| {
        let mut a = vec!["run"];
        a.extend_from_slice(extra);
        a.extend_from_slice(&grid);
        let out = run_tool("sdf-from-particles", &d, &a);
        super::ok_json(&out);
    };
    go(&["--stack", "-o", "st.npz", "--vdb", "vdb/st.vdb"]);
    go(&["-o", "frames", "--vdb", "vdb/f.vdb"]);
    for k in 1..=4 {
        assert!(
            d.join(format!("vdb/st.{k:04}.vdb")).is_file(),
            "time node {k}"
        );
        assert!(d.join(format!("vdb/f.{k:04}.vdb")).is_file(), "frame {k}");
    }
    assert!(!d.join("vdb/st.0005.vdb").exists() && !d.join("vdb/st.vdb").exists());
    // frame 3 (0-based 2) of the series is node 2 of the stacked grid and frame 2's own grid
    assert_eq!(
        std::fs::read(d.join("vdb/st.0003.vdb")).unwrap(),
        std::fs::read(d.join("vdb/f.0003.vdb")).unwrap()
    );
    let Some(py) = openvdb_python() else { return };
    assert_same(
        &check(py, &d.join("vdb/st.0003.vdb"), &d.join("st.npz"), Some(2)),
        0.04,
    );
    assert_same(
        &check(
            py,
            &d.join("vdb/f.0004.vdb"),
            &d.join("frames/sdf_00003.npz"),
            None,
        ),
        0.04,
    );
}

#[test]
fn generate_writes_a_4d_model_s_sdf_as_one_level_set_per_time_node() {
    let d = workdir("vdb-generate");
    let model = super::test_serve::model();
    let out = run_tool(
        "defo-train",
        &d,
        &[
            "generate",
            "--model",
            model.to_str().unwrap(),
            "--alpha",
            "0.3,0.6",
            "-o",
            "g.npz",
            "--vdb",
            "g.vdb",
            "-q",
        ],
    );
    super::ok_json(&out);
    let nodes = (1..=6)
        .filter(|k| d.join(format!("g.{k:04}.vdb")).is_file())
        .count();
    assert_eq!(nodes, 6, "one file per time node");
    let Some(py) = openvdb_python() else { return };
    assert_same(
        &check(py, &d.join("g.0004.vdb"), &d.join("g.npz"), Some(3)),
        1.0 / 23.0,
    );
}

#[test]
fn vdb_outputs_refuse_2d_grids_and_other_names_with_one_line_and_no_files() {
    let d = workdir("vdb-bad");
    let flat: Vec<[f32; 2]> = liquid::testutil::lattice_ball([0.5, 0.5], 0.2, 0.04, 0.5, 3);
    write_frame(&d.join("flat.npz"), &Particles::at_rest(flat)).unwrap();
    write_frame(&d.join("ball.npz"), &ball([0.5; 3], 0.2)).unwrap();
    let before = super::snapshot(&d);
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "flat.npz", "-o", "sdf.npz", "--vdb", "flat.vdb", "--res", "20",
        ],
    );
    super::fails_with("sdf-from-particles", &out, 1, "OpenVDB grids are 3D");
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "ball.npz", "-o", "sdf.npz", "--vdb", "ball.npy", "--res", "20",
        ],
    );
    super::fails_with("sdf-from-particles", &out, 2, "must end in .vdb");
    assert_eq!(super::snapshot(&d), before, "no file written");
}
