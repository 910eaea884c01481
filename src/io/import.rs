//! Particle series written by other solvers, converted into sequences: one VTK particle file per
//! frame (`.vtk` legacy, `.vtp`, `.vtu`: SPlisHSPlasH's and DualSPHysics' exports, ParaView's
//! writers) or particle frames we read anyway (`.npz`, `.npy`, `.ply`); or a `.pvd` series of
//! such files, whose timesteps give the frame order and, where evenly spaced, the frame rate.

use super::outputs::StagedDir;
use super::sequence::{Meta, SequenceWriter};
use super::{IoError, Result};
use crate::particles::Cloud;
use std::path::{Path, PathBuf};

/// What `import` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ImportSummary {
    pub dt: f64,
    pub frames: usize,
    pub particles_first: usize,
    pub domain_min: Vec<f64>,
    pub domain_max: Vec<f64>,
}

/// The files in frame order ([`frame_order`]), refusing what would make extra frames: one file
/// given twice (also through another path to it), or two files of the same frame number
/// (`Fluid_2.vtk` beside `Fluid_02.vtk`).
pub fn frame_files(files: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let ordered = frame_order(files);
    let mut seen = std::collections::HashMap::new();
    for f in &ordered {
        let key = std::fs::canonicalize(f).unwrap_or_else(|_| f.clone());
        if let Some(prev) = seen.insert(key, f) {
            return Err(IoError::format(
                f,
                format!(
                    "is given twice (also as {}): each frame file once",
                    prev.display()
                ),
            ));
        }
    }
    for w in ordered.windows(2) {
        if let (Some(a), Some(b)) = (frame_number(&w[0]), frame_number(&w[1])) {
            if a == b {
                return Err(IoError::format(
                    &w[1],
                    format!(
                        "has the frame number {a} of {} too: which one is frame {a}? (give one \
                         series)",
                        w[0].display()
                    ),
                ));
            }
        }
    }
    Ok(ordered)
}

/// The frame files of the input and the time between frames: a `.pvd` (given alone) gives its
/// data sets in timestep order and, when `dt` is `None`, the timesteps' even spacing; other
/// files go through [`frame_files`] and need `dt`.
pub fn series_files(files: &[PathBuf], dt: Option<f64>) -> Result<(Vec<PathBuf>, f64)> {
    let pvd: Vec<&PathBuf> = files
        .iter()
        .filter(|f| super::extension(f) == "pvd")
        .collect();
    let Some(&series) = pvd.first() else {
        let dt = dt.ok_or_else(|| {
            IoError::format(
                &files[0],
                "no frame rate: only a .pvd series says when its frames are (give --fps)",
            )
        })?;
        return Ok((frame_files(files)?, dt));
    };
    if files.len() > 1 {
        return Err(IoError::format(
            series,
            "a .pvd series is imported alone (it lists its frame files itself)",
        ));
    }
    let mut entries = super::vtk::read_pvd(series)?;
    if entries.is_empty() {
        return Err(IoError::format(series, "the series lists no data set"));
    }
    entries.sort_by(|a, b| a.0.total_cmp(&b.0));
    if let Some(w) = entries.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(IoError::format(
            series,
            format!(
                "timestep {} appears twice ({} and {}): series of several parts per step are not                  supported",
                w[0].0,
                w[0].1.display(),
                w[1].1.display()
            ),
        ));
    }
    let steps: Vec<f64> = entries.windows(2).map(|w| w[1].0 - w[0].0).collect();
    let even = steps.first().copied().filter(|&d0| {
        d0 > 0.0 && d0.is_finite() && steps.iter().all(|d| (d - d0).abs() <= 1e-3 * d0)
    });
    let mean = steps.iter().sum::<f64>() / steps.len().max(1) as f64;
    let dt =
        match (dt, even) {
            (Some(dt), Some(e)) => {
                if (dt - mean).abs() > 1e-3 * dt {
                    log::warn!(
                        "{}: its timesteps are {e} apart, --fps says {dt}: --fps is used",
                        series.display()
                    );
                }
                dt
            }
            (Some(dt), None) => dt,
            (None, Some(_)) => mean,
            (None, None) if entries.len() == 1 => {
                return Err(IoError::format(
                    series,
                    "one data set, so no time between frames: give --fps",
                ))
            }
            (None, None) => return Err(IoError::format(
                series,
                "its timesteps are not evenly spaced: give --fps (the frames are then taken as \
                 evenly spaced, in timestep order)",
            )),
        };
    let files: Vec<PathBuf> = entries.into_iter().map(|(_, f)| f).collect();
    if let Some(m) = files.iter().find(|f| !f.is_file()) {
        return Err(IoError::format(
            series,
            format!("lists {}, which does not exist", m.display()),
        ));
    }
    Ok((files, dt))
}

/// The last run of digits in a file's name.
fn frame_number(p: &Path) -> Option<u128> {
    let name = p.file_name()?.to_string_lossy().into_owned();
    name.rsplit(|c: char| !c.is_ascii_digit())
        .find(|s| !s.is_empty())?
        .parse()
        .ok()
}

/// The files in frame order: by the last run of digits in their names (`Fluid_2.vtk` before
/// `Fluid_10.vtk`), then by name.
pub fn frame_order(files: &[PathBuf]) -> Vec<PathBuf> {
    let key = |p: &PathBuf| {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        (frame_number(p), name)
    };
    let mut v = files.to_vec();
    v.sort_by_key(key);
    v
}

/// One frame, and whether it had velocities (a VTK file without a velocity array has none).
fn read_one(path: &Path, dim: usize) -> Result<(Cloud, bool)> {
    let kind = super::extension(path);
    let (cloud, has_vel) = match kind.as_str() {
        "vtk" | "vtp" | "vtu" => super::vtk::read_vtk_particles(path, dim)?,
        _ => (super::frame::read_frame(path)?, true),
    };
    let ids = crate::with_cloud!(&cloud, q => q.id.clone());
    if let Some(mut ids) = ids {
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(IoError::format(
                path,
                format!(
                    "particle id {} appears more than once: ids must name one particle each",
                    w[0]
                ),
            ));
        }
    }
    if cloud.dim() != dim {
        return Err(IoError::format(
            path,
            format!("the frame is {}D, but --dim is {dim}", cloud.dim()),
        ));
    }
    Ok((cloud, has_vel))
}

/// Converts `files` (one frame each, put in [`frame_order`], or one `.pvd`: [`series_files`])
/// into the sequence `out`: frames `dt` seconds apart (`None`: the `.pvd`'s timesteps), particle
/// spacing `spacing`; the domain is the particles' bounds over all frames padded by two
/// spacings. Written beside `out` and moved in on success.
pub fn import_series(
    files: &[PathBuf],
    out: &Path,
    dim: usize,
    dt: Option<f64>,
    spacing: f64,
    vtk: bool,
    mut progress: impl FnMut(usize),
) -> Result<ImportSummary> {
    if files.is_empty() {
        return Err(IoError::format(out, "no input files to import"));
    }
    let (files, dt) = series_files(files, dt)?;
    // first pass: bounds (frames are read twice rather than held in memory)
    let (mut lo, mut hi) = (vec![f64::INFINITY; dim], vec![f64::NEG_INFINITY; dim]);
    let mut first = 0;
    let mut no_vel = 0;
    for (k, f) in files.iter().enumerate() {
        let (c, has_vel) = read_one(f, dim)?;
        if k == 0 {
            first = c.len();
        }
        no_vel += usize::from(!has_vel);
        super::sequence::extend_bounds(&mut lo, &mut hi, &c);
    }
    if no_vel > 0 {
        log::warn!(
            "{} of {} frames have no velocity array (named vel, velocity, v or u): their \
             particles get zero velocity",
            no_vel,
            files.len()
        );
    }
    let pad = 2.0 * spacing;
    let domain_min: Vec<f64> = lo.iter().map(|x| x - pad).collect();
    let domain_max: Vec<f64> = hi.iter().map(|x| x + pad).collect();
    let mut meta = Meta::new(
        "sph-sim import",
        dim,
        dt,
        spacing,
        domain_min.clone(),
        domain_max.clone(),
    );
    meta.scene.insert(
        "imported_from".into(),
        serde_json::json!(files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()),
    );
    let staged = StagedDir::create(out)?;
    let mut w = SequenceWriter::create(staged.path(), meta, vtk)?;
    for (k, f) in files.iter().enumerate() {
        match read_one(f, dim)?.0 {
            Cloud::D2(p) => w.write(k, &p)?,
            Cloud::D3(p) => w.write(k, &p)?,
        };
        progress(k + 1);
    }
    drop(w);
    staged.commit(super::sequence::is_sequence_file)?;
    Ok(ImportSummary {
        dt,
        frames: files.len(),
        particles_first: first,
        domain_min,
        domain_max,
    })
}
