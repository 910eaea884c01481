//! Sequences: a directory of `frame_%05d.npz` (numbered from 0 without gaps) plus `meta.json`;
//! with `--vtk` also `frame_%05d.vtp` and a `frames.pvd` time series. A directory of
//! `frame_%05d.ply` (and no `.npz` frames) is read as a sequence too. Of `meta.json`, readers
//! need only `dim`, `dt_frame` and `spacing` (data converted from other solvers has no
//! provenance); a missing domain defaults to the particles' bounds over all frames, padded by
//! two spacings.

use super::{IoError, Result};
use crate::particles::{Cloud, Particles};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::path::{Path, PathBuf};

/// `meta.json`: what produced a sequence and how to place it in space and time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// The tool that wrote the sequence (empty for data made elsewhere).
    #[serde(default)]
    pub tool: String,
    /// That tool's version.
    #[serde(default)]
    pub version: String,
    /// Its command line.
    #[serde(default)]
    pub args: Vec<String>,
    /// Spatial dimension, 2 or 3.
    pub dim: usize,
    /// Time between frames (seconds).
    pub dt_frame: f64,
    /// Particle spacing (world units).
    pub spacing: f64,
    /// Domain corners (world units), `dim` entries each (on reading, empty: from the frames).
    #[serde(default)]
    pub domain_min: Vec<f64>,
    #[serde(default)]
    pub domain_max: Vec<f64>,
    /// Normalised scene parameters α, if the run is part of a sweep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<Vec<f64>>,
    /// Scene description and physical parameters (free form).
    #[serde(default, skip_serializing_if = "Map::is_empty")]
    pub scene: Map<String, Value>,
    /// The resolved settings of the run that wrote it (paths absolute), where a tool compares
    /// runs by what they do rather than by their command lines (`pc-upsample run --part`).
    #[serde(default, skip_serializing_if = "Map::is_empty")]
    pub settings: Map<String, Value>,
}

/// A box's `(min, max)` corners.
type Corners = (Vec<f64>, Vec<f64>);

impl Meta {
    /// The solid boxes `(min, max)` inside the domain, as sph-sim records them
    /// (`scene.scene.obstacles`); none for sequences written by other tools. Checked on reading
    /// ([`Meta::checked_obstacles`]), so a malformed entry never reaches here.
    pub fn obstacles(&self) -> Vec<(Vec<f64>, Vec<f64>)> {
        self.checked_obstacles().unwrap_or_default()
    }

    /// The obstacles, or what is wrong with an entry: each needs `min` and `max` of `dim` finite
    /// numbers with min < max on every axis.
    fn checked_obstacles(&self) -> std::result::Result<Vec<Corners>, String> {
        let Some(list) = self.scene.get("scene").and_then(|s| s.get("obstacles")) else {
            return Ok(vec![]);
        };
        let list = list
            .as_array()
            .ok_or("'scene.obstacles' is not a list of boxes")?;
        let corner = |b: &Value, k: &str, i: usize| -> std::result::Result<Vec<f64>, String> {
            let v: Option<Vec<f64>> = b
                .get(k)
                .and_then(|v| v.as_array())
                .and_then(|a| a.iter().map(|x| x.as_f64()).collect());
            match v {
                Some(v) if v.len() == self.dim && v.iter().all(|x| x.is_finite()) => Ok(v),
                _ => Err(format!(
                    "obstacle {i}: '{k}' is not {} finite numbers",
                    self.dim
                )),
            }
        };
        list.iter()
            .enumerate()
            .map(|(i, b)| {
                let (lo, hi) = (corner(b, "min", i)?, corner(b, "max", i)?);
                if lo.iter().zip(&hi).any(|(a, b)| a >= b) {
                    return Err(format!("obstacle {i}: min {lo:?} is not below max {hi:?}"));
                }
                Ok((lo, hi))
            })
            .collect()
    }

    /// A meta record for `tool` with this crate's version and the process's arguments.
    pub fn new(
        tool: &str,
        dim: usize,
        dt_frame: f64,
        spacing: f64,
        domain_min: Vec<f64>,
        domain_max: Vec<f64>,
    ) -> Self {
        Meta {
            tool: tool.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            args: std::env::args().collect(),
            dim,
            dt_frame,
            spacing,
            domain_min,
            domain_max,
            alpha: None,
            scene: Map::new(),
            settings: Map::new(),
        }
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |m: String| Err(IoError::format(path, m));
        if self.dim != 2 && self.dim != 3 {
            return bad(format!("'dim' is {}, expected 2 or 3", self.dim));
        }
        if !(self.dt_frame.is_finite() && self.dt_frame > 0.0) {
            return bad(format!(
                "'dt_frame' is {}, expected a positive number",
                self.dt_frame
            ));
        }
        if !(self.spacing.is_finite() && self.spacing > 0.0) {
            return bad(format!(
                "'spacing' is {}, expected a positive number",
                self.spacing
            ));
        }
        for (name, v) in [
            ("domain_min", &self.domain_min),
            ("domain_max", &self.domain_max),
        ] {
            if v.len() != self.dim || v.iter().any(|x| !x.is_finite()) {
                return bad(format!(
                    "'{name}' is {v:?}, expected {} finite numbers",
                    self.dim
                ));
            }
        }
        if self
            .domain_min
            .iter()
            .zip(&self.domain_max)
            .any(|(a, b)| a >= b)
        {
            return bad(format!(
                "empty domain: {:?} to {:?}",
                self.domain_min, self.domain_max
            ));
        }
        self.checked_obstacles()
            .map_err(|m| IoError::format(path, m))?;
        Ok(())
    }
}

/// Grows the box `lo`..`hi` (one entry per axis of the cloud) to hold the cloud's particles.
pub(crate) fn extend_bounds(lo: &mut [f64], hi: &mut [f64], c: &Cloud) {
    crate::with_cloud!(c, p => for x in &p.pos {
        for (a, &v) in x.iter().enumerate() {
            lo[a] = lo[a].min(v as f64);
            hi[a] = hi[a].max(v as f64);
        }
    });
}

/// File name of frame `i`.
pub fn frame_name(i: usize) -> String {
    format!("frame_{i:05}.npz")
}

fn frame_index(name: &str, ext: &str) -> Option<usize> {
    let digits = name.strip_prefix("frame_")?.strip_suffix(ext)?;
    if digits.len() >= 5 && digits.bytes().all(|b| b.is_ascii_digit()) {
        digits.parse().ok()
    } else {
        None
    }
}

/// The frame files of a sequence directory in order (`frame_%05d.npz`, or `frame_%05d.ply` when
/// there are no `.npz` frames); errors on a missing directory, no frames, or a gap in the
/// numbering.
pub fn list_frames(dir: &Path) -> Result<Vec<PathBuf>> {
    match list_frames_ext(dir, ".npz") {
        Err(IoError::Format { ref msg, .. }) if msg.starts_with("no frame_") => {
            list_frames_ext(dir, ".ply").map_err(|e| match e {
                IoError::Format { ref msg, .. } if msg.starts_with("no frame_") => {
                    IoError::format(dir, "no frame_NNNNN.npz (or .ply) files in this directory")
                }
                other => other,
            })
        }
        other => other,
    }
}

fn list_frames_ext(dir: &Path, ext: &str) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        let msg = if dir.exists() {
            "not a directory (expected a sequence directory)"
        } else {
            "no such directory"
        };
        return Err(IoError::format(dir, msg));
    }
    let mut idx = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        if let Some(i) = entry.file_name().to_str().and_then(|n| frame_index(n, ext)) {
            idx.push(i);
        }
    }
    idx.sort_unstable();
    if idx.is_empty() {
        return Err(IoError::format(
            dir,
            format!("no frame_NNNNN{ext} files in this directory"),
        ));
    }
    if let Some(dup) = idx.windows(2).find(|w| w[0] == w[1]) {
        return Err(IoError::format(
            dir,
            format!("frame {} appears twice (different digit counts)", dup[0]),
        ));
    }
    if let Some(missing) = (0..idx.len()).find(|&k| idx[k] != k) {
        return Err(IoError::format(
            dir,
            format!(
                "{} is missing: frames must be numbered from 0 without gaps (found {} frames, numbers {} to {})",
                Path::new(&frame_name(missing)).with_extension(&ext[1..]).display(),
                idx.len(),
                idx[0],
                idx[idx.len() - 1]
            ),
        ));
    }
    Ok(idx
        .into_iter()
        .map(|i| dir.join(frame_name(i)).with_extension(&ext[1..]))
        .collect())
}

/// An existing sequence on disk.
#[derive(Debug, Clone)]
pub struct Sequence {
    dir: PathBuf,
    meta: Meta,
    frames: Vec<PathBuf>,
}

impl Sequence {
    /// Opens a sequence directory: reads and validates `meta.json` and lists the frames.
    pub fn open(dir: &Path) -> Result<Self> {
        let frames = list_frames(dir)?;
        let meta_path = dir.join("meta.json");
        if !meta_path.is_file() {
            return Err(IoError::format(
                &meta_path,
                "missing: a sequence directory needs its meta.json; for data made elsewhere \
                 '{\"dim\": 3, \"dt_frame\": 0.02, \"spacing\": 0.01}' (seconds between frames, \
                 particle spacing) suffices",
            ));
        }
        let mut meta: Meta = super::read_json(&meta_path)?;
        let domain_given = !(meta.domain_min.is_empty() && meta.domain_max.is_empty());
        if !domain_given {
            // a placeholder that passes validation; replaced by the frames' bounds below
            meta.domain_min = vec![0.0; meta.dim];
            meta.domain_max = vec![1.0; meta.dim];
        }
        meta.validate(&meta_path)?;
        let mut seq = Sequence {
            dir: dir.to_path_buf(),
            meta,
            frames,
        };
        if !domain_given {
            let (lo, hi) = seq.bounds()?;
            let pad = 2.0 * seq.meta.spacing;
            seq.meta.domain_min = lo.iter().map(|x| x - pad).collect();
            seq.meta.domain_max = hi.iter().map(|x| x + pad).collect();
        }
        Ok(seq)
    }

    /// The particles' bounds over all frames.
    fn bounds(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let d = self.meta.dim;
        let (mut lo, mut hi) = (vec![f64::INFINITY; d], vec![f64::NEG_INFINITY; d]);
        for i in 0..self.len() {
            extend_bounds(&mut lo, &mut hi, &self.read(i)?);
        }
        Ok((lo, hi))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
    pub fn meta(&self) -> &Meta {
        &self.meta
    }
    pub fn len(&self) -> usize {
        self.frames.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
    pub fn frame_path(&self, i: usize) -> &Path {
        &self.frames[i]
    }

    /// The frame indices a `--frames A:B:S` selection picks (B exclusive; `None` is the end; a B
    /// past the end stops at the end, as a slice does). A selection that picks no frame (A at or
    /// past the end) is an error message naming the directory: every tool refuses it as a usage
    /// error before it writes anything.
    pub fn select(
        &self,
        frames: (usize, Option<usize>, usize),
    ) -> std::result::Result<Vec<usize>, String> {
        select_frames(self.len(), frames).map_err(|e| format!("{}: {e}", self.dir.display()))
    }

    /// Reads frame `i`, checking its dimension against `meta.json`.
    pub fn read(&self, i: usize) -> Result<Cloud> {
        let path = &self.frames[i];
        let c = super::frame::read_frame(path)?;
        if c.dim() != self.meta.dim {
            return Err(IoError::format(
                path,
                format!(
                    "frame is {}D but meta.json says dim = {}",
                    c.dim(),
                    self.meta.dim
                ),
            ));
        }
        Ok(c)
    }
}

/// Writes a sequence frame by frame. `meta.json` is written first; with `vtk`, each frame also
/// gets a `.vtp` and `frames.pvd` is rewritten after each frame, so a partial run already plays
/// in ParaView.
pub struct SequenceWriter {
    dir: PathBuf,
    meta: Meta,
    vtk: bool,
    ply: Option<super::ply::PlyEncoding>,
    pvd: Vec<(f64, PathBuf)>,
    /// frames.pvd was written for the whole series up front ([`SequenceWriter::join`]).
    fixed_pvd: bool,
}

/// Whether a file name is one of a sequence's own files (frames of every kind, `frames.pvd`).
pub fn is_sequence_file(name: &str) -> bool {
    super::outputs::is_series_file(
        name,
        "frame_",
        &[".npz", ".vtp", ".ply"],
        &["frames.pvd", SOLVER_STATE, "geometry.vtp"],
    )
}

/// The file beside sph-sim's frames that holds what a frame does not (see [`SolverState`]).
pub const SOLVER_STATE: &str = "solver_state.npz";

/// What sph-sim needs beyond frame `frame` to continue a run so that it gives the bytes of an
/// uninterrupted one: the simulated time (the sum of the steps, not `frame / fps`), the step
/// count (it schedules the z-order sorts) and the particles' ids in the solver's internal
/// order (it fixes every neighbour sum's order). Written after every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverState {
    pub frame: usize,
    pub time: f64,
    pub steps: u64,
    pub order: Vec<i64>,
    /// The next id an emitter gives (None in states written before emitters existed).
    pub next_id: Option<i64>,
    /// Layers emitted per emitter.
    pub layers: Vec<i64>,
    /// The particles still kinematic at an inlet: (id, emitter, layer, site).
    pub kinematic: Vec<[i64; 4]>,
}

/// Writes `dir/solver_state.npz` (atomically).
pub fn write_solver_state(dir: &Path, s: &SolverState) -> Result<()> {
    use ndarray::Array1;
    let mut z = super::npy::NpzOut::create(&dir.join(SOLVER_STATE), false)?;
    z.add_i64("frame", &Array1::from(vec![s.frame as i64]))?;
    z.add_f64("time", &Array1::from(vec![s.time]))?;
    z.add_i64("steps", &Array1::from(vec![s.steps as i64]))?;
    z.add_i64("order", &Array1::from(s.order.clone()))?;
    if let Some(id) = s.next_id {
        z.add_i64("next_id", &Array1::from(vec![id]))?;
    }
    z.add_i64("layers", &Array1::from(s.layers.clone()))?;
    let kin: Vec<i64> = s.kinematic.iter().flatten().copied().collect();
    let kin = ndarray::Array2::from_shape_vec((s.kinematic.len(), 4), kin).expect("four columns");
    z.add_i64("kinematic", &kin)?;
    z.finish()
}

/// Reads `dir/solver_state.npz`; `None` when there is none.
pub fn read_solver_state(dir: &Path) -> Result<Option<SolverState>> {
    let path = dir.join(SOLVER_STATE);
    if !path.is_file() {
        return Ok(None);
    }
    let z = super::npy::NpzIn::open(&path)?;
    let scalar = |name: &str| -> Result<i64> {
        let a = z.read_i64(name)?;
        match a.as_slice() {
            Some([v]) if *v >= 0 => Ok(*v),
            _ => Err(IoError::format(
                &path,
                format!("'{name}' must be one non-negative integer"),
            )),
        }
    };
    let (frame, steps) = (scalar("frame")?, scalar("steps")?);
    let time = z.read_f64_finite("time")?;
    let time = match time.as_slice() {
        Some([t]) if *t >= 0.0 => *t,
        _ => {
            return Err(IoError::format(
                &path,
                "'time' must be one non-negative number",
            ))
        }
    };
    let order = super::npy::into_flat(z.read_i64("order")?);
    let next_id = match z.has("next_id") {
        true => Some(scalar("next_id")?),
        false => None,
    };
    let layers = match z.has("layers") {
        true => super::npy::into_flat(z.read_i64("layers")?),
        false => Vec::new(),
    };
    let kinematic = match z.has("kinematic") {
        true => {
            let a = z.read_i64("kinematic")?;
            if a.ndim() != 2 || a.shape()[1] != 4 {
                return Err(IoError::format(
                    &path,
                    format!("'kinematic' has shape {:?}, expected [m, 4]", a.shape()),
                ));
            }
            super::npy::into_flat(a)
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect()
        }
        false => Vec::new(),
    };
    Ok(Some(SolverState {
        frame: frame as usize,
        time,
        steps: steps as u64,
        order,
        next_id,
        layers,
        kinematic,
    }))
}

/// Removes what a previous run left in `dir` (frame files of every kind, `frames.pvd`), so a
/// fresh run never mixes with stale frames. Other files are left alone.
pub fn remove_sequence_files(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    for entry in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        if is_sequence_file(&entry.file_name().to_string_lossy()) {
            std::fs::remove_file(entry.path()).map_err(|e| IoError::os(&entry.path(), e))?;
        }
    }
    Ok(())
}

impl SequenceWriter {
    pub fn create(dir: &Path, meta: Meta, vtk: bool) -> Result<Self> {
        meta.validate(&dir.join("meta.json"))?;
        super::create_dir_all(dir)?;
        super::write_json(&dir.join("meta.json"), &meta)?;
        Ok(SequenceWriter {
            dir: dir.to_path_buf(),
            meta,
            vtk,
            ply: None,
            pvd: Vec::new(),
            fixed_pvd: false,
        })
    }

    /// A sequence of `total` frames written by several processes, each writing some of them
    /// (a run split by frames): an existing meta.json must equal `meta` (the parts of one run
    /// write the same one); with `vtk`, frames.pvd lists all `total` frames now, so every part
    /// writes the same file and ParaView finds the whole series once every part is done.
    pub fn join(dir: &Path, mut meta: Meta, vtk: bool, total: usize) -> Result<Self> {
        let path = dir.join("meta.json");
        meta.validate(&path)?;
        if path.is_file() {
            // compared without the command lines: parts may spell the same run differently
            // (`-o ./out` and `-o out`, flag order, --quiet, another working directory); what
            // they do is in `settings`, resolved
            let strip = |mut v: serde_json::Value| {
                if let Some(m) = v.as_object_mut() {
                    m.remove("args");
                }
                v
            };
            let old_meta: serde_json::Value = super::read_json(&path)?;
            let old_args = old_meta.get("args").cloned();
            let old = strip(old_meta);
            let new = strip(
                serde_json::to_value(&meta)
                    .map_err(|e| IoError::format(&path, format!("cannot encode: {e}")))?,
            );
            if old != new {
                let what = differing_keys(&old, &new);
                return Err(IoError::format(
                    &path,
                    format!(
                        "written by another run ({what} differ): the parts of a split run must \
                         share all but --frames"
                    ),
                ));
            }
            // the first part's spelling of the command line stays
            if let Some(args) = old_args.and_then(|a| serde_json::from_value(a).ok()) {
                meta.args = args;
            }
        }
        let mut w = SequenceWriter::create(dir, meta, vtk)?;
        if vtk {
            w.pvd = (0..total)
                .map(|i| {
                    let t = i as f64 * w.meta.dt_frame;
                    (t, dir.join(frame_name(i)).with_extension("vtp"))
                })
                .collect();
            super::vtk::write_pvd(&dir.join("frames.pvd"), &w.pvd)?;
            w.fixed_pvd = true;
        }
        Ok(w)
    }

    /// Also write each frame as PLY (binary or ASCII).
    pub fn with_ply(mut self, ply: Option<super::ply::PlyEncoding>) -> Self {
        self.ply = ply;
        self
    }

    /// Continues a sequence whose frames 0..=k exist: the `.pvd` lists them again.
    pub fn resume_from(&mut self, k: usize) -> Result<()> {
        if self.vtk {
            self.pvd = (0..=k)
                .map(|i| {
                    (
                        i as f64 * self.meta.dt_frame,
                        self.dir.join(frame_name(i)).with_extension("vtp"),
                    )
                })
                .filter(|(_, p)| p.is_file())
                .collect();
        }
        Ok(())
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes frame `i` (and its `.vtp` with `vtk`).
    pub fn write<const D: usize>(&mut self, i: usize, p: &Particles<D>) -> Result<PathBuf> {
        let path = self.dir.join(frame_name(i));
        if D != self.meta.dim {
            return Err(IoError::format(
                &path,
                format!("frame is {D}D but the sequence is {}D", self.meta.dim),
            ));
        }
        super::frame::write_frame(&path, p)?;
        if let Some(enc) = self.ply {
            let ascii = enc == super::ply::PlyEncoding::Ascii;
            super::ply::write_ply(&path.with_extension("ply"), p, ascii)?;
        }
        if self.vtk {
            let vtp = path.with_extension("vtp");
            super::vtk::write_particles_vtp(&vtp, p)?;
            if self.fixed_pvd {
                return Ok(path);
            }
            self.pvd.retain(|(t, _)| *t < i as f64 * self.meta.dt_frame);
            self.pvd.push((i as f64 * self.meta.dt_frame, vtp));
            super::vtk::write_pvd(&self.dir.join("frames.pvd"), &self.pvd)?;
        }
        Ok(path)
    }
}

/// The top-level keys (and `settings` entries) in which two meta.json values differ.
fn differing_keys(a: &Value, b: &Value) -> String {
    let empty = Map::new();
    let (ma, mb) = (
        a.as_object().unwrap_or(&empty),
        b.as_object().unwrap_or(&empty),
    );
    let mut keys: Vec<String> = Vec::new();
    for k in ma.keys().chain(mb.keys()) {
        if ma.get(k) == mb.get(k) || keys.iter().any(|x| x == k) {
            continue;
        }
        if k == "settings" {
            let e = Value::Object(Map::new());
            let (sa, sb) = (ma.get(k).unwrap_or(&e), mb.get(k).unwrap_or(&e));
            let inner = differing_keys(sa, sb);
            keys.push(format!("settings: {inner}"));
        } else {
            keys.push(k.clone());
        }
    }
    keys.dedup();
    keys.join(", ")
}

/// The frames `A:B:S` selects of `len` frames ([`Sequence::select`]); an empty selection is an
/// error message.
pub fn select_frames(
    len: usize,
    (a, b, step): (usize, Option<usize>, usize),
) -> std::result::Result<Vec<usize>, String> {
    let end = b.unwrap_or(len).min(len);
    let picked: Vec<usize> = (a..end).step_by(step.max(1)).collect();
    if picked.is_empty() {
        let sel = format!(
            "{a}:{}{}",
            b.map_or(String::new(), |b| b.to_string()),
            if step > 1 {
                format!(":{step}")
            } else {
                String::new()
            }
        );
        return Err(match len {
            0 => format!("--frames {sel}: the sequence has no frames"),
            _ => format!(
                "--frames {sel} selects no frame: the sequence has {len} frames (0..{})",
                len - 1
            ),
        });
    }
    Ok(picked)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_names_parse() {
        assert_eq!(frame_name(3), "frame_00003.npz");
        assert_eq!(frame_index("frame_00003.npz", ".npz"), Some(3));
        assert_eq!(frame_index("frame_123456.npz", ".npz"), Some(123456));
        assert_eq!(frame_index("frame_3.npz", ".npz"), None);
        assert_eq!(frame_index("frame_00003.vtp", ".npz"), None);
        assert_eq!(frame_index("frame_00003.ply", ".ply"), Some(3));
    }
}
