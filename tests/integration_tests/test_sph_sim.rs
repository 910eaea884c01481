//! sph-sim: physics against analytic and experimental references, invariants, and the CLI.
use super::{run_tool, workdir};
use liquid::io::sequence::Sequence;
use liquid::{Cloud, Particles};
use std::path::Path;

fn frames2(dir: &Path) -> Vec<Particles<2>> {
    let s = Sequence::open(dir).unwrap();
    (0..s.len())
        .map(|i| match s.read(i).unwrap() {
            Cloud::D2(p) => p,
            _ => panic!("2D expected"),
        })
        .collect()
}

fn frames3(dir: &Path) -> Vec<Particles<3>> {
    let s = Sequence::open(dir).unwrap();
    (0..s.len())
        .map(|i| match s.read(i).unwrap() {
            Cloud::D3(p) => p,
            _ => panic!("3D expected"),
        })
        .collect()
}

fn sim(dir: &Path, args: &[&str]) {
    let out = run_tool("sph-sim", dir, args);
    assert!(
        out.status.success(),
        "sph-sim {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn hydrostatic_column_settles_to_the_hydrostatic_pressure() {
    hydrostatic_column("iisph");
}

#[test]
fn hydrostatic_column_settles_with_dfsph() {
    hydrostatic_column("dfsph");
}

fn hydrostatic_column(solver: &str) {
    let d = workdir(&format!("sph-hydro-{solver}"));
    sim(
        &d,
        &[
            "--solver",
            solver,
            "--scene",
            "hydrostatic-2d",
            "--spacing",
            "0.01",
            // settled: at 2 s the column still moves at 1 cm/s and its slabs' pressures are
            // 2–5% high, at 5 s 1–3% (the bottom slab +11%, see docs/sph-sim.md)
            "--duration",
            "5",
            "--fps",
            "1",
            "-o",
            "run",
            "-q",
        ],
    );
    let f = frames2(&d.join("run"));
    let last = f.last().unwrap();
    let (rho, p) = (last.rho.as_ref().unwrap(), last.p.as_ref().unwrap());
    // at rest: mean compression within the solver's 0.1% target, small residual speeds
    let n = last.len() as f64;
    let compression = rho
        .iter()
        .map(|r| (*r as f64 / 1000.0 - 1.0).max(0.0))
        .sum::<f64>()
        / n;
    assert!(
        compression <= 0.001,
        "{solver}: mean compression {compression}"
    );
    let vmax = last
        .vel
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1]).sqrt())
        .fold(0.0f32, f32::max);
    assert!(vmax < 0.15, "{solver}: column not at rest: v_max = {vmax}");
    // pressure per horizontal slab of height 2h against ρ0 g (H − y), with H the settled
    // column's free surface (top particle + r; the initial 0.4 m less the compression)
    let h = 0.04f64; // slabs of 2h (h = 4r = 0.02)
    let big_h = last.pos.iter().map(|x| x[1] as f64).fold(0.0, f64::max) + 0.005;
    assert!((big_h - 0.4).abs() < 0.01, "column height {big_h}");
    let g = 9.81f64;
    let mut y0 = 0.0f64;
    while y0 + h <= big_h - h + 1e-9 {
        let sel: Vec<usize> = (0..last.len())
            .filter(|&i| (last.pos[i][1] as f64) >= y0 && (last.pos[i][1] as f64) < y0 + h)
            .collect();
        let pm = sel.iter().map(|&i| p[i] as f64).sum::<f64>() / sel.len() as f64;
        let ym = sel.iter().map(|&i| last.pos[i][1] as f64).sum::<f64>() / sel.len() as f64;
        let want = 1000.0 * g * (big_h - ym);
        // the slab on the floor carries the wall's non-mirrored boundary pressure (see docs);
        // DFSPH's column settles 5-8% high (its density solve corrects compression only, from
        // half the last step's stiffness: docs/sph-sim.md)
        let tol = match (y0 == 0.0, solver) {
            (true, _) => 0.25,
            (false, "dfsph") => 0.08,
            _ => 0.05,
        };
        assert!(
            (pm / want - 1.0).abs() <= tol,
            "{solver}: slab at y = {y0}: p = {pm:.0}, expected {want:.0}"
        );
        y0 += h;
    }
}

/// Largest x among particles with at least 3 neighbours within 1.5 spacings.
fn front(p: &Particles<2>, s: f32) -> f32 {
    let r2 = (1.5 * s) * (1.5 * s);
    (0..p.len())
        .filter(|&i| {
            let x = p.pos[i];
            p.pos
                .iter()
                .filter(|y| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) < r2)
                .count()
                > 3
        })
        .map(|i| p.pos[i][0])
        .fold(f32::NEG_INFINITY, f32::max)
}

#[test]
fn dam_break_front_follows_martin_and_moyce() {
    let d = workdir("sph-dam");
    let a = 0.05715f64;
    sim(
        &d,
        &[
            "--scene",
            "dam-break-2d",
            "--duration",
            "0.18",
            "--fps",
            "200",
            "-o",
            "run",
            "-q",
        ],
    );
    let f = frames2(&d.join("run"));
    let s = a / 20.0;
    let t_scale = (2.0 * 9.81 / a).sqrt();
    let sim_t: Vec<f64> = (0..f.len()).map(|k| k as f64 / 200.0 * t_scale).collect();
    let sim_z: Vec<f64> = f.iter().map(|p| front(p, s as f32) as f64 / a).collect();
    let interp = |t: f64| {
        let k = sim_t.iter().position(|&x| x > t).unwrap().max(1);
        let w = (t - sim_t[k - 1]) / (sim_t[k] - sim_t[k - 1]);
        sim_z[k - 1] * (1.0 - w) + sim_z[k] * w
    };
    let tm = [
        0.41, 0.84, 1.19, 1.43, 1.63, 1.83, 1.98, 2.20, 2.32, 2.51, 2.65, 2.83, 2.98, 3.11, 3.33,
    ];
    let zm = [
        1.11, 1.22, 1.44, 1.67, 1.89, 2.11, 2.33, 2.56, 2.78, 3.00, 3.22, 3.44, 3.67, 3.89, 4.11,
    ];
    let err = |shift: f64| {
        tm.iter()
            .zip(zm)
            .filter(|(t, _)| (1.0..=3.0).contains(*t))
            .map(|(t, z)| (interp(t - shift) / z - 1.0).abs())
            .fold(0.0, f64::max)
    };
    let (shift, e) = (0..=30)
        .map(|k| k as f64 * 0.01)
        .map(|s| (s, err(s)))
        .fold((0.0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
    assert!(
        e <= 0.10,
        "front off by {:.1}% at best shift ΔT = {shift}",
        100.0 * e
    );
    // eval-metrics sim prints Martin & Moyce's front beside ours (this test's own copy of their
    // table, interpolated), up to their last point, and plots both against T
    let out = run_tool(
        "eval-metrics",
        &d,
        &["sim", "run", "--json", "--plot", "front.png"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v["frames"].as_array().unwrap();
    let mut compared = 0;
    for r in rows {
        let t = r["t_dimensionless"].as_f64().unwrap();
        let mm = r.get("front_martin_moyce").and_then(|x| x.as_f64());
        if t < tm[0] || t > tm[tm.len() - 1] {
            assert_eq!(mm.is_some(), t < tm[0], "T = {t}: {r}");
            continue;
        }
        let k = tm.iter().position(|&x| x >= t).unwrap().max(1);
        let want = zm[k - 1] + (zm[k] - zm[k - 1]) * (t - tm[k - 1]) / (tm[k] - tm[k - 1]);
        assert!(
            (mm.unwrap() - want).abs() < 1e-9,
            "T = {t}: {mm:?} vs {want}"
        );
        compared += 1;
    }
    assert!(compared > 20, "{compared}");
    assert!(std::fs::metadata(d.join("front.png")).unwrap().len() > 10_000);
}

fn check_invariants<const D: usize>(
    frames: &[Particles<D>],
    lo: &[f64],
    hi: &[f64],
    r: f64,
    obstacles: &[(Vec<f64>, Vec<f64>)],
) {
    let n = frames[0].len();
    // with emitters and sinks (stairs) the count changes and ids only increase; otherwise the
    // same particles, ids 0..n, in every frame
    let constant = frames.iter().all(|f| f.id.as_deref().unwrap().len() == n) && n > 0;
    for (k, f) in frames.iter().enumerate() {
        let ids = f.id.as_deref().unwrap();
        if constant {
            assert_eq!(
                ids,
                &(0..n as i64).collect::<Vec<_>>()[..],
                "ids at frame {k}"
            );
        } else {
            assert!(ids.windows(2).all(|w| w[0] < w[1]), "ids at frame {k}");
        }
        for x in &f.pos {
            for a in 0..D {
                assert!(x[a].is_finite());
                // no centre outside the tank's walls, not even by a fraction of a particle
                assert!(
                    x[a] >= lo[a] as f32 && x[a] <= hi[a] as f32,
                    "frame {k}: particle at {x:?} outside the tank"
                );
            }
            for (omin, omax) in obstacles {
                let inside =
                    (0..D).all(|a| (x[a] as f64) > omin[a] + r && (x[a] as f64) < omax[a] - r);
                assert!(!inside, "frame {k}: particle at {x:?} inside an obstacle");
            }
        }
    }
}

#[test]
fn mass_containment_ids_with_obstacles_2d_and_3d() {
    let d = workdir("sph-contain");
    let scene = r#"{"dim": 2, "domain": {"min": [0, 0], "max": [0.6, 0.4]}, "particle_radius": 0.005,
        "fluid_boxes": [{"min": [0, 0], "max": [0.15, 0.3], "velocity": [1.0, 0]}],
        "obstacles": [{"min": [0.3, 0], "max": [0.36, 0.08]}], "duration": 0.4, "fps": 25}"#;
    std::fs::write(d.join("scene.json"), scene).unwrap();
    sim(&d, &["--scene-file", "scene.json", "-o", "run2", "-q"]);
    let f = frames2(&d.join("run2"));
    assert_eq!(f.len(), 11);
    check_invariants(
        &f,
        &[0.0, 0.0],
        &[0.6, 0.4],
        0.005,
        &[(vec![0.3, 0.0], vec![0.36, 0.08])],
    );

    sim(
        &d,
        &[
            "--scene",
            "stairs-3d",
            "--spacing",
            "0.04",
            "--duration",
            "0.3",
            "--fps",
            "10",
            "-o",
            "run3",
            "-q",
        ],
    );
    let f3 = frames3(&d.join("run3"));
    let st = liquid::sph::preset("stairs-3d")
        .unwrap()
        .scene(&[], Some(0.04))
        .unwrap();
    let obstacles: Vec<_> = st
        .obstacles
        .iter()
        .map(|o| (o.min.clone(), o.max.clone()))
        .collect();
    check_invariants(&f3, &st.domain.min, &st.domain.max, 0.02, &obstacles);
    // the stairs fill from their inlet: at t = 0 its first layer, 3 × 6 sites of 0.04 m across
    // the 0.15 × 0.24 m inlet
    assert_eq!(f3[0].len(), 18);
    assert!(f3.windows(2).all(|w| w[1].len() > w[0].len()), "inflow");

    // the 3D dam break's impact on the far wall and the floor pushed 57 particle centres of 16
    // frames past the walls (up to 0.4 mm) before they were held in
    sim(
        &d,
        &[
            "--scene",
            "dam-break-3d",
            "--spacing",
            "0.01143",
            "--duration",
            "0.3",
            "--fps",
            "50",
            "-o",
            "dam3",
            "-q",
        ],
    );
    let f3 = frames3(&d.join("dam3"));
    let db = liquid::sph::preset("dam-break-3d")
        .unwrap()
        .scene(&[], Some(0.01143))
        .unwrap();
    check_invariants(&f3, &db.domain.min, &db.domain.max, 0.0, &[]);
}

#[test]
fn same_scene_gives_identical_bytes_for_any_thread_count() {
    let d = workdir("sph-det");
    let args = |t: &'static str, o: &'static str| {
        [
            "--scene",
            "drop-2d",
            "--spacing",
            "0.02",
            "--duration",
            "0.2",
            "--fps",
            "10",
            "--threads",
            t,
            "-o",
            o,
            "-q",
        ]
    };
    sim(&d, &args("2", "a"));
    sim(&d, &args("2", "b"));
    sim(&d, &args("1", "c"));
    for k in 0..3 {
        let name = format!("frame_{k:05}.npz");
        let a = std::fs::read(d.join("a").join(&name)).unwrap();
        assert_eq!(
            a,
            std::fs::read(d.join("b").join(&name)).unwrap(),
            "{name} differs between runs"
        );
        assert_eq!(
            a,
            std::fs::read(d.join("c").join(&name)).unwrap(),
            "{name} differs between thread counts"
        );
    }
}

#[test]
fn low_and_high_resolution_start_from_the_same_geometry() {
    for (name, params) in [
        ("dam-break-2d", vec![]),
        ("drop-2d", vec![("drop_size".to_string(), 0.8)]),
    ] {
        let p = liquid::sph::preset(name).unwrap();
        let lo = p.scene(&params, Some(0.02)).unwrap();
        let hi = p.scene(&params, Some(0.01)).unwrap();
        let (nl, nh) = (
            lo.sample::<2>().unwrap().pos.len() as f64,
            hi.sample::<2>().unwrap().pos.len() as f64,
        );
        let (vl, vh) = (nl * 0.02 * 0.02, nh * 0.01 * 0.01);
        // within one low-res particle layer around the fluid's outline
        let perimeter = if name == "drop-2d" {
            2.0 * std::f64::consts::PI * lo.fluid_spheres[0].radius + 2.0
        } else {
            6.0 * 0.05715
        };
        assert!(
            (vl - vh).abs() <= perimeter * 0.02,
            "{name}: volumes {vl} vs {vh}"
        );
    }
}

#[test]
fn outputs_vtk_ply_and_meta() {
    let d = workdir("sph-out");
    sim(
        &d,
        &[
            "--scene",
            "drop-2d",
            "--param",
            "drop_x=0.25",
            "--spacing",
            "0.02",
            "--duration",
            "0.1",
            "--fps",
            "20",
            "-o",
            "run",
            "--vtk",
            "--ply",
            "-q",
        ],
    );
    let run = d.join("run");
    for name in [
        "frame_00002.npz",
        "frame_00002.vtp",
        "frame_00002.ply",
        "frames.pvd",
        "meta.json",
        "geometry.vtp",
    ] {
        assert!(run.join(name).is_file(), "{name} missing");
    }
    let s = Sequence::open(&run).unwrap();
    assert_eq!(s.meta().alpha, Some(vec![0.25, 0.5]));
    // the tank for ParaView: 4 edges of kind 0, listed in meta.json
    let geo: vtkio::Vtk = vtkio::Vtk::import(run.join("geometry.vtp")).unwrap();
    let text = format!("{:?}", geo.data);
    assert!(text.contains("\"kind\""), "{text}");
    assert_eq!(
        s.meta().scene["geometry"]["kind"],
        serde_json::json!(["tank", "obstacle", "emitter", "sink"])
    );
    assert_eq!(s.meta().dt_frame, 0.05);
    assert_eq!(
        liquid::io::vtk::read_pvd(&run.join("frames.pvd"))
            .unwrap()
            .len(),
        3
    );
}

/// The small run the resume tests interrupt and continue.
const RESUME_SCENE: [&str; 7] = [
    "--scene",
    "drop-2d",
    "--spacing",
    "0.02",
    "--fps",
    "10",
    "-q",
];

/// DFSPH's state is the frame's pressures and the solver state too: a resumed run is the
/// uninterrupted one byte for byte.
#[test]
fn resume_with_dfsph_repeats_the_uninterrupted_run() {
    let d = workdir("sph-resume-dfsph");
    // a tight tolerance: the divergence solve iterates in most steps (4.8 on average)
    let dfsph = ["--solver", "dfsph", "--max-density-error", "0.01"];
    let run = |duration: &'static str, resume: bool| {
        let out = if resume || duration != "0.5" {
            "part"
        } else {
            "full"
        };
        let mut a: Vec<&str> = RESUME_SCENE.iter().chain(&dfsph).copied().collect();
        a.extend(["--duration", duration, "-o", out]);
        if resume {
            a.push("--resume");
        }
        sim(&d, &a);
    };
    run("0.5", false);
    run("0.2", false);
    run("0.5", true);
    for k in 0..6 {
        let f = format!("frame_{k:05}.npz");
        assert!(
            std::fs::read(d.join("full").join(&f)).unwrap()
                == std::fs::read(d.join("part").join(&f)).unwrap(),
            "{f} of the resumed DFSPH run differs from the uninterrupted run's"
        );
    }
}

#[test]
fn resume_continues_from_the_last_frame() {
    let d = workdir("sph-resume");
    let with = |extra: &[&'static str]| {
        RESUME_SCENE
            .iter()
            .copied()
            .chain(extra.iter().copied())
            .collect::<Vec<_>>()
    };
    sim(&d, &with(&["--duration", "0.5", "-o", "full"]));
    sim(&d, &with(&["--duration", "0.2", "-o", "part"]));
    let before = std::fs::read(d.join("part/frame_00002.npz")).unwrap();
    sim(&d, &with(&["--duration", "0.5", "-o", "part", "--resume"]));
    assert_eq!(
        std::fs::read(d.join("part/frame_00002.npz")).unwrap(),
        before,
        "resume rewrote an old frame"
    );
    // the continued run is the uninterrupted one, byte for byte (solver_state.npz keeps the
    // time, the step count and the internal particle order; issue 21.11)
    for k in 0..6 {
        let f = format!("frame_{k:05}.npz");
        assert!(
            std::fs::read(d.join("full").join(&f)).unwrap()
                == std::fs::read(d.join("part").join(&f)).unwrap(),
            "{f} of the resumed run differs from the uninterrupted run's"
        );
    }
    // without the solver state (a run of an older version): a warning, and a continuation close
    // to the uninterrupted run
    sim(&d, &with(&["--duration", "0.2", "-o", "old"]));
    std::fs::remove_file(d.join("old/solver_state.npz")).unwrap();
    let out = run_tool(
        "sph-sim",
        &d,
        &with(&["--duration", "0.5", "-o", "old", "--resume"]),
    );
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no solver_state.npz"));
    let (full, old) = (frames2(&d.join("full")), frames2(&d.join("old")));
    assert_eq!(old.len(), 6);
    let dev = full[5]
        .pos
        .iter()
        .zip(&old[5].pos)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .fold(0.0f32, f32::max);
    assert!(dev > 0.0 && dev < 0.02, "resumed run deviates by {dev} m");
    // what cannot be continued is an error that leaves the directory as it was, never a
    // silent fresh start or a shorter meta.json over longer frames
    let refused = |dir: &'static str, duration: &'static str, what: &str| {
        let before = super::snapshot(&d.join(dir));
        let out = run_tool(
            "sph-sim",
            &d,
            &with(&["--duration", duration, "-o", dir, "--resume"]),
        );
        super::fails_with("sph-sim", &out, 1, what);
        assert!(super::snapshot(&d.join(dir)) == before, "{dir} changed");
    };
    refused(
        "part",
        "0.3",
        "the run there is longer (0.5 s, 6 frames) than --duration 0.3 s (4 frames)",
    );
    std::fs::remove_file(d.join("old/frame_00002.npz")).unwrap();
    refused("old", "0.5", "frame_00002.npz is missing");
    std::fs::remove_file(d.join("old/meta.json")).unwrap();
    std::fs::rename(d.join("old/frame_00005.npz"), d.join("old/frame_00002.npz")).unwrap();
    std::fs::remove_file(d.join("old/frame_00003.npz")).unwrap();
    std::fs::remove_file(d.join("old/frame_00004.npz")).unwrap();
    refused("old", "0.5", "has 3 frame files but no meta.json");
    // nothing to continue: a fresh run
    sim(&d, &with(&["--duration", "0.2", "-o", "new", "--resume"]));
    assert_eq!(frames2(&d.join("new")).len(), 3);
    // a different scene cannot be resumed
    let out = run_tool(
        "sph-sim",
        &d,
        &with(&[
            "--duration",
            "0.5",
            "-o",
            "part",
            "--resume",
            "--param",
            "drop_x=0.9",
        ]),
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("different scene"));
}

#[test]
fn sweep_entries_by_index() {
    let d = workdir("sph-sweep");
    std::fs::write(
        d.join("sweep.json"),
        r#"{"scene": "drop-2d", "spacing": 0.02, "duration": 0.1, "fps": 10, "params": [{"name": "drop_x", "steps": 2}, {"name": "drop_size", "values": [0.0, 1.0]}]}"#,
    )
    .unwrap();
    sim(
        &d,
        &["sweep", "sweep.json", "--index", "3", "-o", "sw", "-q"],
    );
    let s = Sequence::open(&d.join("sw/run_00003")).unwrap();
    assert_eq!(s.meta().alpha, Some(vec![1.0, 1.0]));
    assert!(!d.join("sw/run_00000").exists());
    let out = run_tool(
        "sph-sim",
        &d,
        &["sweep", "sweep.json", "--index", "4", "-o", "sw"],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("index 4 is out of range: the sweep has 4 entries"));
}

#[test]
fn bad_scenes_and_blow_ups_are_clear_errors() {
    let d = workdir("sph-bad");
    let cases: &[(&[&str], i32, &str)] = &[
        (
            &["--scene", "nope", "-o", "x"],
            1,
            "unknown scene preset 'nope'",
        ),
        (
            &["--scene", "drop-2d", "--param", "drop_z=0.5", "-o", "x"],
            1,
            "has no parameter 'drop_z' (its parameters: drop_x, drop_size)",
        ),
        (
            &["--scene", "drop-2d", "--param", "drop_x=1.5", "-o", "x"],
            1,
            "outside [0, 1]",
        ),
        (
            &["--scene", "drop-2d", "--param", "drop_x", "-o", "x"],
            2,
            "is not NAME=ALPHA",
        ),
        (
            &["--scene", "drop-2d"],
            2,
            "an output directory is required",
        ),
        (&["-o", "x"], 2, "give a scene"),
        (
            &["--scene-file", "missing.json", "-o", "x"],
            1,
            "missing.json: no such file or directory",
        ),
        // a typo that would write a billion frames (issue 21.6)
        (
            &["--scene", "drop-2d", "--fps", "1e9", "-o", "x"],
            1,
            "makes 1000000000 frames; at most 100000",
        ),
        // a spacing typo: the particles' memory is estimated before sampling (issue 21.4)
        (
            &["--scene", "drop-2d", "--spacing", "1e-6", "-o", "x"],
            1,
            "at spacing 0.000001 m the scene makes about 2.289e11 fluid and",
        ),
        (
            &["--scene", "drop-2d", "--spacing", "0.01", "--max-memory", "1k", "-o", "x"],
            1,
            "which needs about 1.149 MiB; the memory budget is 1 KiB (--max-memory)",
        ),
        (&["sweep", "huge.json", "-o", "x"], 1, "huge.json: invalid scene: the sweep has 3000000000000 entries (1000000000000 × 3); at most 1000000"),
        (&["sweep", "huger.json", "-o", "x"], 1, "the sweep has more entries than can be counted (18446744073709551615 × 3)"),
    ];
    std::fs::write(
        d.join("huge.json"),
        r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 1000000000000}, {"name": "drop_size", "steps": 3}]}"#,
    )
    .unwrap();
    std::fs::write(
        d.join("huger.json"),
        r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 18446744073709551615}, {"name": "drop_size", "steps": 3}]}"#,
    )
    .unwrap();
    for (args, code, msg) in cases {
        let out = run_tool("sph-sim", &d, args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(*code), "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
        if *code == 1 {
            assert_eq!(err.lines().count(), 1, "{err}");
        }
    }
    std::fs::write(
        d.join("overlap.json"),
        r#"{"dim": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "particle_radius": 0.01, "fluid_boxes": [{"min": [0, 0], "max": [0.5, 0.5]}], "obstacles": [{"min": [0.4, 0], "max": [0.6, 0.2]}]}"#,
    )
    .unwrap();
    let out = run_tool("sph-sim", &d, &["--scene-file", "overlap.json", "-o", "x"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("fluid_boxes[0] overlaps obstacles[0]"));
    std::fs::write(d.join("r0.json"), r#"{"dim": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "particle_radius": -1, "fluid_boxes": []}"#).unwrap();
    let out = run_tool("sph-sim", &d, &["--scene-file", "r0.json", "-o", "x"]);
    // the scene file is named (issue 21.9)
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("r0.json: invalid scene: particle radius r = -1 must be positive"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // a sweep that makes a wrong scene names the sweep file and the entry
    std::fs::write(
        d.join("sweep.json"),
        r#"{"scene": "drop-2d", "duration": -1, "params": [{"name": "drop_x", "steps": 2}]}"#,
    )
    .unwrap();
    let out = run_tool(
        "sph-sim",
        &d,
        &["sweep", "sweep.json", "--index", "1", "-o", "sw"],
    );
    super::fails_with(
        "sph-sim",
        &out,
        1,
        "sweep.json (entry 1): invalid scene: duration = -1",
    );
    assert!(!d.join("sw").exists(), "an invalid sweep created output");
    std::fs::write(d.join("typo.json"), r#"{"dim": 2, "domian": {}}"#).unwrap();
    let out = run_tool("sph-sim", &d, &["--scene-file", "typo.json", "-o", "x"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown field `domian`"));
    assert!(!d.join("x").exists(), "an invalid scene created output");
    // a blow-up (speed bound) stops with the time and cause, keeps the frames so far
    let out = run_tool(
        "sph-sim",
        &d,
        &[
            "--scene",
            "dam-break-2d",
            "--spacing",
            "0.01",
            "--fps",
            "100",
            "--max-speed",
            "0.8",
            "-o",
            "boom",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("simulation blew up at t = ") && err.contains("above the limit of 0.8 m/s"),
        "{err}"
    );
    let kept = liquid::io::sequence::list_frames(&d.join("boom"))
        .unwrap()
        .len();
    assert!(kept >= 2, "frames before the blow-up are kept ({kept})");
}

/// `sph-sim import` turns particle files written by VTK's own writers (ParaView's pvpython: the
/// legacy exports of SPlisHSPlasH and DualSPHysics, uncompressed XML) into a sequence that the
/// other tools read, with velocity, density and id carried over; and a sequence written elsewhere
/// needs no provenance in meta.json, and may be a directory of PLY frames.
#[test]
fn import_turns_other_solvers_vtk_files_into_a_sequence() {
    let d = workdir("sph-import");
    // data made elsewhere: PLY frames and a meta.json of dim, dt_frame and spacing only
    sim(
        &d,
        &[
            "--scene",
            "dam-break-3d",
            "--spacing",
            "0.0115",
            "--duration",
            "0.06",
            "--fps",
            "50",
            "-o",
            "ours",
            "--ply",
            "-q",
        ],
    );
    std::fs::create_dir_all(d.join("plyseq")).unwrap();
    for k in 0..4 {
        let name = format!("frame_{k:05}.ply");
        std::fs::copy(d.join("ours").join(&name), d.join("plyseq").join(&name)).unwrap();
    }
    std::fs::write(
        d.join("plyseq/meta.json"),
        r#"{"dim": 3, "dt_frame": 0.02, "spacing": 0.0115}"#,
    )
    .unwrap();
    let seq = Sequence::open(&d.join("plyseq")).unwrap();
    assert_eq!(seq.len(), 4);
    // the domain: the particles' bounds over all frames, padded by two spacings
    let mut lo = f64::INFINITY;
    for k in 0..4 {
        let Cloud::D3(p) = seq.read(k).unwrap() else {
            panic!("3D")
        };
        lo = lo.min(p.pos.iter().map(|q| q[0]).fold(f32::INFINITY, f32::min) as f64);
    }
    assert!(
        (seq.meta().domain_min[0] - (lo - 2.0 * 0.0115)).abs() < 1e-6,
        "{:?}",
        seq.meta().domain_min
    );
    let out = run_tool("eval-metrics", &d, &["sim", "plyseq", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    if !super::paraview() {
        return;
    }
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/write_foreign_vtk.py");
    std::fs::create_dir_all(d.join("vtk")).unwrap();
    let o = std::process::Command::new("pvpython")
        .arg(&script)
        .arg(d.join("vtk"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (pattern, name) in [
        ("ParticleData_Fluid_", "spl"),
        ("PartFluid_", "dsph"),
        ("frame", "xml"),
    ] {
        let mut files: Vec<String> = std::fs::read_dir(d.join("vtk"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|f| f.starts_with(pattern))
            .map(|f| format!("vtk/{f}"))
            .collect();
        files.reverse(); // the order given does not matter: the numbers in the names do
        let mut args = vec!["import"];
        args.extend(files.iter().map(|s| s.as_str()));
        args.extend(["--fps", "25", "--spacing", "0.02", "-o", name, "-q"]);
        let out = run_tool("sph-sim", &d, &args);
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let seq = Sequence::open(&d.join(name)).unwrap();
        assert_eq!((seq.len(), seq.meta().dt_frame), (4, 0.04), "{name}");
        for k in 0..4 {
            let Cloud::D3(p) = seq.read(k).unwrap() else {
                panic!("3D")
            };
            assert_eq!(p.len(), 125);
            // the block moved 0.01 per frame: frames are in the files' numeric order
            let xmin = p.pos.iter().map(|q| q[0]).fold(f32::INFINITY, f32::min);
            assert!(
                (xmin - 0.01 * k as f32).abs() < 1e-6,
                "{name} frame {k}: {xmin}"
            );
            assert_eq!(p.vel[7], [0.25, 0.0, 0.0], "{name}");
            assert_eq!(p.rho.as_ref().unwrap()[7], 1007.0, "{name}");
            assert_eq!(p.id.as_ref().unwrap()[7], 7, "{name}");
        }
        let out = run_tool(
            "pc-patch",
            &d,
            &["decompose", name, "-o", &format!("{name}-dec"), "-q"],
        );
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// scripts/pysph_to_sequence.py on a real PySPH run (its 2D dam break example, briefly): evenly
/// spaced frames that the tools read, frame 0 equal to PySPH's first dump. Runs where pysph is
/// installed (`make check-pysph` installs it; it is not in CI: it builds from source for minutes).
#[test]
fn a_pysph_run_converts_into_a_sequence() {
    if !super::have("python3", &["-c", "import pysph"]) {
        eprintln!("skipping the PySPH conversion: pysph not installed (make check-pysph)");
        return;
    }
    let d = workdir("pysph");
    let run = r#"
import sys
from pysph.examples.dam_break_2d import DamBreak2D
DamBreak2D().run(["--tf", "0.05", "--pfreq", "40", "--dx", "0.04", "-d", sys.argv[1], "-q"])
"#;
    let o = std::process::Command::new("python3")
        .args(["-c", run, d.join("out").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/pysph_to_sequence.py");
    let o = std::process::Command::new("python3")
        .arg(&script)
        .args([
            d.join("out").to_str().unwrap(),
            "-o",
            d.join("seq").to_str().unwrap(),
            "--fps",
            "100",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let seq = Sequence::open(&d.join("seq")).unwrap();
    assert_eq!((seq.meta().dim, seq.meta().dt_frame), (2, 0.01));
    assert!(
        (seq.meta().spacing - 0.04).abs() < 1e-6,
        "{}",
        seq.meta().spacing
    );
    assert_eq!(seq.len(), 6, "t = 0 … 0.05 at 100 fps");
    // frame 0 is PySPH's first dump: the fluid block's corner particle at (dx, dx)
    let Cloud::D2(p) = seq.read(0).unwrap() else {
        panic!("2D")
    };
    assert!(
        (p.pos[0][0] - 0.04).abs() < 1e-6 && (p.pos[0][1] - 0.04).abs() < 1e-6,
        "{:?}",
        p.pos[0]
    );
    assert!(p.vel.iter().all(|v| v == &[0.0, 0.0]));
    let out = run_tool("eval-metrics", &d, &["sim", "seq", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run_tool("pc-patch", &d, &["decompose", "seq", "-o", "dec", "-q"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// An inlet feeding a channel that drains into a sink (issue 23.1): the inflow is the analytic
/// ρ0·A·v layer for layer, emission never places a particle within half a spacing of another,
/// ids are never reused, the count settles where inflow equals outflow, and a resumed run with
/// emitters and sinks is the uninterrupted run byte for byte.
#[test]
fn emitters_and_sinks_make_an_exact_inflow_and_a_steady_state() {
    let d = workdir("sph-flow");
    // tank 1.2 × 0.5 m, spacing 0.02 m; inlet 0.1 m high on the floor at x = 0.05 blowing along +x at
    // 1 m/s (5 sites, one layer every 0.02 s); the floor's right end is a sink
    std::fs::write(
        d.join("flow.json"),
        r#"{"dim": 2, "domain": {"min": [0, 0], "max": [1.2, 0.5]}, "particle_radius": 0.01,
            "emitters": [{"center": [0.05, 0.06], "normal": [1, 0], "size": [0.1], "speed": 1.0}],
            "sinks": [{"min": [0.9, 0], "max": [1.2, 0.5]}],
            "duration": 2.4, "fps": 25}"#,
    )
    .unwrap();
    sim(&d, &["--scene-file", "flow.json", "-o", "run", "-q"]);
    let frames = frames2(&d.join("run"));
    let (rho0, s, sites, tau) = (1000.0, 0.02f64, 5usize, 0.02f64);
    let mut seen_max = -1i64;
    let mut removed_ids = std::collections::BTreeSet::new();
    let mut prev: Option<std::collections::BTreeSet<i64>> = None;
    let mut counts = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let t = k as f64 / 25.0;
        let ids: std::collections::BTreeSet<i64> = f.id.clone().unwrap().into_iter().collect();
        assert_eq!(ids.len(), f.len(), "frame {k}: an id appears twice");
        // every id ever given: layers due by t (layer 0 at t = 0) × sites, none blocked here
        let layers = (t / tau + 1e-6).floor() as i64 + 1;
        let max = *ids.iter().max().unwrap();
        if k < 10 {
            // before anything reaches the sink (its front arrives near 0.45 s): all emitted particles are present
            assert_eq!(
                f.len() as i64,
                layers * sites as i64,
                "frame {k} at t = {t}"
            );
            // the emitted mass per second is ρ0·A·v (A = 5 spacings, v = 1 m/s) to one layer
            let rate = rho0 * s * s * f.len() as f64 / (t + tau);
            assert!(
                (rate - rho0 * 0.1 * 1.0).abs() < 1e-9,
                "rate {rate} at t = {t}"
            );
        }
        assert!(max >= seen_max, "ids go backwards");
        seen_max = max;
        assert_eq!(
            max + 1,
            layers * sites as i64,
            "frame {k}: the last id given"
        );
        if let Some(p) = &prev {
            removed_ids.extend(p.difference(&ids).copied());
        }
        assert!(
            ids.is_disjoint(&removed_ids),
            "frame {k}: a removed id came back"
        );
        prev = Some(ids);
        // no two particles closer than half a spacing near the inlet (emission)
        for (i, a) in f.pos.iter().enumerate() {
            if a[0] > 0.15 {
                continue;
            }
            for b in &f.pos[i + 1..] {
                let dist = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                assert!(
                    dist >= 0.5 * 0.02,
                    "frame {k}: particles {dist} m apart at {a:?}"
                );
            }
        }
        counts.push(f.len());
    }
    // liquid reached the sink, and after the transient the count stays in a band
    assert!(!removed_ids.is_empty(), "nothing reached the sink");
    let late = &counts[40..];
    let (lo, hi) = (late.iter().min().unwrap(), late.iter().max().unwrap());
    assert!(
        (*hi as f64) < 1.25 * *lo as f64,
        "the count keeps changing after 1.6 s: {counts:?}"
    );
    // resumed from 1.0 s: the same bytes
    sim(
        &d,
        &[
            "--scene-file",
            "flow.json",
            "--duration",
            "1.0",
            "-o",
            "part",
            "-q",
        ],
    );
    sim(
        &d,
        &["--scene-file", "flow.json", "-o", "part", "--resume", "-q"],
    );
    for k in 0..frames.len() {
        let f = format!("frame_{k:05}.npz");
        assert!(
            std::fs::read(d.join("run").join(&f)).unwrap()
                == std::fs::read(d.join("part").join(&f)).unwrap(),
            "{f} of the resumed run differs"
        );
    }
}
