//! pc-patch over files: `pairs` (training batches from sequences) and `decompose` (per-frame
//! patch files of a whole sequence).

use super::{
    downsample_subset, extract_pair, pair_centers, smoothed_subset, target_motion, DecomposeParams,
    Decomposer, Pair, PairParams, PatchError, Tracked, BAND,
};
use crate::io::outputs::StagedDir;
use crate::io::patches::{write_decomposition, PatchBatch};
use crate::io::sequence::Sequence;
use crate::io::vtk::{pad3, write_points_vtp, write_pvd, PointArray};
use crate::io::{self, IoError};
use crate::particles::Particles;
use crate::spatial::CellGrid;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}: {1}")]
    Patch(String, PatchError),
    #[error("{0}")]
    Usage(String),
}

/// The paper's settings by dimension: (factor r, k_max, n_max) — 2D: 9, 100, 900; 3D: 8,
/// 1280, 10240.
pub fn paper_defaults(dim: usize) -> (f32, usize, usize) {
    match dim {
        2 => (9.0, 100, 900),
        _ => (8.0, 1280, 10240),
    }
}

/// Settings of `pairs`.
#[derive(Debug, Clone)]
pub struct PairOptions {
    /// Up-sampling factor r (points per input point); default by dimension.
    pub factor: Option<f32>,
    /// Patch radius (world units); default `radius_cells` low-res spacings.
    pub radius: Option<f32>,
    pub radius_cells: f32,
    pub k_max: Option<usize>,
    pub n_max: Option<usize>,
    pub per_frame: usize,
    /// Width of the surface band for centres, in low-res spacings.
    pub band_cells: f32,
    /// Smoothing weight λ before down-sampling (0: none).
    pub smooth: f32,
    /// Frames start..end (exclusive), step.
    pub frames: (usize, Option<usize>, usize),
    pub seed: u64,
    pub vtk: bool,
}

/// What `pairs` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairSummary {
    pub patches: usize,
    pub centre_frames: usize,
    pub factor: f32,
    pub radius: f32,
    pub k_max: usize,
    pub n_max: usize,
    pub mean_k: f64,
    pub mean_n: f64,
    /// High-res points per low-res point over the frames used.
    pub point_ratio: f64,
    pub input_truncated: usize,
    pub target_truncated: usize,
    pub seconds: f64,
    /// Of which: choosing centres and extracting patches (no reading, down-sampling, writing).
    pub extract_seconds: f64,
    /// Target motion per frame relative to the patch centre, in patch radii (median, 95th
    /// percentile): paper B's temporal losses want it well under a radius; `pairs` warns when
    /// the 95th percentile exceeds 0.1.
    pub motion_median: f64,
    pub motion_p95: f64,
}

/// The 95th percentile of the target motion per frame (patch radii) above which `pairs` warns.
pub const MOTION_WARN: f64 = 0.1;

fn tracked<const D: usize>(p: Particles<D>) -> Result<Tracked<D>, PatchError> {
    let mut t = Tracked::new(p.pos, p.vel, p.id)?;
    (t.rho, t.p) = (p.rho, p.p);
    Ok(t)
}

/// Frame `i` of a sequence, followed by id.
pub fn read_tracked<const D: usize>(seq: &Sequence, i: usize) -> Result<Tracked<D>, RunError> {
    let path = seq.frame_path(i).display().to_string();
    let c = seq.read(i)?;
    let p = c
        .into_dim::<D>()
        .ok_or_else(|| RunError::Usage(format!("{path}: not a {D}D frame")))?;
    tracked(p).map_err(|e| RunError::Patch(path, e))
}

/// `pairs HIRES [--lowres LOWRES] -o OUT`.
pub fn pairs(
    hi: &Path,
    lo: Option<&Path>,
    out: &Path,
    o: &PairOptions,
) -> Result<PairSummary, RunError> {
    let shi = Sequence::open(hi)?;
    let slo = lo.map(Sequence::open).transpose()?;
    match shi.meta().dim {
        2 => pairs_dim::<2>(&shi, slo.as_ref(), out, o),
        _ => pairs_dim::<3>(&shi, slo.as_ref(), out, o),
    }
}

/// The frame indices A..B step S of a sequence ([`Sequence::select`]): an empty selection is a
/// usage error.
pub fn frame_range(
    seq: &Sequence,
    frames: (usize, Option<usize>, usize),
) -> Result<Vec<usize>, RunError> {
    seq.select(frames).map_err(RunError::Usage)
}

fn pairs_dim<const D: usize>(
    shi: &Sequence,
    slo: Option<&Sequence>,
    out: &Path,
    o: &PairOptions,
) -> Result<PairSummary, RunError> {
    let clock = std::time::Instant::now();
    let (def_factor, def_k, def_n) = paper_defaults(D);
    let factor = o.factor.unwrap_or(def_factor);
    let (k_max, n_max) = (o.k_max.unwrap_or(def_k), o.n_max.unwrap_or(def_n));
    if !(factor > 1.0) || k_max == 0 || n_max == 0 || o.per_frame == 0 || !(o.smooth >= 0.0) {
        return Err(RunError::Usage(
            "--factor must be > 1, --k-max, --n-max and --patches-per-frame ≥ 1, --smooth ≥ 0"
                .into(),
        ));
    }
    if !(factor <= n_max as f32) {
        return Err(RunError::Usage(format!(
            "--factor {factor} is more targets per input point than a patch holds (--n-max \
             {n_max}): the paper's factors are 8 (3D) and 9 (2D)"
        )));
    }
    // every pair holds three frames of k_max inputs (2D features) and n_max targets, padded,
    // and the batch a second copy
    let per_pair = 3.0 * (k_max as f64 * 2.0 * D as f64 + n_max as f64 * D as f64) * 4.0;
    let pairs_at_most = o.per_frame as f64 * shi.len().max(1) as f64;
    crate::budget::check(2.0 * per_pair * pairs_at_most, || {
        format!(
            "{} pairs of at most --k-max {k_max} inputs and --n-max {n_max} targets",
            pairs_at_most
        )
    })
    .map_err(RunError::Usage)?;
    let m = shi.meta();
    if let Some(l) = slo {
        let lm = l.meta();
        if lm.dim != D {
            return Err(RunError::Usage(format!(
                "{} is {}D but {} is {D}D",
                l.dir().display(),
                lm.dim,
                shi.dir().display()
            )));
        }
        if l.len() != shi.len() || (lm.dt_frame - m.dt_frame).abs() > 1e-9 * m.dt_frame {
            return Err(RunError::Usage(format!(
                "{} has {} frames every {} s but {} has {} every {} s: the runs must share their frames",
                l.dir().display(),
                l.len(),
                lm.dt_frame,
                shi.dir().display(),
                shi.len(),
                m.dt_frame
            )));
        }
    }
    let s_hi = m.spacing as f32;
    let s_lo = match slo {
        Some(l) => l.meta().spacing as f32,
        None => s_hi * factor.powf(1.0 / D as f32),
    };
    let radius = o.radius.unwrap_or(o.radius_cells * s_lo);
    if !(radius > 0.0 && radius.is_finite() && o.band_cells > 0.0) {
        return Err(RunError::Usage(format!(
            "the patch radius ({radius}) and --band must be positive"
        )));
    }
    let frames = frame_range(shi, o.frames)?;
    if frames.len() < 3 {
        return Err(RunError::Usage(format!(
            "{}: pairs need at least 3 frames (t − 1, t, t + 1), the selection has {}",
            shi.dir().display(),
            frames.len()
        )));
    }
    let dt = m.dt_frame as f32 * o.frames.2.max(1) as f32;
    let params = PairParams {
        radius,
        k_max,
        n_max,
        dt,
        seed: o.seed,
    };
    // the down-sampled subset is chosen once (first frame) and followed by id
    let mut subset_ids: Option<Vec<i64>> = None;
    let load = |i: usize,
                subset_ids: &mut Option<Vec<i64>>|
     -> Result<(Tracked<D>, Tracked<D>), RunError> {
        let h = read_tracked::<D>(shi, i)?;
        let l = match slo {
            Some(s) => read_tracked::<D>(s, i)?,
            None => {
                let ids = subset_ids.get_or_insert_with(|| {
                    downsample_subset(&h.pos, s_hi, factor, o.seed)
                        .into_iter()
                        .map(|k| h.ids[k])
                        .collect()
                });
                let sub: Vec<usize> = ids.iter().filter_map(|&id| h.find(id)).collect();
                let grid = CellGrid::build(0.5 * s_lo, &h.pos);
                let (pos, vel) = smoothed_subset(&h, &grid, &sub, s_lo, o.smooth);
                h.select(&sub, pos, vel)
            }
        };
        Ok((h, l))
    };
    let bar = crate::cli::progress((frames.len() - 2) as u64, "frames");
    let mut window: Vec<(Tracked<D>, Tracked<D>)> = Vec::new();
    let mut pairs: Vec<(i32, Pair<D>)> = Vec::new();
    let (mut hi_pts, mut lo_pts) = (0usize, 0usize);
    let mut extract_seconds = 0.0;
    for (w, &fi) in frames.iter().enumerate() {
        window.push(load(fi, &mut subset_ids)?);
        if window.len() > 3 {
            window.remove(0);
        }
        if window.len() < 3 {
            continue;
        }
        let t = frames[w - 1];
        let (h1, l1) = (&window[1].0, &window[1].1);
        hi_pts += h1.len();
        lo_pts += l1.len();
        let clock_x = std::time::Instant::now();
        let seed = o.seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let centers = pair_centers(l1, s_lo, o.band_cells * s_lo, radius, o.per_frame, seed);
        let lo_grid = CellGrid::build(0.5 * radius, &l1.pos);
        let hi_grid = CellGrid::build(0.5 * radius, &h1.pos);
        let lo3 = [&window[0].1, &window[1].1, &window[2].1];
        let hi3 = [&window[0].0, &window[1].0, &window[2].0];
        let p = PairParams {
            seed: params.seed ^ t as u64,
            ..params
        };
        let got: Vec<Pair<D>> = centers
            .par_iter()
            .filter_map(|&c| extract_pair(lo3, &lo_grid, hi3, &hi_grid, c, &p))
            .collect();
        pairs.extend(got.into_iter().map(|q| (t as i32, q)));
        extract_seconds += clock_x.elapsed().as_secs_f64();
        bar.inc(1);
    }
    bar.finish_and_clear();
    if pairs.is_empty() {
        return Err(RunError::Usage(format!(
            "{}: no patch centre was found near the surface (is the liquid there, and the band wide enough?)",
            shi.dir().display()
        )));
    }
    let mut batch = assemble::<D>(&pairs, k_max, n_max, radius, dt);
    batch.spacing = Some(s_lo);
    crate::io::patches::write_patch_batch(out, &batch)?;
    if o.vtk {
        write_pair_sample(out, &pairs, k_max, n_max, radius)?;
    }
    let cnt = pairs.len();
    let refs: Vec<&Pair<D>> = pairs.iter().map(|p| &p.1).collect();
    let (motion_median, motion_p95) = target_motion(&refs, n_max).unwrap_or((0.0, 0.0));
    if motion_p95 > MOTION_WARN {
        log::warn!(
            "{}: the targets move up to {motion_p95:.3} patch radii per frame relative to their centre (95th percentile; median {motion_median:.3}), above {MOTION_WARN}: write the simulation at a higher frame rate (or use a larger --radius), or the temporal losses will dominate",
            shi.dir().display()
        );
    }
    let it = pairs.iter().filter(|p| p.1.input_truncated).count();
    let tt = pairs.iter().filter(|p| p.1.target_truncated).count();
    if it + tt > 0 {
        log::warn!(
            "{it} patches had more than k_max = {k_max} inputs and {tt} more than n_max = {n_max} targets: a seeded subset of the same particles in all three frames was kept"
        );
    }
    Ok(PairSummary {
        patches: cnt,
        centre_frames: frames.len() - 2,
        factor,
        radius,
        k_max,
        n_max,
        mean_k: pairs.iter().map(|p| p.1.k as f64).sum::<f64>() / cnt as f64,
        mean_n: pairs.iter().map(|p| p.1.n as f64).sum::<f64>() / cnt as f64,
        point_ratio: hi_pts as f64 / lo_pts.max(1) as f64,
        input_truncated: it,
        target_truncated: tt,
        seconds: clock.elapsed().as_secs_f64(),
        extract_seconds,
        motion_median,
        motion_p95,
    })
}

fn assemble<const D: usize>(
    pairs: &[(i32, Pair<D>)],
    k_max: usize,
    n_max: usize,
    radius: f32,
    dt: f32,
) -> PatchBatch {
    let mut b = PatchBatch {
        dim: D,
        frames: 3,
        k_max,
        n_max,
        features: 2 * D,
        dt,
        ..Default::default()
    };
    for (t, p) in pairs {
        b.x.extend_from_slice(&p.x);
        b.y.extend_from_slice(&p.y);
        b.k.extend([p.k as i32; 3]);
        b.n.extend([p.n as i32; 3]);
        b.center.extend(p.center.iter().flatten());
        b.center_vel.extend(p.center_vel.iter().flatten());
        b.radius.push(radius);
        b.frame.push(*t);
    }
    b
}

/// `OUT_sample.vtp`: the first 16 pairs' inputs and targets at frame t in world coordinates,
/// with `patch` (its index) and `role` (0 input, 1 target).
fn write_pair_sample<const D: usize>(
    out: &Path,
    pairs: &[(i32, Pair<D>)],
    k_max: usize,
    n_max: usize,
    radius: f32,
) -> Result<(), RunError> {
    let (mut pts, mut patch, mut role) = (Vec::new(), Vec::new(), Vec::new());
    for (b, (_, p)) in pairs.iter().take(16).enumerate() {
        let c = p.center[1];
        for row in 0..p.k {
            let o = (k_max + row) * 2 * D;
            pts.push(std::array::from_fn::<f32, D, _>(|a| {
                c[a] + radius * p.x[o + a]
            }));
            patch.push(b as i64);
            role.push(0);
        }
        for row in 0..p.n {
            let o = (n_max + row) * D;
            pts.push(std::array::from_fn::<f32, D, _>(|a| {
                c[a] + radius * p.y[o + a]
            }));
            patch.push(b as i64);
            role.push(1);
        }
    }
    let path = out.with_file_name(format!(
        "{}_sample.vtp",
        out.file_stem().unwrap_or_default().to_string_lossy()
    ));
    write_points_vtp(
        &path,
        pad3(&pts),
        vec![
            PointArray::i64("patch", patch),
            PointArray::i64("role", role),
        ],
    )?;
    Ok(())
}

/// Settings of `decompose`.
#[derive(Debug, Clone)]
pub struct DecomposeOptions {
    pub radius: Option<f32>,
    pub radius_cells: f32,
    pub stride: Option<f32>,
    pub band_cells: f32,
    pub surface_only: bool,
    pub frames: (usize, Option<usize>, usize),
    pub seed: u64,
    pub vtk: bool,
}

impl DecomposeOptions {
    /// The decomposition's parameters for a sequence of particle spacing `s`.
    pub fn params(&self, s: f32) -> DecomposeParams {
        let mut p = DecomposeParams::for_spacing(s);
        p.radius = self.radius.unwrap_or(self.radius_cells * s);
        p.stride = self.stride.unwrap_or(p.radius);
        p.band = self.band_cells * s;
        p.max_depth = p.max_depth.max(2.0 * p.band);
        p.min_separation = 0.5 * p.stride;
        p.surface_only = self.surface_only;
        p.seed = self.seed;
        p
    }
}

/// What `decompose` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DecomposeSummary {
    pub frames: usize,
    pub radius: f32,
    pub mean_patches: f64,
    /// Fraction of the previous frame's centres that persisted, averaged over frames 1…
    pub persistence: f64,
    /// Points outside every patch (surface-only: interior points passed through).
    pub uncovered: usize,
    pub seconds: f64,
    pub files: Vec<PathBuf>,
}

/// The side file of a decomposition directory.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PatchesMeta {
    pub tool: String,
    pub version: String,
    pub input: String,
    pub dim: usize,
    pub radius: f32,
    pub stride: f32,
    pub band: f32,
    pub surface_only: bool,
    /// The input frame each `patches_%05d.npz` belongs to.
    pub frames: Vec<usize>,
}

pub const PATCHES_META: &str = "patches.json";

/// `decompose SEQ -o DIR`.
pub fn decompose(
    seq: &Path,
    out: &Path,
    o: &DecomposeOptions,
) -> Result<DecomposeSummary, RunError> {
    let s = Sequence::open(seq)?;
    frame_range(&s, o.frames)?; // an empty selection is refused before anything is written
                                // built beside `out` and moved into it once complete
    let staged = StagedDir::create(out)?;
    let mut sum = match s.meta().dim {
        2 => decompose_dim::<2>(&s, staged.path(), o),
        _ => decompose_dim::<3>(&s, staged.path(), o),
    }?;
    sum.files = sum.files.iter().map(|p| staged.rebase(p)).collect();
    staged.commit(|name| {
        name == PATCHES_META
            || ["patches_", "centres", "points"]
                .iter()
                .any(|p| name.starts_with(p))
    })?;
    Ok(sum)
}

fn decompose_dim<const D: usize>(
    seq: &Sequence,
    out: &Path,
    o: &DecomposeOptions,
) -> Result<DecomposeSummary, RunError> {
    let clock = std::time::Instant::now();
    let p = o.params(seq.meta().spacing as f32);
    let mut dec =
        Decomposer::<D>::new(p).map_err(|e| RunError::Patch(seq.dir().display().to_string(), e))?;
    let frames = frame_range(seq, o.frames)?;
    io::create_dir_all(out)?;
    let bar = crate::cli::progress(frames.len() as u64, "frames");
    let (mut files, mut pvd_c, mut pvd_p) = (Vec::new(), Vec::new(), Vec::new());
    let (mut total, mut pers, mut pers_n, mut uncovered) = (0usize, 0.0, 0usize, 0usize);
    for (k, &fi) in frames.iter().enumerate() {
        let frame = read_tracked::<D>(seq, fi)?;
        let d = dec.step(&frame);
        let path = out.join(format!("patches_{k:05}.npz"));
        write_decomposition(&path, &d, p.radius)?;
        files.push(path);
        total += d.centers.len();
        uncovered += d.owner.iter().filter(|&&x| x < 0).count();
        if d.previous > 0 {
            pers += d.persisted as f64 / d.previous as f64;
            pers_n += 1;
        }
        if o.vtk {
            let time = fi as f64 * seq.meta().dt_frame;
            let cp = out.join(format!("centres_{k:05}.vtp"));
            write_points_vtp(
                &cp,
                pad3(&d.centers),
                vec![
                    PointArray::i64("patch_id", d.patch_ids.clone()),
                    PointArray::i64(
                        "band",
                        d.kinds.iter().map(|&x| (x == BAND) as i64).collect(),
                    ),
                ],
            )?;
            let pp = out.join(format!("points_{k:05}.vtp"));
            write_points_vtp(
                &pp,
                pad3(&frame.pos),
                vec![
                    PointArray::i64(
                        "patch_id",
                        d.owner
                            .iter()
                            .map(|&x| if x < 0 { -1 } else { d.patch_ids[x as usize] })
                            .collect(),
                    ),
                    PointArray::f32(
                        "surface_distance",
                        1,
                        d.surface_distance
                            .iter()
                            .map(|&x| if x.is_finite() { x } else { -1.0 })
                            .collect(),
                    ),
                ],
            )?;
            pvd_c.push((time, cp));
            pvd_p.push((time, pp));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if o.vtk {
        write_pvd(&out.join("centres.pvd"), &pvd_c)?;
        write_pvd(&out.join("points.pvd"), &pvd_p)?;
    }
    let meta = PatchesMeta {
        tool: "pc-patch".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        input: std::path::absolute(seq.dir())
            .unwrap_or_else(|_| seq.dir().to_path_buf())
            .display()
            .to_string(),
        dim: D,
        radius: p.radius,
        stride: p.stride,
        band: p.band,
        surface_only: p.surface_only,
        frames: frames.clone(),
    };
    io::write_json(&out.join(PATCHES_META), &meta)?;
    Ok(DecomposeSummary {
        frames: frames.len(),
        radius: p.radius,
        mean_patches: total as f64 / frames.len().max(1) as f64,
        persistence: if pers_n > 0 {
            pers / pers_n as f64
        } else {
            1.0
        },
        uncovered,
        seconds: clock.elapsed().as_secs_f64(),
        files,
    })
}

/// Settings of `surface`.
#[derive(Debug, Clone)]
pub struct SurfaceOptions {
    pub frames: usize,
    pub fps: f64,
    /// Sample spacing of the low-resolution input pattern (world units).
    pub spacing: f64,
    /// The ground truth's spacing is `spacing / truth_factor`.
    pub truth_factor: f64,
    pub seed: u64,
    pub vtk: bool,
}

/// What `surface` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SurfaceSummary {
    pub frames: usize,
    pub input_points: usize,
    pub truth_points: usize,
    pub spacing: f64,
    pub truth_spacing: f64,
    pub seconds: f64,
}

/// `surface -o DIR`: paper B's Table 2 data on [`crate::points::blobs::Blobs::table2`]: the
/// low-resolution input `DIR/lo` and the dense ground truth `DIR/truth`, two sequences whose
/// samples are carried along with the animation (ids 0…n−1 in every frame, velocities exact).
pub fn surface(out: &Path, o: &SurfaceOptions) -> Result<SurfaceSummary, RunError> {
    use crate::io::sequence::{Meta, SequenceWriter};
    use crate::points::blobs::Blobs;
    let clock = std::time::Instant::now();
    let scene = Blobs::table2();
    scene.validate().map_err(RunError::Usage)?;
    let truth_spacing = o.spacing / o.truth_factor;
    // candidates: direction, position, order and the disk grid's entry (~64 B each)
    crate::budget::check(scene.candidates(truth_spacing) * 64.0, || {
        format!("the ground-truth pattern at spacing {truth_spacing} (--spacing / --truth-factor)")
    })
    .map_err(RunError::Usage)?;
    let staged = StagedDir::create(out)?;
    let mut counts = [0usize; 2];
    let bar = crate::cli::progress(2 * o.frames as u64, "frames");
    for (k, (name, h)) in [("lo", o.spacing), ("truth", truth_spacing)]
        .into_iter()
        .enumerate()
    {
        let pat = scene.pattern(h, o.seed.wrapping_add(k as u64 * 1000));
        counts[k] = pat.dir.len();
        let mut meta = Meta::new(
            "pc-patch",
            3,
            1.0 / o.fps,
            h,
            scene.domain_min.to_vec(),
            scene.domain_max.to_vec(),
        );
        meta.scene.insert(
            "surface".into(),
            serde_json::to_value(&scene).expect("the scene serialises"),
        );
        let mut w = SequenceWriter::create(&staged.path().join(name), meta, o.vtk)?;
        for f in 0..o.frames {
            let (pos, vel) = scene.frame(&pat, f as f64 / o.fps);
            let p = Particles {
                pos,
                vel,
                id: Some((0..counts[k] as i64).collect()),
                ..Default::default()
            };
            w.write(f, &p)?;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    staged.commit(|name| name == "lo" || name == "truth")?;
    Ok(SurfaceSummary {
        frames: o.frames,
        input_points: counts[0],
        truth_points: counts[1],
        spacing: o.spacing,
        truth_spacing,
        seconds: clock.elapsed().as_secs_f64(),
    })
}
