//! eval-metrics over files: frames or sequences in, rows of numbers out as a table, JSON or CSV.

use super::{
    point_metrics, sdf_metrics, sim_frame, PointMetrics, SdfMetrics, SimContext, SimFrame,
};
use crate::grid::AnyGrid;
use crate::io::{self, sequence::Sequence, IoError};
use crate::particles::Cloud;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}")]
    Mismatch(String),
}

/// A frame file or each frame of a sequence directory.
fn frame_list(p: &Path) -> Result<Vec<PathBuf>, ReportError> {
    if p.is_dir() {
        Ok(io::sequence::list_frames(p)?)
    } else {
        Ok(vec![p.to_path_buf()])
    }
}

/// Point metrics of A against B, frame by frame.
pub fn points(a: &Path, b: &Path, eps_rel: f64) -> Result<Vec<PointMetrics>, ReportError> {
    let (fa, fb) = (frame_list(a)?, frame_list(b)?);
    if fa.len() != fb.len() {
        return Err(ReportError::Mismatch(format!(
            "{} has {} frames but {} has {}",
            a.display(),
            fa.len(),
            b.display(),
            fb.len()
        )));
    }
    fa.iter()
        .zip(&fb)
        .map(
            |(pa, pb)| match (io::frame::read_frame(pa)?, io::frame::read_frame(pb)?) {
                (Cloud::D2(x), Cloud::D2(y)) => Ok(point_metrics(&x.pos, &y.pos, eps_rel)),
                (Cloud::D3(x), Cloud::D3(y)) => Ok(point_metrics(&x.pos, &y.pos, eps_rel)),
                (x, y) => Err(ReportError::Mismatch(format!(
                    "{} is {}D but {} is {}D",
                    pa.display(),
                    x.dim(),
                    pb.display(),
                    y.dim()
                ))),
            },
        )
        .collect()
}

/// SDF metrics of grid A against reference B (optionally relative to a baseline C).
pub fn sdf(
    a: &Path,
    b: &Path,
    baseline: Option<&Path>,
    tanh_width: f64,
) -> Result<SdfMetrics, ReportError> {
    let (ga, gb) = (io::grid::read_grid(a)?.grid, io::grid::read_grid(b)?.grid);
    let gc = baseline
        .map(io::grid::read_grid)
        .transpose()?
        .map(|g| g.grid);
    match gb.dim() {
        2 => sdf_dim::<2>(
            &ga,
            &gb,
            gc.as_ref(),
            [a, b, baseline.unwrap_or(b)],
            tanh_width,
        ),
        3 => sdf_dim::<3>(
            &ga,
            &gb,
            gc.as_ref(),
            [a, b, baseline.unwrap_or(b)],
            tanh_width,
        ),
        _ => sdf_dim::<4>(
            &ga,
            &gb,
            gc.as_ref(),
            [a, b, baseline.unwrap_or(b)],
            tanh_width,
        ),
    }
}

fn sdf_dim<'g, const D: usize>(
    a: &'g AnyGrid,
    b: &'g AnyGrid,
    c: Option<&'g AnyGrid>,
    paths: [&Path; 3],
    tanh_width: f64,
) -> Result<SdfMetrics, ReportError> {
    let y = b.as_dim::<D>().expect("dimension chosen from b");
    // a grid comparable with the reference: same dimension, placement, one component
    let like_b = |g: &'g AnyGrid, p: &Path| -> Result<&'g crate::grid::Grid<D>, ReportError> {
        g.as_dim::<D>()
            .filter(|x| {
                x.dims() == y.dims() && x.origin() == y.origin() && x.spacing() == y.spacing()
            })
            .filter(|x| x.ncomp() == 1 && y.ncomp() == 1)
            .ok_or_else(|| {
                ReportError::Mismatch(format!(
                    "{} and {} are not scalar grids of the same placement",
                    p.display(),
                    paths[1].display()
                ))
            })
    };
    let x = like_b(a, paths[0])?;
    let base = c.map(|c| like_b(c, paths[2])).transpose()?;
    Ok(sdf_metrics(x, y, base, tanh_width))
}

/// Per-frame simulation statistics of a sequence.
pub fn sim(dir: &Path) -> Result<Vec<SimFrame>, ReportError> {
    let seq = Sequence::open(dir)?;
    let meta = seq.meta();
    let scene = meta.scene.get("scene");
    let num = |k: &str| scene.and_then(|s| s.get(k)).and_then(|v| v.as_f64());
    let gravity = scene
        .and_then(|s| s.get("gravity"))
        .and_then(|g| g.as_array())
        .map(|g| {
            g.iter()
                .filter_map(|x| x.as_f64())
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        })
        .unwrap_or(9.81);
    let name = scene
        .and_then(|s| s.get("name"))
        .and_then(|n| n.as_str())
        .unwrap_or("");
    // the dam-break column's width a and height / width (Martin & Moyce's n²)
    let extent = |axis: usize| {
        scene
            .and_then(|s| s.get("fluid_boxes"))
            .and_then(|b| b.get(0))
            .and_then(|b| {
                Some(b.get("max")?.get(axis)?.as_f64()? - b.get("min")?.get(axis)?.as_f64()?)
            })
    };
    let (dam_width, dam_aspect) = if name.starts_with("dam-break") {
        let a = extent(0);
        (a, a.zip(extent(1)).map(|(a, h)| h / a))
    } else {
        (None, None)
    };
    let ctx = SimContext {
        rho0: num("rho0").unwrap_or(1000.0),
        spacing: meta.spacing,
        gravity,
        floor: meta.domain_min[1],
        domain_min_x: meta.domain_min[0],
        dam_width,
        dam_aspect,
    };
    (0..seq.len())
        .map(|k| {
            let t = k as f64 * meta.dt_frame;
            Ok(match seq.read(k)? {
                Cloud::D2(p) => sim_frame(k, t, &p, &ctx),
                Cloud::D3(p) => sim_frame(k, t, &p, &ctx),
            })
        })
        .collect()
}

/// A number with 6 significant digits (integers as they are).
fn fmt_num(v: &serde_json::Value) -> String {
    match v.as_f64() {
        Some(x) if !(v.is_i64() || v.is_u64()) => {
            if x == 0.0 {
                "0".into()
            } else if x.abs() >= 1e-3 && x.abs() < 1e6 {
                let digits = (5 - x.abs().log10().floor() as i32).max(0) as usize;
                format!("{x:.digits$}")
            } else {
                format!("{x:.5e}")
            }
        }
        _ => v.to_string(),
    }
}

/// Rows as flat (name, value) lists, for the table and CSV.
pub fn flatten<T: Serialize>(row: &T) -> Vec<(String, String)> {
    let v = serde_json::to_value(row).expect("rows serialise");
    let mut out = Vec::new();
    if let serde_json::Value::Object(m) = v {
        for (k, x) in m {
            let s = match x {
                serde_json::Value::Array(a) => a.iter().map(fmt_num).collect::<Vec<_>>().join(" "),
                serde_json::Value::Number(_) => fmt_num(&x),
                serde_json::Value::String(s) => s,
                serde_json::Value::Null => String::new(),
                other => other.to_string(),
            };
            out.push((k, s));
        }
    }
    out
}

/// The rows' columns (every field any row has, in first-seen order) and each row's values in
/// that order (empty where a row lacks the field, e.g. a reference that ends before the run).
fn columns<T: Serialize>(rows: &[T]) -> (Vec<String>, Vec<Vec<(String, String)>>) {
    let flat: Vec<Vec<(String, String)>> = rows.iter().map(flatten).collect();
    let mut heads: Vec<String> = Vec::new();
    for r in &flat {
        for (k, _) in r {
            if !heads.contains(k) {
                heads.push(k.clone());
            }
        }
    }
    let aligned = flat
        .iter()
        .map(|r| {
            heads
                .iter()
                .map(|h| {
                    let v = r.iter().find(|(k, _)| k == h).map(|(_, v)| v.clone());
                    (h.clone(), v.unwrap_or_default())
                })
                .collect()
        })
        .collect();
    (heads, aligned)
}

/// A readable fixed-width table of rows.
pub fn table<T: Serialize>(rows: &[T]) -> String {
    let (heads, flat) = columns(rows);
    if flat.is_empty() {
        return String::new();
    }
    let width: Vec<usize> = (0..heads.len())
        .map(|c| {
            flat.iter()
                .map(|r| r[c].1.len())
                .chain([heads[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut s = String::new();
    for (c, h) in heads.iter().enumerate() {
        s.push_str(&format!("{:>w$}  ", h, w = width[c]));
    }
    s.push('\n');
    for r in &flat {
        for (c, (_, v)) in r.iter().enumerate() {
            s.push_str(&format!("{:>w$}  ", v, w = width[c]));
        }
        s.push('\n');
    }
    s
}

/// CSV text of rows (header line, one line per row).
pub fn csv<T: Serialize>(rows: &[T]) -> String {
    let (heads, flat) = columns(rows);
    if flat.is_empty() {
        return String::new();
    }
    let mut s = heads.join(",");
    s.push('\n');
    for r in &flat {
        s.push_str(
            &r.iter()
                .map(|(_, v)| {
                    if v.contains(',') {
                        format!("\"{v}\"")
                    } else {
                        v.clone()
                    }
                })
                .collect::<Vec<_>>()
                .join(","),
        );
        s.push('\n');
    }
    s
}

/// Mean over rows of every numeric field.
pub fn mean_of<T: Serialize>(rows: &[T]) -> serde_json::Map<String, serde_json::Value> {
    let mut sums: Vec<(String, f64, usize)> = Vec::new();
    for r in rows {
        if let serde_json::Value::Object(m) = serde_json::to_value(r).expect("rows serialise") {
            for (k, v) in m {
                if let Some(x) = v.as_f64() {
                    match sums.iter_mut().find(|(n, _, _)| *n == k) {
                        Some(e) => {
                            e.1 += x;
                            e.2 += 1;
                        }
                        None => sums.push((k, x, 1)),
                    }
                }
            }
        }
    }
    sums.into_iter()
        .map(|(k, s, n)| (k, serde_json::json!(s / n as f64)))
        .collect()
}

/// Table 1 of paper B on patch batches (docs/FORMATS.md "Patch batches"): generated `y`
/// [B, T, n, D] with counts `n` [B, T] (and optionally `source` [B, T, n], the input point each
/// generated point came from, for L_M) against ground-truth `y`/`n` of the same B and T. A patch's
/// counts are equal over its frames (checked on reading); terms are averaged over patches.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Table1 {
    pub patches: usize,
    pub l_s: f64,
    pub l_n: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub l_m: Option<f64>,
    pub l_2v: f64,
    pub l_2a: f64,
    pub l_ev: f64,
    pub l_ea: f64,
}

struct Patches {
    y: ndarray::ArrayD<f32>,
    n: ndarray::ArrayD<i64>,
    source: Option<ndarray::ArrayD<i64>>,
}

fn read_patches(path: &Path) -> Result<Patches, ReportError> {
    let z = io::npy::NpzIn::open(path)?;
    let y = z.read_f32_finite("y")?;
    io::npy::check_shape(
        path,
        "y",
        y.shape(),
        &[None, None, None, None],
        "[B, T, n_max, D]",
    )?;
    let n = z.read_i64("n")?;
    io::npy::check_shape(
        path,
        "n",
        n.shape(),
        &[Some(y.shape()[0]), Some(y.shape()[1])],
        "[B, T] like 'y'",
    )?;
    let source = match z.has("source") {
        true => {
            let s = z.read_i64("source")?;
            io::npy::check_shape(
                path,
                "source",
                s.shape(),
                &[Some(y.shape()[0]), Some(y.shape()[1]), Some(y.shape()[2])],
                "[B, T, n_max] like 'y'",
            )?;
            Some(s)
        }
        false => None,
    };
    // the invariants every reader of patch files checks (io::patches)
    let (t, n_max) = (y.shape()[1], y.shape()[2]);
    let counts: Vec<i64> = n.iter().copied().collect();
    io::patches::check_counts(path, "n", &counts, t, n_max)?;
    if let Some(s) = &source {
        let flat: Vec<i64> = s.iter().copied().collect();
        io::patches::check_sources(path, &flat, &counts, t, n_max)?;
    }
    Ok(Patches { y, n, source })
}

/// Table 1 metrics of generated against ground-truth patch batches.
pub fn table1(gen: &Path, gt: &Path) -> Result<Table1, ReportError> {
    let (g, t) = (read_patches(gen)?, read_patches(gt)?);
    let (gs, ts) = (g.y.shape().to_vec(), t.y.shape().to_vec());
    if gs[0] != ts[0] || gs[1] != ts[1] || gs[3] != ts[3] {
        return Err(ReportError::Mismatch(format!(
            "{} has shape {:?} but {} has {:?}: patches, frames and dimension must agree",
            gen.display(),
            gs,
            gt.display(),
            ts
        )));
    }
    match gs[3] {
        2 => Ok(table1_dim::<2>(&g, &t)),
        3 => Ok(table1_dim::<3>(&g, &t)),
        d => Err(ReportError::Mismatch(format!(
            "{}: points have {d} coordinates, expected 2 or 3",
            gen.display()
        ))),
    }
}

fn table1_dim<const D: usize>(g: &Patches, t: &Patches) -> Table1 {
    use crate::points::upsample::loss::{patch_loss, LossTerms, LossWeights};
    let (b, tt) = (g.y.shape()[0], g.y.shape()[1]);
    let frames = |p: &Patches, k: usize, n: usize| -> Vec<Vec<[f32; D]>> {
        (0..tt)
            .map(|f| {
                (0..n)
                    .map(|i| std::array::from_fn(|d| p.y[[k, f, i, d]]))
                    .collect()
            })
            .collect()
    };
    // the training loss's terms, as `pc-upsample eval` reports them (one convention)
    let w = LossWeights::evaluation();
    let norm = 1.0 / (t.y.shape()[2].max(1) as f64).powi(2);
    let mut out = Table1 {
        patches: b,
        ..Default::default()
    };
    let (mut lm, mut centres) = (0.0, 0usize);
    for k in 0..b {
        let ng = (0..tt).map(|f| g.n[[k, f]] as usize).min().unwrap_or(0);
        let nt = (0..tt).map(|f| t.n[[k, f]] as usize).min().unwrap_or(0);
        let (gf, tf) = (frames(g, k, ng), frames(t, k, nt));
        // every centre frame c with c ± 1 in range (T = 3: the middle one)
        let cs: Vec<usize> = (1..tt.saturating_sub(1)).collect();
        let mut sum = LossTerms::default();
        for &c in &cs {
            let gen: [&[[f32; D]]; 3] = std::array::from_fn(|f| &gf[c + f - 1][..]);
            let tgt: [&[[f32; D]]; 3] = std::array::from_fn(|f| &tf[c + f - 1][..]);
            let mut terms = patch_loss(gen, tgt, 1, &w, None);
            terms.l_n *= norm;
            sum.add(&terms);
            if let Some(src) = &g.source {
                let groups: Vec<usize> = (0..ng).map(|i| src[[k, c, i]].max(0) as usize).collect();
                if !groups.is_empty() {
                    lm += super::temporal::mingling(&gf[c], &groups);
                }
            }
        }
        centres += cs.len();
        for (o, v) in [
            (&mut out.l_s, sum.l_s),
            (&mut out.l_n, sum.l_n),
            (&mut out.l_2v, sum.l_2v),
            (&mut out.l_2a, sum.l_2a),
            (&mut out.l_ev, sum.l_ev),
            (&mut out.l_ea, sum.l_ea),
        ] {
            *o += v;
        }
    }
    let cf = centres.max(1) as f64;
    for v in [
        &mut out.l_s,
        &mut out.l_n,
        &mut out.l_2v,
        &mut out.l_2a,
        &mut out.l_ev,
        &mut out.l_ea,
    ] {
        *v /= cf;
    }
    out.l_m = g.source.as_ref().map(|_| lm / cf);
    out
}

/// One latent dump's measure: ∫ x·f(x) dx and f itself (x = 0 … T/2 cycles per sequence).
#[derive(Debug, Clone, Serialize)]
pub struct LatentRow {
    pub dump: String,
    /// The reading asked for (`paper` by default): appendix C read literally.
    pub reading: String,
    pub latent_frequency: f64,
    /// Its 5–95% bootstrap interval over sequences (200 resamplings).
    pub interval: [f64; 2],
    /// Both readings: the paper's (one averaged series, unnormalised ∫x·f(x)) and the mean
    /// frequency of the per-dimension spectra.
    pub paper_frequency: f64,
    pub mean_frequency_per_dimension: f64,
    #[serde(skip)]
    pub spectrum: Vec<f64>,
}

/// How `eval-metrics latent` reads appendix C.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LatentReading {
    /// The components averaged over the sequences into one series, mean subtracted,
    /// normalised by its maximum, the unnormalised ∫x·f(x) (the paper's numbers' scale).
    Paper,
    /// Per latent dimension a normalised curve, spectra summed and normalised: a mean
    /// frequency in cycles per sequence.
    PerDimension,
}

/// Latent temporal frequency of a dump `[S, T, D]` (float NPY), in `reading`, with a bootstrap
/// interval over sequences.
pub fn latent(path: &Path, reading: LatentReading) -> Result<LatentRow, ReportError> {
    let a = io::npy::read_npy(path)?;
    io::npy::check_finite(path, "", &a)?;
    let shape = a.shape().to_vec();
    if shape.len() != 3 || shape[1] < 2 {
        return Err(ReportError::Mismatch(format!(
            "{}: latent dump has shape {shape:?}, expected [S, T ≥ 2, D]",
            path.display()
        )));
    }
    let a = a.into_f32();
    let seqs: Vec<Vec<Vec<f32>>> = (0..shape[0])
        .map(|s| {
            (0..shape[1])
                .map(|t| (0..shape[2]).map(|d| a[[s, t, d]]).collect())
                .collect()
        })
        .collect();
    use super::temporal::{bootstrap_sequences, latent_frequency_paper, latent_spectrum};
    let empty =
        || ReportError::Mismatch(format!("{}: empty or constant latent dump", path.display()));
    let per_dim = latent_spectrum(&seqs).ok_or_else(empty)?;
    let mean_freq = |f: &[f64]| f.iter().enumerate().map(|(x, f)| x as f64 * f).sum::<f64>();
    let (paper, paper_f) = latent_frequency_paper(&seqs).ok_or_else(empty)?;
    let per_dim_freq = mean_freq(&per_dim);
    let (value, spectrum, name) = match reading {
        LatentReading::Paper => (paper, paper_f, "paper"),
        LatentReading::PerDimension => (per_dim_freq, per_dim, "per-dimension"),
    };
    let interval = bootstrap_sequences(&seqs, 200, 0x7A11, |l| match reading {
        LatentReading::Paper => latent_frequency_paper(l).map(|r| r.0),
        LatentReading::PerDimension => latent_spectrum(l).map(|f| mean_freq(&f)),
    })
    .unwrap_or((value, value));
    Ok(LatentRow {
        dump: path.display().to_string(),
        reading: name.into(),
        latent_frequency: value,
        interval: [interval.0, interval.1],
        paper_frequency: paper,
        mean_frequency_per_dimension: per_dim_freq,
        spectrum,
    })
}

/// The spectra f(x) of latent dumps as curves for [`super::plot::overlay`], named by file stem.
pub fn latent_curves(rows: &[LatentRow]) -> Vec<super::plot::Curve> {
    rows.iter()
        .map(|r| super::plot::Curve {
            name: format!(
                "{} (∫x·f = {:.2})",
                Path::new(&r.dump)
                    .file_stem()
                    .map_or(r.dump.clone(), |s| s.to_string_lossy().into_owned()),
                r.latent_frequency
            ),
            points: r
                .spectrum
                .iter()
                .enumerate()
                .map(|(x, &f)| (x as f64, f))
                .collect(),
            markers: false,
        })
        .collect()
}

/// One frame of `clean`: how much of a sequence lies where liquid cannot be, and how clumped it is.
#[derive(Debug, Clone, Serialize)]
pub struct CleanFrame {
    pub frame: usize,
    pub particles: usize,
    /// Points outside the tank (meta.json's domain) or inside an obstacle (`scene.obstacles`).
    pub outside: usize,
    /// The farthest of them from the region, in particle spacings (0 when none).
    pub max_outside_spacings: f64,
    /// Fraction of points with another point closer than 0.25 particle spacings.
    pub clumped: f64,
}

/// `clean SEQ`: per frame, the points outside the tank or inside obstacles, and the clumping
/// (fraction of points within 0.25 spacings of another; the spacing is meta.json's).
pub fn clean(dir: &Path) -> Result<Vec<CleanFrame>, ReportError> {
    let seq = Sequence::open(dir)?;
    let meta = seq.meta();
    let mpath = dir.join("meta.json");
    fn frame<const D: usize>(
        k: usize,
        pos: &[[f32; D]],
        meta: &io::sequence::Meta,
        mpath: &Path,
    ) -> Result<CleanFrame, ReportError> {
        use crate::points::confine::{clumped_fraction, Confinement};
        let c = Confinement::<D>::new(&meta.domain_min, &meta.domain_max, &meta.obstacles(), 0.0)
            .map_err(|e| IoError::format(mpath, e))?;
        let s = meta.spacing as f32;
        let (mut outside, mut far) = (0usize, 0f64);
        for p in pos {
            if !c.contains(p) {
                outside += 1;
                let mut q = *p;
                c.project(&mut q);
                let d = crate::vecn::norm2(crate::vecn::sub(q, *p)).sqrt() as f64;
                far = far.max(d / s as f64);
            }
        }
        Ok(CleanFrame {
            frame: k,
            particles: pos.len(),
            outside,
            max_outside_spacings: far,
            clumped: clumped_fraction(pos, 0.25 * s),
        })
    }
    (0..seq.len())
        .map(|k| match seq.read(k)? {
            Cloud::D2(p) => frame(k, &p.pos, meta, &mpath),
            Cloud::D3(p) => frame(k, &p.pos, meta, &mpath),
        })
        .collect()
}

/// Table 2 of paper B on two sequence directories (ground-truth frames index-aligned in time).
pub fn surface(gen: &Path, gt: &Path) -> Result<super::temporal::Table2, ReportError> {
    let (fa, fb) = (frame_list(gen)?, frame_list(gt)?);
    if fa.len() != fb.len() || fa.len() < 3 {
        return Err(ReportError::Mismatch(format!(
            "{} has {} frames and {} has {}: Table 2 needs equally long sequences of at least 3 frames",
            gen.display(),
            fa.len(),
            gt.display(),
            fb.len()
        )));
    }
    let read_all = |files: &[PathBuf]| -> Result<Vec<Cloud>, ReportError> {
        files
            .iter()
            .map(|f| Ok(io::frame::read_frame(f)?))
            .collect()
    };
    let (ca, cb) = (read_all(&fa)?, read_all(&fb)?);
    let n0 = cb[0].len();
    if let Some(k) = cb.iter().position(|c| c.len() != n0) {
        return Err(ReportError::Mismatch(format!(
            "{}: ground-truth frame {k} has {} samples, frame 0 has {n0}",
            gt.display(),
            cb[k].len()
        )));
    }
    // every frame's positions as D-dimensional points, None if any frame has another dimension
    fn positions<const D: usize>(v: &[Cloud]) -> Option<Vec<Vec<[f32; D]>>> {
        v.iter()
            .map(|c| c.clone().into_dim::<D>().map(|p| p.pos))
            .collect()
    }
    if let (Some(a), Some(b)) = (positions::<2>(&ca), positions::<2>(&cb)) {
        return Ok(super::temporal::table2(&a, &b));
    }
    if let (Some(a), Some(b)) = (positions::<3>(&ca), positions::<3>(&cb)) {
        return Ok(super::temporal::table2(&a, &b));
    }
    Err(ReportError::Mismatch(format!(
        "{} and {} mix 2D and 3D frames",
        gen.display(),
        gt.display()
    )))
}

/// The per-frame curves of rows for plotting: x = row index, one series per numeric field that
/// changes over the rows (counters such as frame, time and sizes excluded), at most 6.
/// A dam break's front x/a (and column height y/a) against T = t·sqrt(2g/a), with Martin &
/// Moyce's measured front for n² = 2 columns; `None` when the rows are not a dam break's.
pub fn dam_break_curves(rows: &[SimFrame]) -> Option<Vec<super::plot::Curve>> {
    use super::plot::Curve;
    let pts = |f: fn(&SimFrame) -> Option<f64>| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| Some((r.t_dimensionless?, f(r)?)))
            .collect()
    };
    let front = pts(|r| r.front);
    if front.len() < 2 {
        return None;
    }
    let mut curves = vec![Curve {
        name: "front x/a (this run)".into(),
        points: front,
        markers: false,
    }];
    if rows.iter().any(|r| r.front_martin_moyce.is_some()) {
        curves.push(Curve {
            name: "front, Martin & Moyce 1952 (n² = 2, measured)".into(),
            points: super::MARTIN_MOYCE_FRONT.to_vec(),
            markers: true,
        });
    }
    curves.push(Curve {
        name: "column height y/a (this run)".into(),
        points: pts(|r| r.column_height),
        markers: false,
    });
    Some(curves)
}

pub fn curves<T: Serialize>(rows: &[T]) -> (Vec<f64>, Vec<(String, Vec<f64>)>) {
    let skip = [
        "frame",
        "time",
        "particles",
        "n_a",
        "n_b",
        "emd_matched",
        "frames",
        "patches",
        "t_dimensionless",
    ];
    let objs: Vec<serde_json::Map<String, serde_json::Value>> = rows
        .iter()
        .filter_map(|r| match serde_json::to_value(r) {
            Ok(serde_json::Value::Object(m)) => Some(m),
            _ => None,
        })
        .collect();
    let x: Vec<f64> = (0..objs.len()).map(|i| i as f64).collect();
    let mut series = Vec::new();
    if let Some(first) = objs.first() {
        for k in first.keys() {
            if skip.contains(&k.as_str()) || first[k].as_f64().is_none() {
                continue;
            }
            let y: Vec<f64> = objs
                .iter()
                .map(|o| o.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN))
                .collect();
            let lo = y
                .iter()
                .cloned()
                .filter(|v| v.is_finite())
                .fold(f64::INFINITY, f64::min);
            let hi = y
                .iter()
                .cloned()
                .filter(|v| v.is_finite())
                .fold(f64::NEG_INFINITY, f64::max);
            if hi > lo && series.len() < 6 {
                series.push((k.clone(), y));
            }
        }
    }
    (x, series)
}

/// Jitter and hand-overs of an upsampled sequence `up` (written by `pc-upsample run`, with
/// `source`, `branch` and `patch` per point) against the input sequence `lo` it was made from
/// ([`super::jitter`]): per frame pair and pooled. The input frame of each output frame is
/// meta.json's `settings.input_frames` (else the same index).
pub fn jitter(
    up: &Path,
    lo: &Path,
) -> Result<(Vec<super::jitter::JitterRow>, super::jitter::JitterRow), ReportError> {
    use super::jitter::{LoFrame, UpFrame};
    let (su, sl) = (
        io::sequence::Sequence::open(up)?,
        io::sequence::Sequence::open(lo)?,
    );
    let dim = su.meta().dim;
    if sl.meta().dim != dim {
        return Err(ReportError::Mismatch(format!(
            "{} is {}D but {} is {}D",
            up.display(),
            dim,
            lo.display(),
            sl.meta().dim
        )));
    }
    let input_frames: Vec<usize> = su
        .meta()
        .settings
        .get("input_frames")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_else(|| (0..su.len()).collect());
    if su.len() < 2 {
        return Err(ReportError::Mismatch(format!(
            "{}: jitter needs at least 2 frames, it has {}",
            up.display(),
            su.len()
        )));
    }
    let mpath = su.dir().join("meta.json");
    let lo_index = |k: usize| -> Result<usize, ReportError> {
        match input_frames.get(k) {
            Some(&i) if i < sl.len() => Ok(i),
            _ => Err(ReportError::Mismatch(format!(
                "{}: output frame {k} was made from input frame {}, but {} has {} frames: \
                 another input sequence?",
                mpath.display(),
                input_frames.get(k).map_or("?".into(), |i| i.to_string()),
                lo.display(),
                sl.len()
            ))),
        }
    };
    fn frames<const D: usize>(
        su: &io::sequence::Sequence,
        sl: &io::sequence::Sequence,
        lo_index: &dyn Fn(usize) -> Result<usize, ReportError>,
    ) -> Result<(Vec<UpFrame<D>>, Vec<LoFrame<D>>), ReportError> {
        let (mut ups, mut los) = (Vec::new(), Vec::new());
        for k in 0..su.len() {
            let path = su.frame_path(k);
            let u = su.read(k)?.into_dim::<D>().expect("dimension checked");
            let n_lo;
            let l = {
                let i = lo_index(k)?;
                let p = sl.read(i)?.into_dim::<D>().expect("dimension checked");
                n_lo = p.pos.len();
                let ids = p.id.clone().unwrap_or_else(|| (0..n_lo as i64).collect());
                LoFrame { pos: p.pos, ids }
            };
            let need = |name: &str, v: Option<Vec<i64>>| {
                v.ok_or_else(|| {
                    ReportError::Mismatch(format!(
                        "{}: no '{name}' array: jitter needs the identities pc-upsample run \
                         writes (source, branch, patch)",
                        path.display()
                    ))
                })
            };
            let source = need("source", u.source)?;
            if let Some(&s) = source.iter().find(|&&s| s < 0 || s as usize >= n_lo) {
                return Err(ReportError::Mismatch(format!(
                    "{}: source {s} is not a point of the input frame ({n_lo} points)",
                    path.display()
                )));
            }
            ups.push(UpFrame {
                pos: u.pos,
                source,
                branch: need("branch", u.branch)?,
                patch: need("patch", u.patch)?,
            });
            los.push(l);
        }
        Ok((ups, los))
    }
    let (h, s) = (su.meta().spacing, sl.meta().spacing);
    Ok(match dim {
        2 => {
            let (u, l) = frames::<2>(&su, &sl, &lo_index)?;
            super::jitter::jitter(&u, &l, h, s)
        }
        _ => {
            let (u, l) = frames::<3>(&su, &sl, &lo_index)?;
            super::jitter::jitter(&u, &l, h, s)
        }
    })
}
