//! Deterministic mutation fuzzing of every reader (issue 21): valid inputs from
//! `testdata/fuzz/` (frames in NPZ, NPY, binary and ASCII PLY; 2D, 3D and 4D grids; patch
//! pairs; scene, sweep and parameter files; a sequence; both tools' model directories; an
//! aligned deformation set; other solvers' particle files, legacy .vtk and XML .vtp, as `sph-sim
//! import` reads them; a raw HTTP request as `defo-train serve` parses it) are mutated — bytes flipped or set to 0x00/0x7f/0x80/0xff, cut,
//! deleted, inserted or repeated, numbers in text replaced by 0, −1, 1e12, 2^64 − 1, NaN…; in
//! NPZ archives mostly inside one member array, the archive rebuilt so that the mutation passes
//! the zip checksums — and read through the library. Each input must give `Ok` or `Err`: a panic, or a read longer than
//! the time bound, fails the test and saves the input for reproduction.
//!
//! `make test` runs `LIQUID_FUZZ_ITERATIONS` (default 40) mutations per corpus file with seed
//! `LIQUID_FUZZ_SEED` (default 1); `make fuzz` runs many more with a fresh seed.
use super::workdir;
use liquid::io::{self, frame, grid, patches, sequence};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// How long one read may take (the readers take milliseconds on these inputs).
const TIME_BOUND: Duration = Duration::from_secs(5);

/// Numbers that break sizes, counts and arithmetic.
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1e12",
    "1e308",
    "-1e308",
    "18446744073709551615",
    "4294967296",
    "9223372036854775807",
    "NaN",
    "1e-300",
    "-0",
    "3.5",
];

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutation of `b` (text-aware: numbers in it may be replaced).
fn mutate(b: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut v = b.to_vec();
    // headers (NPY dictionaries, PLY headers, JSON) sit near the start: aim there half the time
    let pos = |rng: &mut Rng, len: usize| {
        if rng.below(2) == 0 {
            rng.below(len.min(512))
        } else {
            rng.below(len)
        }
    };
    for _ in 0..1 + rng.below(3) {
        if v.is_empty() {
            v.push(b'0');
        }
        let len = v.len();
        match rng.below(7) {
            0 => {
                let p = pos(rng, len);
                v[p] = rng.next() as u8;
            }
            1 => {
                let p = pos(rng, len);
                v[p] = [0x00, 0x7f, 0x80, 0xff][rng.below(4)];
            }
            2 => v.truncate(rng.below(len)),
            3 => {
                let p = pos(rng, len);
                let n = (1 + rng.below(16)).min(len - p);
                v.drain(p..p + n);
            }
            4 => {
                let p = pos(rng, len);
                let ins: Vec<u8> = (0..1 + rng.below(8)).map(|_| rng.next() as u8).collect();
                v.splice(p..p, ins);
            }
            5 => {
                let p = rng.below(len);
                let n = (1 + rng.below(64)).min(len - p);
                let chunk = v[p..p + n].to_vec();
                let q = rng.below(len);
                v.splice(q..q, chunk);
            }
            _ => {
                // a run of ASCII digits (a count, a size, a coordinate) → an awkward number
                let digits: Vec<usize> = (0..len).filter(|&i| v[i].is_ascii_digit()).collect();
                if let Some(&start) = digits.get(rng.below(digits.len())) {
                    let end = (start..len)
                        .find(|&i| !v[i].is_ascii_digit())
                        .unwrap_or(len);
                    let n = NUMBERS[rng.below(NUMBERS.len())];
                    v.splice(start..end, n.bytes());
                }
            }
        }
    }
    v
}

/// An NPZ mutated inside: one member array's bytes (its NPY header or data) mutated and the
/// archive rebuilt, so that the mutation reaches the NPY reader past the zip checksums. None
/// when `b` is no readable archive.
fn mutate_npz_member(b: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    use std::io::{Read, Write};
    let mut zin = zip::ZipArchive::new(std::io::Cursor::new(b)).ok()?;
    let pick = rng.below(zin.len());
    let mut zout = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for i in 0..zin.len() {
        let mut f = zin.by_index(i).ok()?;
        let mut data = Vec::new();
        f.read_to_end(&mut data).ok()?;
        if i == pick {
            data = mutate(&data, rng);
        }
        zout.start_file(f.name().to_string(), opts).ok()?;
        zout.write_all(&data).ok()?;
    }
    Some(zout.finish().ok()?.into_inner())
}

type Reader = fn(&Path) -> Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn read_frame(p: &Path) -> Result<(), String> {
    frame::read_frame(p).map(drop).map_err(err)
}

fn read_grid(p: &Path) -> Result<(), String> {
    grid::read_grid(p).map(drop).map_err(err)
}

fn read_patches(p: &Path) -> Result<(), String> {
    patches::read_patch_batch(p).map(drop).map_err(err)
}

fn read_scene(p: &Path) -> Result<(), String> {
    let s: liquid::sph::scene::Scene = io::read_json(p).map_err(err)?;
    match s.dim {
        2 => s.sample::<2>().map(drop).map_err(err),
        _ => s.sample::<3>().map(drop).map_err(err),
    }
}

fn read_sweep(p: &Path) -> Result<(), String> {
    let s: liquid::sph::sweep::Sweep = io::read_json(p).map_err(err)?;
    let n = s.count().map_err(err)?;
    s.scene(n - 1).map(drop).map_err(err)
}

fn read_parameters(p: &Path) -> Result<(), String> {
    io::read_json::<liquid::sph::sweep::SweepInfo>(p)
        .map(drop)
        .map_err(err)
}

/// A file inside a directory input: the directory is what the reader gets.
fn read_sequence(p: &Path) -> Result<(), String> {
    let dir = p.parent().unwrap();
    let s = sequence::Sequence::open(dir).map_err(err)?;
    for k in 0..s.len() {
        s.read(k).map_err(err)?;
    }
    sequence::read_solver_state(dir).map(drop).map_err(err)
}

fn read_upsample_model(p: &Path) -> Result<(), String> {
    liquid::points::upsample::run::Model::load(p.parent().unwrap())
        .map(drop)
        .map_err(err)
}

fn read_defo_model(p: &Path) -> Result<(), String> {
    liquid::defo::train::Model::<2>::load(p.parent().unwrap())
        .map(drop)
        .map_err(err)
}

fn read_aligned(p: &Path) -> Result<(), String> {
    liquid::defo::run::read_aligned::<2>(p.parent().unwrap(), p)
        .map(drop)
        .map_err(err)
}

fn read_foreign_particles(p: &Path) -> Result<(), String> {
    io::vtk::read_vtk_particles(p, 3).map(drop).map_err(err)
}

/// The server's request parser (defo-train serve) on raw bytes: a request, or the refusal the
/// server would answer (status and message); never a panic, never an allocation the request's
/// numbers ask for.
fn read_request(p: &Path) -> Result<(), String> {
    let bytes = std::fs::read(p).map_err(err)?;
    let lim = liquid::http::Limits::default();
    liquid::http::parse_request(&bytes, &lim, &|_, _| 1 << 20)
        .map(drop)
        .map_err(|(status, m)| format!("{status}: {m}"))
}

/// (corpus file, reader); a file in a subdirectory is mutated in a copy of that directory.
const TARGETS: &[(&str, Reader)] = &[
    ("frame2.npz", read_frame),
    ("frame3.ply", read_frame),
    ("frame3_ascii.ply", read_frame),
    ("positions.npy", read_frame),
    ("grid2.npz", read_grid),
    ("grid3.npz", read_grid),
    ("grid4.npz", read_grid),
    ("patches.npz", read_patches),
    ("scene.json", read_scene),
    ("sweep.json", read_sweep),
    ("parameters.json", read_parameters),
    ("seq/meta.json", read_sequence),
    ("seq/frame_00001.npz", read_sequence),
    ("seq/solver_state.npz", read_sequence),
    ("umodel/model.json", read_upsample_model),
    ("umodel/model.safetensors", read_upsample_model),
    ("dmodel/model.json", read_defo_model),
    ("dmodel/psi0.npz", read_defo_model),
    ("dmodel/ustar_2.npz", read_defo_model),
    ("aligned/deformations.json", read_aligned),
    ("aligned/ustar_1.npz", read_aligned),
    ("Fluid_1.vtk", read_foreign_particles),
    ("Fluid_2.vtp", read_foreign_particles),
    // ParaView's writers: appended raw zlib, inline LZ4, appended base64 (5 points each)
    ("Fluid_3.vtp", read_foreign_particles),
    ("Fluid_4.vtp", read_foreign_particles),
    ("Fluid_5.vtp", read_foreign_particles),
    ("request.http", read_request),
];

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn mutated_inputs_give_errors_not_panics_or_hangs() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/fuzz");
    let iterations = env_u64("LIQUID_FUZZ_ITERATIONS", 40);
    let seed = env_u64("LIQUID_FUZZ_SEED", 1);
    let verbose = std::env::var_os("LIQUID_FUZZ_VERBOSE").is_some();
    // scenes are sampled: keep a mutated spacing from allocating the machine
    liquid::budget::set(256 << 20, true);
    let d = workdir("fuzz");
    let mut failures: Vec<String> = Vec::new();
    let (mut ok, mut errors) = (0usize, 0usize);
    let clock = Instant::now();
    for (t, &(file, reader)) in TARGETS.iter().enumerate() {
        let original = std::fs::read(corpus.join(file)).unwrap();
        // the unmutated input reads: the corpus is valid
        let place = |k: u64| -> PathBuf {
            let case = d.join(format!("t{t:02}-{k}"));
            match Path::new(file)
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
            {
                Some(sub) => {
                    copy_dir(&corpus.join(sub), &case.join(sub));
                    case.join(file)
                }
                None => {
                    std::fs::create_dir_all(&case).unwrap();
                    case.join(file)
                }
            }
        };
        let first = place(u64::MAX);
        std::fs::write(&first, &original).unwrap();
        assert_eq!(reader(&first), Ok(()), "the corpus file {file} must read");
        std::fs::remove_dir_all(
            first
                .ancestors()
                .nth(1 + file.matches('/').count())
                .unwrap(),
        )
        .unwrap();
        let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (t as u64 + 1) << 32 | 1);
        for k in 0..iterations {
            let inner = file.ends_with(".npz") && rng.below(4) != 0;
            let bytes = match inner {
                true => mutate_npz_member(&original, &mut rng).unwrap(),
                false => mutate(&original, &mut rng),
            };
            let path = place(k);
            std::fs::write(&path, &bytes).unwrap();
            let (tx, rx) = mpsc::channel();
            let p = path.clone();
            std::thread::spawn(move || {
                let r = std::panic::catch_unwind(|| reader(&p));
                let _ = tx.send(r);
            });
            let case_dir = path.ancestors().nth(1 + file.matches('/').count()).unwrap();
            let before = failures.len();
            match rx.recv_timeout(TIME_BOUND) {
                Ok(Ok(Ok(()))) => ok += 1,
                Ok(Ok(Err(msg))) => {
                    errors += 1;
                    if verbose {
                        eprintln!("{file} #{k}: {msg}");
                    }
                    // one line, naming what was read
                    assert!(
                        !msg.contains('\n'),
                        "{file} #{k}: a multi-line error: {msg}"
                    );
                }
                Ok(Err(_)) => {
                    failures.push(format!("{file} #{k}: panicked ({})", case_dir.display()))
                }
                Err(_) => failures.push(format!(
                    "{file} #{k}: took longer than {TIME_BOUND:?} ({})",
                    case_dir.display()
                )),
            }
            // a failing input stays for reproduction, the others go
            if failures.len() == before {
                std::fs::remove_dir_all(case_dir).unwrap();
            } else if failures.len() > 20 {
                break;
            }
        }
    }
    eprintln!(
        "fuzz: {} inputs ({ok} read, {errors} refused) in {:.1} s, seed {seed}",
        ok + errors + failures.len(),
        clock.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "{} failures with LIQUID_FUZZ_SEED={seed} LIQUID_FUZZ_ITERATIONS={iterations}:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
