//! Issue 38 (reliability, round 3), one test per class of failure, through the binaries: frame
//! selections that pick nothing, commands that fail after writing part of their outputs (a
//! full disk), pair files whose counts contradict themselves, library panics on foreign files.
use super::test_pc_patch::write_moving_ball;
use super::{fails_with, ok_json, run_tool, snapshot, workdir};
use std::path::Path;

/// A low-res moving ball of 6 frames, a good decomposition and a good upsampled run of it, then
/// every tool that takes `--frames` asked for frames past the end: a usage error (exit 2) naming
/// the sequence, and every earlier output byte for byte as it was.
#[test]
fn a_frame_selection_that_picks_no_frame_is_a_usage_error_and_destroys_nothing() {
    let d = workdir("rel-frames");
    super::test_pc_upsample::setup_model(&d);
    write_moving_ball(&d.join("seq"), 6, 0.04, 0.02);
    let up = |a: &[&str]| run_tool("pc-upsample", &d, a);
    let pp = |a: &[&str]| run_tool("pc-patch", &d, a);
    ok_json(&up(&[
        "run", "--model", "model", "seq", "-o", "up", "-q", "--json",
    ]));
    ok_json(&pp(&["decompose", "seq", "-o", "dec", "-q", "--json"]));
    ok_json(&run_tool(
        "sdf-from-particles",
        &d,
        &["seq", "-o", "sdfs", "--res", "12", "-q"],
    ));
    let before = snapshot(&d);
    for sel in ["50:60", "6:", "6:9:2"] {
        let cases: Vec<(&str, Vec<&str>)> = vec![
            (
                "pc-upsample",
                vec![
                    "run", "--model", "model", "seq", "-o", "up", "--frames", sel,
                ],
            ),
            (
                "pc-upsample",
                vec![
                    "run",
                    "--model",
                    "model",
                    "seq",
                    "--patches",
                    "dec",
                    "-o",
                    "up",
                    "--frames",
                    sel,
                ],
            ),
            (
                "pc-patch",
                vec!["decompose", "seq", "-o", "dec", "--frames", sel],
            ),
            (
                "pc-patch",
                vec![
                    "pairs",
                    "seq",
                    "-o",
                    "pairs.npz",
                    "--factor",
                    "8",
                    "--frames",
                    sel,
                ],
            ),
            (
                "sdf-from-particles",
                vec!["seq", "-o", "sdfs", "--res", "12", "--frames", sel],
            ),
            (
                "sdf-from-particles",
                vec![
                    "seq", "--stack", "-o", "st.npz", "--res", "12", "--frames", sel,
                ],
            ),
            (
                "pc-upsample",
                vec![
                    "latent", "--model", "model", "seq", "-o", "lat.npy", "--frames", sel,
                ],
            ),
        ];
        for (tool, args) in cases {
            if args.contains(&"--patches") && sel.matches(':').count() == 2 {
                continue; // with a decomposition the step is its own (a usage error of its own)
            }
            let out = run_tool(tool, &d, &args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{tool} {args:?}: {err}");
            assert!(
                err.contains("selects no frame") || err.contains("no frame of the range"),
                "{tool} {args:?}: {err}"
            );
            assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        }
    }
    assert!(snapshot(&d) == before, "an output changed");
    // a B past the end stops at the end, as a slice does; --part needs --frames
    let out = up(&[
        "run", "--model", "model", "seq", "-o", "up2", "--frames", "3:60", "-q", "--json",
    ]);
    assert_eq!(ok_json(&out)["frames"], 3);
    let out = up(&[
        "run",
        "--model",
        "model",
        "seq",
        "--patches",
        "dec",
        "--part",
        "-o",
        "up3",
    ]);
    fails_with("pc-upsample", &out, 2, "--frames");
    assert!(!d.join("up3").exists());
}

/// A frame of 216 particles on a lattice.
fn write_cube(path: &Path) {
    let p: Vec<[f32; 3]> = (0..216)
        .map(|i| [(i % 6) as f32, ((i / 6) % 6) as f32, (i / 36) as f32])
        .map(|c| [0.3 + 0.04 * c[0], 0.3 + 0.04 * c[1], 0.3 + 0.04 * c[2]])
        .collect();
    liquid::io::frame::write_frame(path, &liquid::Particles::<3>::at_rest(p)).unwrap();
}

/// A command that writes a grid, its .vti and a mesh and fails on the last leaves none of them
/// (before: a complete-looking sdf.npz and .vti), and an earlier run's files as they were.
#[test]
fn a_command_that_fails_part_way_leaves_none_of_its_new_files() {
    let d = workdir("rel-group");
    write_cube(&d.join("f.npz"));
    // the mesh's name is taken by a directory: found only when the mesh is written, last
    std::fs::create_dir_all(d.join("mesh.vtp")).unwrap();
    let args = [
        "f.npz",
        "-o",
        "sdf.npz",
        "--res",
        "16",
        "--spacing",
        "0.04",
        "--vtk",
        "--mesh",
        "mesh.vtp",
    ];
    let out = run_tool("sdf-from-particles", &d, &args);
    fails_with("sdf-from-particles", &out, 1, "mesh.vtp: is a directory");
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        ["f.npz", "mesh.vtp"],
        "new files were left: {names:?}"
    );
    // an earlier good result stays as it was when a rerun fails
    std::fs::remove_dir(d.join("mesh.vtp")).unwrap();
    ok_json(&run_tool("sdf-from-particles", &d, &args));
    let good = snapshot(&d);
    std::fs::write(d.join("g.npz"), b"not a frame").unwrap();
    let mut bad = args.to_vec();
    bad[0] = "g.npz";
    assert_eq!(
        run_tool("sdf-from-particles", &d, &bad).status.code(),
        Some(1)
    );
    let mut now = snapshot(&d);
    now.remove("g.npz");
    assert!(now == good, "the earlier output changed");
}

/// Whether this process may mount a small tmpfs (root, outside a restricted container).
fn small_disk(dir: &Path, bytes: usize) -> Option<Unmount> {
    std::fs::create_dir_all(dir).unwrap();
    std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
        .arg(dir)
        .output()
        .is_ok_and(|o| o.status.success())
        .then(|| Unmount(dir.to_path_buf()))
}

/// Unmounts a [`small_disk`] when dropped (before its test's directory is removed).
struct Unmount(std::path::PathBuf);

impl Drop for Unmount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).output();
    }
}

/// On a full disk (a tmpfs too small for the outputs): exit 1, one line naming the real output
/// and saying "no space left on device" (before: the zip library's debug text first, the hidden
/// staging folder named), and no new file that looks valid.
#[test]
fn a_full_disk_is_one_line_naming_the_output_and_leaves_nothing() {
    let d = workdir("rel-full");
    let disk = d.join("disk");
    let Some(_mounted) = small_disk(&disk, 96 << 10) else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    write_cube(&d.join("f.npz"));
    write_moving_ball(&d.join("seq"), 4, 0.04, 0.02);
    let cases: Vec<(&str, Vec<&str>, &str)> = vec![
        (
            "sdf-from-particles",
            vec![
                "f.npz",
                "-o",
                "disk/sdf.npz",
                "--res",
                "40",
                "--spacing",
                "0.04",
                "--vtk",
                "--mesh",
                "disk/mesh.vtp",
            ],
            "disk/",
        ),
        (
            "sdf-from-particles",
            vec!["seq", "-o", "disk/sdfs", "--res", "40", "--vtk"],
            "disk/sdfs",
        ),
        (
            "sph-sim",
            vec![
                "--scene",
                "drop-3d",
                "--duration",
                "0.2",
                "--fps",
                "50",
                "-o",
                "disk/run",
            ],
            "disk/run",
        ),
    ];
    for (tool, args, names) in cases {
        let out = run_tool(tool, &d, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{tool}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{tool}: {err}");
        assert!(
            err.starts_with(&format!("{tool}: error: ")),
            "{tool}: {err}"
        );
        assert!(err.contains("no space left on device"), "{tool}: {err}");
        assert!(err.contains(names), "{tool}: names the output: {err}");
        assert!(
            !err.contains(".partial") && !err.contains(".tmp") && !err.contains("Zip"),
            "{err}"
        );
        if tool == "sdf-from-particles" {
            let left: Vec<_> = std::fs::read_dir(&disk)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            assert!(left.is_empty(), "{tool} left {left:?}");
        }
        // make room for the next case
        for e in std::fs::read_dir(&disk).unwrap() {
            let p = e.unwrap().path();
            let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
        }
    }
    let _ = std::process::Command::new("umount").arg(&disk).status();
}

/// A patch whose target count n differs between its three frames (issue 38.4: pc-upsample fit and
/// eval panicked in loss.rs, eval-metrics temporal accepted it) is refused by every reader.
#[test]
fn pair_files_whose_counts_differ_between_frames_are_refused_on_reading() {
    let d = workdir("rel-pairs");
    write_moving_ball(&d.join("hi"), 4, 0.02, 0.02);
    let args = "pairs hi --factor 8 --k-max 96 --n-max 768 -o pairs.npz -q";
    ok_json(&run_tool(
        "pc-patch",
        &d,
        &args.split(' ').collect::<Vec<_>>(),
    ));
    let mut b = liquid::io::patches::read_patch_batch(&d.join("pairs.npz")).unwrap();
    let t = b.frames;
    let n1 = b.n[1] as usize;
    assert!(n1 > 1);
    // frame 1 of patch 0 loses its last target (the row becomes padding, as a writer would)
    b.n[1] -= 1;
    let row = (t + 1) * b.n_max + n1 - 1;
    b.y[row * b.dim..(row + 1) * b.dim].fill(-2.0);
    liquid::io::patches::write_patch_batch(&d.join("bad.npz"), &b).unwrap();
    for (tool, args) in [
        (
            "pc-upsample",
            vec![
                "fit",
                "bad.npz",
                "-o",
                "m",
                "--epochs",
                "1",
                "--width-scale",
                "0.125",
            ],
        ),
        ("eval-metrics", vec!["temporal", "bad.npz", "pairs.npz"]),
        ("eval-metrics", vec!["temporal", "pairs.npz", "bad.npz"]),
    ] {
        let out = run_tool(tool, &d, &args);
        fails_with(
            tool,
            &out,
            1,
            "bad.npz: patch 0: 'n' differs between its frames",
        );
    }
    assert!(!d.join("m").exists());
}

/// A zlib-compressed XML PolyData (what ParaView writes by default), made by hand: imported
/// exactly; the same file cut short gives one line of ours, never a library's panic text.
#[test]
fn a_compressed_vtp_imports_and_a_cut_one_is_one_line() {
    let d = workdir("rel-zlib");
    // one block of three points, compressed with zlib, in the vtkZLibDataCompressor layout
    let raw: Vec<u8> = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut z, &raw).unwrap();
    let comp = z.finish().unwrap();
    let mut header = Vec::new();
    for v in [1u32, raw.len() as u32, raw.len() as u32, comp.len() as u32] {
        header.extend(v.to_le_bytes());
    }
    use base64::Engine;
    let enc = base64::engine::general_purpose::STANDARD;
    let data = format!("{}{}", enc.encode(&header), enc.encode(&comp));
    let xml = format!(
        r#"<?xml version="1.0"?>
<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt32" compressor="vtkZLibDataCompressor">
  <PolyData>
    <Piece NumberOfPoints="3" NumberOfVerts="0" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0">
      <Points>
        <DataArray type="Float32" NumberOfComponents="3" format="binary">{data}</DataArray>
      </Points>
    </Piece>
  </PolyData>
</VTKFile>
"#
    );
    std::fs::write(d.join("Fluid_0.vtp"), xml).unwrap();
    let out = run_tool(
        "sph-sim",
        &d,
        &[
            "import",
            "Fluid_0.vtp",
            "--fps",
            "50",
            "--spacing",
            "0.1",
            "-o",
            "seq",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "{err}");
    let liquid::particles::Cloud::D3(p) =
        liquid::io::frame::read_frame(&d.join("seq/frame_00000.npz")).unwrap()
    else {
        panic!("not 3D")
    };
    assert_eq!(
        p.pos,
        vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    );
    // the same file cut short: one line naming it
    let text = std::fs::read_to_string(d.join("Fluid_0.vtp")).unwrap();
    let cut = text.find("</DataArray>").unwrap() - 6;
    std::fs::write(d.join("Fluid_1.vtp"), &text[..cut]).unwrap();
    let out = run_tool(
        "sph-sim",
        &d,
        &[
            "import",
            "Fluid_1.vtp",
            "--fps",
            "50",
            "--spacing",
            "0.1",
            "-o",
            "seq1",
        ],
    );
    fails_with("sph-sim", &out, 1, "Fluid_1.vtp");
}

fn python(code: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new("python3")
        .arg("-c")
        .arg(code)
        .args(args)
        .output()
        .expect("python3 runs")
}

fn pysph(d: &Path, args: &[&str]) -> std::process::Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/pysph_to_sequence.py");
    std::process::Command::new("python3")
        .arg(script)
        .args(args)
        .current_dir(d)
        .output()
        .expect("python3 runs")
}

/// PySPH's .npz dumps keep their dictionaries pickled: the converter unpickles them with a
/// restricted unpickler (numpy arrays and containers only), so a dump holding a pickled
/// os.system is an error naming the file and runs nothing; real-shaped dumps (made here by
/// hand in PySPH's version-2 layout, no PySPH needed) still convert; NaN positions, --fps 0,
/// --spacing 0, negative --fps, a frame count past 100,000 and an existing output are errors
/// before anything is written.
#[test]
fn the_pysph_importer_runs_no_code_from_its_inputs_and_checks_its_numbers() {
    if !super::have("python3", &["-c", "import numpy"]) {
        eprintln!("skipped: python3 with numpy is not installed");
        return;
    }
    let d = workdir("rel-pysph");
    let make = r#"
import sys, os, numpy as np
out, evil = sys.argv[1], sys.argv[2]
os.makedirs(out)
x0 = np.array([0.0, 0.1, 0.2, 0.3]); y0 = np.zeros(4)
for i, t in enumerate([0.0, 0.02, 0.04]):
    arrays = {"x": x0 + t, "y": y0, "z": np.zeros(4), "u": np.ones(4), "v": np.zeros(4),
              "w": np.zeros(4), "rho": np.full(4, 1000.0), "p": np.zeros(4),
              "gid": np.arange(4, dtype=np.uint32)}
    particles = {"fluid": {"arrays": arrays, "constants": {}}}
    np.savez(os.path.join(out, f"db_{i * 40}.npz"), version=2,
             particles=np.array(particles, dtype=object),
             solver_data=np.array({"t": t, "dt": 1e-4, "count": i * 40}, dtype=object))
class Evil:
    def __reduce__(self):
        return (os.system, ("touch " + sys.argv[3],))
os.makedirs(evil)
for i in range(2):
    np.savez(os.path.join(evil, f"db_{i}.npz"), version=2,
             particles=np.array([Evil()], dtype=object),
             solver_data=np.array({"t": float(i)}, dtype=object))
"#;
    let marker = d.join("PWNED");
    let o = python(
        make,
        &[
            d.join("dumps").to_str().unwrap(),
            d.join("evil").to_str().unwrap(),
            marker.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // the malicious dump: refused, nothing ran, nothing written
    let o = pysph(&d, &["evil", "-o", "evil-seq"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("evil/db_0.npz") && err.contains("system"),
        "{err}"
    );
    assert!(!marker.exists(), "code from the dump ran");
    assert!(!d.join("evil-seq").exists());
    // the good dumps convert
    let o = pysph(&d, &["dumps", "-o", "seq", "--fps", "100"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let seq = liquid::io::sequence::Sequence::open(&d.join("seq")).unwrap();
    assert_eq!((seq.len(), seq.meta().dim), (5, 2));
    let liquid::Cloud::D2(p) = seq.read(1).unwrap() else {
        panic!("2D")
    };
    assert!((p.pos[1][0] - 0.11).abs() < 1e-6, "{:?}", p.pos[1]);
    // bad numbers and an existing output: errors, and nothing new on disk
    let before = snapshot(&d);
    for (args, what) in [
        (
            vec!["dumps", "-o", "s2", "--fps", "0"],
            "--fps must be a positive number",
        ),
        (
            vec!["dumps", "-o", "s2", "--fps", "-5"],
            "--fps must be a positive number",
        ),
        (
            vec!["dumps", "-o", "s2", "--spacing", "0"],
            "--spacing must be a positive number",
        ),
        (vec!["dumps", "-o", "s2", "--fps", "1e9"], "at most 100000"),
        (vec!["dumps", "-o", "seq"], "seq: exists"),
    ] {
        let o = pysph(&d, &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(what), "{args:?}: {err}");
    }
    let o = python(
        "import sys, numpy as np; f = sys.argv[1]; z = dict(np.load(f, allow_pickle=True)); \
         p = z['particles'].item(); p['fluid']['arrays']['x'][2] = np.nan; \
         z['particles'] = np.array(p, dtype=object); np.savez(f, **z)",
        &[d.join("dumps/db_40.npz").to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = pysph(&d, &["dumps", "-o", "s3"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("db_40.npz: 'x' of particle 2 is nan"),
        "{err}"
    );
    let mut now = snapshot(&d);
    now.remove("dumps/db_40.npz");
    let mut was = before;
    was.remove("dumps/db_40.npz");
    assert!(now == was, "files were left");
}

/// A legacy ASCII particle file of `n` points with extra POINT_DATA lines.
fn legacy_vtk(n: usize, point_data: &str) -> String {
    let pts: String = (0..n)
        .map(|i| format!("{} 0.1 0.1\n", 0.1 + 0.05 * i as f64))
        .collect();
    let cells: String = (0..n).map(|i| format!("1 {i}\n")).collect();
    format!(
        "# vtk DataFile Version 3.0\nparticles\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS {n} float\n{pts}CELLS {n} {}\n{cells}CELL_TYPES {n}\n{}POINT_DATA {n}\n{point_data}",
        2 * n,
        "1\n".repeat(n)
    )
}

/// sph-sim import used to drop a velocity of the wrong length silently (zero velocities),
/// import duplicate ids, and make extra frames of one file given twice or of `Fluid_2` beside
/// `Fluid_02`: each is an error naming the file; a missing velocity is a warning.
#[test]
fn sph_sim_import_refuses_what_it_used_to_drop_or_duplicate() {
    let d = workdir("rel-import");
    let good_vel = "VECTORS velocity float\n0 1 0\n0 1 0\n0 1 0\n";
    std::fs::write(d.join("Fluid_1.vtk"), legacy_vtk(3, good_vel)).unwrap();
    std::fs::write(d.join("Fluid_3.vtk"), legacy_vtk(3, good_vel)).unwrap();
    std::fs::write(d.join("Fluid_03.vtk"), legacy_vtk(3, good_vel)).unwrap();
    std::fs::write(
        d.join("short_4.vtk"),
        legacy_vtk(3, "FIELD FieldData 1\nvelocity 3 2 float\n0 1 0 0 1 0\n"),
    )
    .unwrap();
    std::fs::write(
        d.join("twod_5.vtk"),
        legacy_vtk(3, "FIELD FieldData 1\nvelocity 2 3 float\n0 1 0 1 0 1\n"),
    )
    .unwrap();
    std::fs::write(
        d.join("dup_6.vtk"),
        legacy_vtk(3, "SCALARS id int 1\nLOOKUP_TABLE default\n4 7 4\n"),
    )
    .unwrap();
    std::fs::write(d.join("novel_7.vtk"), legacy_vtk(3, "")).unwrap();
    let import = |files: &[&str]| {
        let mut a = vec!["import"];
        a.extend_from_slice(files);
        a.extend_from_slice(&["--fps", "50", "--spacing", "0.05", "-o", "seq"]);
        run_tool("sph-sim", &d, &a)
    };
    for (files, what) in [
        (
            vec!["Fluid_1.vtk", "short_4.vtk"],
            "short_4.vtk: array 'velocity' (the velocity) has 6 values",
        ),
        (
            vec!["Fluid_1.vtk", "twod_5.vtk"],
            "twod_5.vtk: array 'velocity' (the velocity) has 6 values of 2 component(s)",
        ),
        (
            vec!["Fluid_1.vtk", "dup_6.vtk"],
            "dup_6.vtk: particle id 4 appears more than once",
        ),
        (
            vec!["Fluid_1.vtk", "Fluid_1.vtk"],
            "Fluid_1.vtk: is given twice",
        ),
        (vec!["Fluid_1.vtk", "./Fluid_1.vtk"], "is given twice"),
        (
            vec!["Fluid_1.vtk", "Fluid_3.vtk", "Fluid_03.vtk"],
            "has the frame number 3 of",
        ),
    ] {
        let out = import(&files);
        fails_with("sph-sim", &out, 1, what);
        assert!(!d.join("seq").exists(), "{files:?}");
    }
    // no velocity array: imported with zero velocity, and said so once
    let out = import(&["Fluid_1.vtk", "novel_7.vtk"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("1 of 2 frames have no velocity array"),
        "{err}"
    );
}

/// Scene-file errors found while sampling name the file (five did not); a sparse grid's
/// block_sign outside -1..=1, malformed obstacles in a sequence's meta.json, --factor beyond
/// what a patch holds and --batch 0 are refused; --threads beyond 4 per core is capped with a
/// warning instead of taking minutes.
#[test]
fn inputs_that_were_accepted_wrongly_are_refused_naming_the_file() {
    let d = workdir("rel-accept");
    let base: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/fuzz/scene.json"),
        )
        .unwrap(),
    )
    .unwrap();
    for (key, value, what) in [
        (
            "fluid_boxes",
            serde_json::json!([{"min": [0.5, 0.5], "max": [2, 2]}]),
            "reaches outside the domain",
        ),
        (
            "fluid_boxes",
            serde_json::json!([{"min": [0.5, 0.5], "max": [0.2, 0.2]}]),
            "fluid_boxes[0]",
        ),
        (
            "particle_radius",
            serde_json::json!(1e-9),
            "scene makes about",
        ),
    ] {
        let mut s = base.clone();
        s[key] = value;
        std::fs::write(d.join("s.json"), s.to_string()).unwrap();
        let out = run_tool(
            "sph-sim",
            &d,
            &["--scene-file", "s.json", "-o", "run", "--duration", "0.02"],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{key}");
        assert!(
            err.contains("s.json: ") && err.contains(what),
            "{key}: {err}"
        );
    }
    // a sequence whose meta.json has a malformed obstacle
    write_moving_ball(&d.join("seq"), 3, 0.04, 0.02);
    let mpath = d.join("seq/meta.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    for (obstacle, what) in [
        (
            serde_json::json!({"min": [0.1, 0.1, 0.1], "max": [0.05, 0.2, 0.2]}),
            "meta.json: obstacle 0: min [0.1, 0.1, 0.1] is not below max",
        ),
        (
            serde_json::json!({"min": [0.1, 0.1], "max": [0.2, 0.2]}),
            "obstacle 0: 'min' is not 3 finite numbers",
        ),
    ] {
        m["scene"] = serde_json::json!({"scene": {"obstacles": [obstacle]}});
        std::fs::write(&mpath, m.to_string()).unwrap();
        let out = run_tool("eval-metrics", &d, &["clean", "seq"]);
        fails_with("eval-metrics", &out, 1, what);
    }
    // a sparse grid whose block_sign holds 7
    write_cube(&d.join("f.npz"));
    ok_json(&run_tool(
        "sdf-from-particles",
        &d,
        &[
            "f.npz",
            "-o",
            "sp.npz",
            "--sparse",
            "--res",
            "24",
            "--spacing",
            "0.04",
        ],
    ));
    let z = liquid::io::npy::NpzIn::open(&d.join("sp.npz")).unwrap();
    let mut out = liquid::io::npy::NpzOut::create(&d.join("bad.npz"), false).unwrap();
    for name in z.names().to_vec() {
        let mut a = z.read(&name).unwrap();
        if name == "block_sign" {
            if let liquid::io::npy::AnyArray::I32(x) = &mut a {
                x.iter_mut().take(1).for_each(|v| *v = 7);
            }
        }
        out.add(&name, &a).unwrap();
    }
    out.finish().unwrap();
    let out = run_tool("eval-metrics", &d, &["sdf", "bad.npz", "sp.npz"]);
    fails_with("eval-metrics", &out, 1, "bad.npz: 'block_sign' holds 7");
    // --factor beyond a patch, --batch 0
    write_moving_ball(&d.join("seq2"), 3, 0.04, 0.02);
    let out = run_tool(
        "pc-patch",
        &d,
        &["pairs", "seq2", "--factor", "1e9", "-o", "p.npz"],
    );
    fails_with(
        "pc-patch",
        &out,
        2,
        "--factor 1000000000 is more targets per input point",
    );
    let out = run_tool(
        "pc-upsample",
        &d,
        &["eval", "--model", "m", "p.npz", "--batch", "0"],
    );
    fails_with("pc-upsample", &out, 2, "--batch");
    // --threads far beyond the cores: capped at once, with a warning
    let clock = std::time::Instant::now();
    let out = run_tool(
        "sdf-from-particles",
        &d,
        &[
            "f.npz",
            "-o",
            "t.npz",
            "--res",
            "12",
            "--spacing",
            "0.04",
            "--threads",
            "100000",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("--threads 100000: this machine has"));
    assert!(clock.elapsed().as_secs() < 20, "took {:?}", clock.elapsed());
}
