//! optical-flow-defo over files: `flow`, `endpoints`, `align` and `apply`.
//!
//! A deformation set is a directory with `deformations.json` (its [`DefoSet`] manifest) and
//! one grid per deformation: `u_1.npz …` for end-point deformations, `ustar_1.npz …` for the
//! aligned ones, in the order of the parameter dimensions.

use super::flow::{optical_flow, scaled_dims, FlowParams, LevelReport};
use super::{align, apply_sequential, refine, DefoError, Deformer};
use crate::grid::{AnyGrid, Grid};
use crate::io::grid::{read_alpha, read_grid, write_grid_vtk_st};
use crate::io::outputs::StagedDir;
use crate::io::{self, IoError};
use crate::metrics::sdf_l2;
use std::path::{Path, PathBuf};

/// The manifest of a deformation set.
pub const MANIFEST: &str = "deformations.json";

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}: {1}")]
    Defo(String, DefoError),
    #[error("{0}")]
    Usage(String),
    /// A failure inside the networks (candle).
    #[error("{0}")]
    Network(String),
}

fn at(what: impl std::fmt::Display) -> impl Fn(DefoError) -> RunError {
    let what = what.to_string();
    move |e| RunError::Defo(what.clone(), e)
}

/// `deformations.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DefoSet {
    /// "end-point" (u_i, from `endpoints`) or "aligned" (u*_i, from `align`).
    pub kind: String,
    /// The deformation grids, relative to the directory, in parameter order.
    pub files: Vec<String>,
    /// The initial surface the deformations start from.
    #[serde(default)]
    pub psi0: Option<String>,
    /// The corner SDFs c_1 … c_N they lead to.
    #[serde(default)]
    pub targets: Vec<String>,
    /// tanh L2 losses of each step (before and after the deformation), when computed.
    #[serde(default)]
    pub loss: Vec<StepLoss>,
    /// The tanh width of those losses (world units).
    #[serde(default)]
    pub tanh_width: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepLoss {
    pub before: f64,
    pub after: f64,
}

pub const END_POINT: &str = "end-point";
pub const ALIGNED: &str = "aligned";

/// Settings shared by `flow` and `endpoints`.
#[derive(Debug, Clone)]
pub struct FlowOptions {
    pub params: FlowParams,
    /// Deformation nodes along the longest axis (None: the SDF's).
    pub res: Option<usize>,
    /// Width of the tanh compression of the reported losses (world units).
    pub tanh_width: f64,
    pub vtk: bool,
}

/// What `flow` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FlowSummary {
    pub sdf_dims: Vec<usize>,
    pub defo_dims: Vec<usize>,
    /// ½ Σ (tanh(A/w) − tanh(B/w))² before and after deforming A.
    pub loss_before: f64,
    pub loss_after: f64,
    pub tanh_width: f64,
    pub seconds: f64,
    pub levels: Vec<LevelReport>,
}

/// Reads a grid of dimension `D`, naming `like` when the dimension differs.
pub(crate) fn read_dim<const D: usize>(
    path: &Path,
    like: &Path,
) -> Result<(Grid<D>, Option<Vec<f64>>), RunError> {
    let f = read_grid(path)?;
    let d = f.grid.dim();
    match AnyGrid::as_dim::<D>(&f.grid) {
        Some(g) => Ok((g.clone(), f.alpha)),
        None => Err(
            IoError::format(path, format!("a {d}D grid, but {} is {D}D", like.display())).into(),
        ),
    }
}

const VDB_CREATOR: &str = concat!("liquid-dl optical-flow-defo ", env!("CARGO_PKG_VERSION"));

fn vtk_stem(path: &Path) -> PathBuf {
    path.with_extension("")
}

/// Writes a grid (an output ending in .vdb as OpenVDB level sets only, and `vdb` as OpenVDB
/// too: `io::grid::write_sdf`) and its ParaView files for `vtk`; `st`: the last axis is time (as
/// in the input it was made from).
fn write_out<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    vtk: Option<&str>,
    st: bool,
    vdb: Option<&Path>,
) -> Result<(), RunError> {
    crate::io::grid::write_sdf(path, g, alpha, st, None, vdb, VDB_CREATOR)?;
    if let Some(name) = vtk {
        write_grid_vtk_st(&vtk_stem(path), &AnyGrid::from_dim(g.clone()), name, st)?;
    }
    Ok(())
}

fn defo_dims<const D: usize>(sdf: &Grid<D>, res: Option<usize>) -> [usize; D] {
    match res {
        Some(n) => scaled_dims(sdf.dims(), n),
        None => sdf.dims(),
    }
}

/// `flow A B -o U`.
pub fn flow(a: &Path, b: &Path, out: &Path, o: &FlowOptions) -> Result<FlowSummary, RunError> {
    let fa = read_grid(a)?;
    crate::with_grid!(&fa.grid, g => flow_dim(g, a, b, out, o, fa.time_axis))
}

fn flow_dim<const D: usize>(
    ga: &Grid<D>,
    a: &Path,
    b: &Path,
    out: &Path,
    o: &FlowOptions,
    st: bool,
) -> Result<FlowSummary, RunError> {
    let (gb, _) = read_dim::<D>(b, a)?;
    let what = format!("{} -> {}", a.display(), b.display());
    let clock = std::time::Instant::now();
    let (u, levels) = optical_flow(ga, &gb, defo_dims(ga, o.res), &o.params).map_err(at(&what))?;
    let seconds = clock.elapsed().as_secs_f64();
    let w = Some(o.tanh_width);
    let loss_before = sdf_l2(ga, &gb, w);
    let loss_after = sdf_l2(&super::advect_sdf(ga, &u, 1.0), &gb, w);
    write_out(out, &u, None, o.vtk.then_some("u"), st, None)?;
    Ok(FlowSummary {
        sdf_dims: ga.dims().to_vec(),
        defo_dims: u.dims().to_vec(),
        loss_before,
        loss_after,
        tanh_width: o.tanh_width,
        seconds,
        levels,
    })
}

/// The corner c_i = e_1 + … + e_i of the parameter cube (i = 0: the origin).
pub fn corner(n: usize, i: usize) -> Vec<f64> {
    (0..n).map(|k| if k < i { 1.0 } else { 0.0 }).collect()
}

/// Picks ψ0 (α = 0) and the corners c_1 … c_N from the grids in a directory and its immediate
/// subdirectories (such as a sweep's `run_%05d/`) by their `alpha` (within 1e-3 of the corner;
/// a missing corner is an error that names the nearest grid found).
pub fn corners_from(dir: &Path) -> Result<(PathBuf, Vec<PathBuf>), RunError> {
    let files = grid_files(dir)?;
    let mut tagged = Vec::new();
    for f in files {
        if let Some(a) = read_alpha(&f)? {
            tagged.push((f, a));
        }
    }
    let Some(n) = tagged.first().map(|(_, a)| a.len()) else {
        return Err(
            IoError::format(dir, "no grid .npz with an 'alpha' array in this directory").into(),
        );
    };
    if let Some((f, a)) = tagged.iter().find(|(_, a)| a.len() != n) {
        return Err(IoError::format(
            f,
            format!("'alpha' has {} entries, but other grids have {n}", a.len()),
        )
        .into());
    }
    let mut seen: Vec<&[f64]> = tagged.iter().map(|(_, a)| a.as_slice()).collect();
    seen.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    if seen.windows(2).any(|w| w[0] == w[1]) {
        log::warn!(
            "several grids in {} share an alpha (frames of one run?): the first in name order is used",
            dir.display()
        );
    }
    let pick = |i: usize| {
        let c = corner(n, i);
        let (f, a) = tagged
            .iter()
            .min_by(|x, y| dist(&x.1, &c).total_cmp(&dist(&y.1, &c)))
            .expect("non-empty");
        if dist(a, &c) > 1e-3 {
            let role = if i == 0 {
                "psi0".to_string()
            } else {
                format!("corner c_{i}")
            };
            return Err(RunError::from(IoError::format(
                dir,
                format!(
                    "no grid at alpha = {c:?} ({role}; the nearest is {} at alpha = {a:?}): \
                     --corners-from needs psi0 at alpha = 0 and every corner c_i = e_1 + ... + e_i; \
                     simulate those sweep entries or give --psi0 and --targets",
                    f.display()
                ),
            )));
        }
        Ok(f.clone())
    };
    let psi0 = pick(0)?;
    let targets = (1..=n).map(pick).collect::<Result<_, _>>()?;
    Ok((psi0, targets))
}

/// The grid files (`.npz`) of a directory and of its immediate subdirectories (a sweep's
/// `run_%05d/`), sorted.
pub fn grid_files(dir: &Path) -> Result<Vec<PathBuf>, RunError> {
    let is_npz = |p: &Path| p.is_file() && io::extension(p) == "npz";
    let mut files = io::list_dir(dir, is_npz)?;
    for sub in io::list_dir(dir, |p| p.is_dir())? {
        files.extend(io::list_dir(&sub, is_npz)?);
    }
    Ok(files)
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// What `endpoints` did, per deformation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EndpointSummary {
    pub files: Vec<PathBuf>,
    pub loss: Vec<StepLoss>,
    pub seconds: f64,
}

/// `endpoints --psi0 P --targets c1,…,cN -o DIR`: u_i carries ψ0 deformed by u_1 … u_{i−1} into
/// c_i. Also writes the intermediate surfaces `psi_i.npz` (ψ0 after u_1 … u_i).
pub fn endpoints(
    psi0: &Path,
    targets: &[PathBuf],
    out_dir: &Path,
    o: &FlowOptions,
) -> Result<EndpointSummary, RunError> {
    if targets.is_empty() {
        return Err(RunError::Usage(
            "endpoints needs at least one target".into(),
        ));
    }
    let f = read_grid(psi0)?;
    let staged = StagedDir::create(out_dir)?;
    let mut s = crate::with_grid!(&f.grid, g => endpoints_dim(g, psi0, targets, staged.path(), o, f.time_axis))?;
    s.files = s.files.iter().map(|p| staged.rebase(p)).collect();
    staged.commit(is_set_file)?;
    Ok(s)
}

/// The files a deformation set directory consists of (for replacing an earlier set).
fn is_set_file(name: &str) -> bool {
    name == MANIFEST
        || ["u_", "psi_", "ustar_"].iter().any(|p| {
            name.strip_prefix(p)
                .is_some_and(|r| r.starts_with(|c: char| c.is_ascii_digit()))
        })
}

/// The share of the tanh loss against its corner that a deformation removed.
impl StepLoss {
    pub fn removed(&self) -> f64 {
        if self.before > 0.0 {
            1.0 - self.after / self.before
        } else {
            1.0
        }
    }
}

/// Below this share of its corner's loss removed, `endpoints` warns.
pub const LITTLE_REMOVED: f64 = 0.5;

/// Prints what u_i did against c_i, and warns with the likely cause and remedy when it removed
/// little of the loss: `liquid` is the share of grid nodes inside the liquid in ψ0 (as deformed
/// so far) and in the target, which tells a lack of liquid from surfaces that move too far.
fn report_step(i: usize, target: &Path, loss: &StepLoss, liquid: (f64, f64)) {
    let removed = loss.removed();
    log::info!(
        "u_{i}: tanh loss against {} {:.4e} -> {:.4e} ({:.0}% removed)",
        target.display(),
        loss.before,
        loss.after,
        100.0 * removed
    );
    if removed >= LITTLE_REMOVED {
        return;
    }
    let (have, want) = liquid;
    // a deformation moves surfaces; only where the target holds clearly more liquid than
    // ψ0 is that the cause
    if want > 1.1 * have {
        log::warn!(
            "u_{i} removed only {:.0}% of the loss against {}: it holds {:.0}% more liquid than \
             psi0 as deformed so far, and a deformation moves surfaces, it cannot create liquid: \
             pick as psi0 the configuration with the most liquid (in a sweep: reverse that \
             parameter's range, e.g. \"range\": [1, 0] for drop_size)",
            100.0 * removed.max(0.0),
            target.display(),
            100.0 * (want / have.max(1e-12) - 1.0)
        );
    } else {
        log::warn!(
            "u_{i} removed only {:.0}% of the loss against {} (psi0 has the liquid it needs: \
             {:.1}% of the nodes against the target's {:.1}%): the surfaces move further or \
             change shape more than the flow reaches: try a finer --res",
            100.0 * removed.max(0.0),
            target.display(),
            100.0 * have,
            100.0 * want
        );
    }
}

/// The share of a grid's nodes inside the liquid (φ < 0).
fn liquid_share<const D: usize>(g: &Grid<D>) -> f64 {
    let d = g.data();
    d.iter().filter(|&&v| v < 0.0).count() as f64 / d.len().max(1) as f64
}

fn endpoints_dim<const D: usize>(
    psi0: &Grid<D>,
    psi0_path: &Path,
    targets: &[PathBuf],
    out_dir: &Path,
    o: &FlowOptions,
    st: bool,
) -> Result<EndpointSummary, RunError> {
    let tg: Vec<Grid<D>> = targets
        .iter()
        .map(|t| read_dim::<D>(t, psi0_path).map(|x| x.0))
        .collect::<Result<_, _>>()?;
    io::create_dir_all(out_dir)?;
    let clock = std::time::Instant::now();
    let dims = defo_dims(psi0, o.res);
    let w = Some(o.tanh_width);
    let mut cur = psi0.clone();
    let mut names = Vec::new();
    let mut files = Vec::new();
    let mut losses = Vec::new();
    for (i, (t, tp)) in tg.iter().zip(targets).enumerate() {
        let what = format!(
            "deformation {} ({} -> {})",
            i + 1,
            psi0_path.display(),
            tp.display()
        );
        let (u, _) = optical_flow(&cur, t, dims, &o.params).map_err(at(&what))?;
        let next = super::advect_sdf(&cur, &u, 1.0);
        let loss = StepLoss {
            before: sdf_l2(&cur, t, w),
            after: sdf_l2(&next, t, w),
        };
        report_step(i + 1, tp, &loss, (liquid_share(&cur), liquid_share(t)));
        let name = format!("u_{}.npz", i + 1);
        let path = out_dir.join(&name);
        write_out(&path, &u, None, o.vtk.then_some("u"), st, None)?;
        write_out(
            &out_dir.join(format!("psi_{}.npz", i + 1)),
            &next,
            None,
            o.vtk.then_some("sdf"),
            st,
            None,
        )?;
        names.push(name);
        files.push(path);
        losses.push(loss);
        cur = next;
    }
    let set = DefoSet {
        kind: END_POINT.into(),
        files: names,
        psi0: Some(absolute(psi0_path)),
        targets: targets.iter().map(|t| absolute(t)).collect(),
        loss: losses.clone(),
        tanh_width: Some(o.tanh_width),
    };
    io::write_json(&out_dir.join(MANIFEST), &set)?;
    Ok(EndpointSummary {
        files,
        loss: losses,
        seconds: clock.elapsed().as_secs_f64(),
    })
}

fn absolute(p: &Path) -> String {
    std::path::absolute(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

/// Reads a deformation set, checking its kind; `like` is the file whose dimension D is (named
/// when a grid of the set has another), `None`: the set's first grid.
fn read_set<const D: usize>(
    dir: &Path,
    kind: &str,
    hint: &str,
    like: Option<&Path>,
) -> Result<(DefoSet, Vec<Grid<D>>), RunError> {
    let mpath = dir.join(MANIFEST);
    let set: DefoSet = io::read_json(&mpath)?;
    if set.kind != kind {
        return Err(IoError::format(
            &mpath,
            format!(
                "holds {} deformations, expected {kind} ones ({hint})",
                set.kind
            ),
        )
        .into());
    }
    if set.files.is_empty() {
        return Err(IoError::format(&mpath, "lists no deformation files").into());
    }
    let first = dir.join(&set.files[0]);
    let like = like.unwrap_or(&first);
    let grids = set
        .files
        .iter()
        .map(|f| {
            let p = dir.join(f);
            let (g, _) = read_dim::<D>(&p, like)?;
            super::check_deformation(&g, &p.display().to_string()).map_err(at(p.display()))?;
            Ok(g)
        })
        .collect::<Result<Vec<_>, RunError>>()?;
    Ok((set, grids))
}

/// The aligned deformations u*_1 … u*_N of a set written by `align`, of the dimension of
/// `like` (named when they differ).
pub fn read_aligned<const D: usize>(dir: &Path, like: &Path) -> Result<Vec<Grid<D>>, RunError> {
    Ok(read_set::<D>(
        dir,
        ALIGNED,
        "run 'optical-flow-defo align' first",
        Some(like),
    )?
    .1)
}

/// The dimension of the first grid of a set.
pub(crate) fn set_dim(dir: &Path) -> Result<usize, RunError> {
    let mpath = dir.join(MANIFEST);
    let set: DefoSet = io::read_json(&mpath)?;
    let first = set
        .files
        .first()
        .ok_or_else(|| IoError::format(&mpath, "lists no deformation files"))?;
    Ok(read_grid(&dir.join(first))?.grid.dim())
}

/// `align DIR -o OUT`: u*_i of Eq. 7.
pub fn align_dir(dir: &Path, out_dir: &Path, vtk: bool) -> Result<Vec<PathBuf>, RunError> {
    match set_dim(dir)? {
        2 => align_dim::<2>(dir, out_dir, vtk),
        3 => align_dim::<3>(dir, out_dir, vtk),
        _ => align_dim::<4>(dir, out_dir, vtk),
    }
}

fn align_dim<const D: usize>(
    dir: &Path,
    out_dir: &Path,
    vtk: bool,
) -> Result<Vec<PathBuf>, RunError> {
    let (set, us) = read_set::<D>(dir, END_POINT, "the output of 'endpoints'", None)?;
    let st = read_grid(&dir.join(&set.files[0]))?.time_axis;
    let aligned = align(&us).map_err(at(dir.display()))?;
    let staged = StagedDir::create(out_dir)?;
    let out_dir = staged.path();
    let mut names = Vec::new();
    let mut paths = Vec::new();
    for (i, u) in aligned.iter().enumerate() {
        let name = format!("ustar_{}.npz", i + 1);
        let p = out_dir.join(&name);
        write_out(&p, u, None, vtk.then_some("ustar"), st, None)?;
        names.push(name);
        paths.push(p);
    }
    let out = DefoSet {
        kind: ALIGNED.into(),
        files: names,
        ..set
    };
    io::write_json(&out_dir.join(MANIFEST), &out)?;
    let paths = paths.iter().map(|p| staged.rebase(p)).collect();
    staged.commit(is_set_file)?;
    Ok(paths)
}

/// How `apply` combines the deformations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Eq. 8–11 on aligned deformations.
    Aligned,
    /// Eq. 6 on end-point deformations.
    Sequential,
}

#[derive(Debug, Clone)]
pub struct ApplyOptions {
    pub method: Method,
    pub beta: Vec<f32>,
    pub refine: Option<PathBuf>,
    /// Also write v_fin here.
    pub save_vfin: Option<PathBuf>,
    pub vtk: bool,
    /// Also write the result as OpenVDB level sets here (`io::grid::write_grid_vdb`).
    pub vdb: Option<PathBuf>,
}

/// What `apply` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ApplySummary {
    pub dims: Vec<usize>,
    pub deformations: usize,
    /// Seconds for the deformation assembly and advection (excluding file I/O).
    pub seconds: f64,
}

/// `apply psi0 --aligned DIR --beta … -o OUT`.
pub fn apply(
    psi0: &Path,
    set: &Path,
    out: &Path,
    o: &ApplyOptions,
) -> Result<ApplySummary, RunError> {
    let f = read_grid(psi0)?;
    crate::with_grid!(&f.grid, g => apply_dim(g, psi0, set, out, o, f.time_axis))
}

fn apply_dim<const D: usize>(
    psi0: &Grid<D>,
    psi0_path: &Path,
    dir: &Path,
    out: &Path,
    o: &ApplyOptions,
    st: bool,
) -> Result<ApplySummary, RunError> {
    let w = match &o.refine {
        Some(p) => Some(read_dim::<D>(p, psi0_path)?.0),
        None => None,
    };
    let what = psi0_path.display().to_string();
    let (n, result, vfin, seconds) = match o.method {
        Method::Aligned => {
            let (_, us) = read_set::<D>(
                dir,
                ALIGNED,
                "run 'optical-flow-defo align' first",
                Some(psi0_path),
            )?;
            let n = us.len();
            let mut d = Deformer::new(psi0.clone(), us).map_err(at(&what))?;
            let clock = std::time::Instant::now();
            let r = d.deform(&o.beta).map_err(at(&what))?;
            (n, r, Some(d.vfin_grid()), clock.elapsed().as_secs_f64())
        }
        Method::Sequential => {
            let (_, us) =
                read_set::<D>(dir, END_POINT, "the output of 'endpoints'", Some(psi0_path))?;
            let clock = std::time::Instant::now();
            let r = apply_sequential(psi0, &us, &o.beta).map_err(at(&what))?;
            (us.len(), r, None, clock.elapsed().as_secs_f64())
        }
    };
    let result = match &w {
        Some(w) => refine(&result, w).map_err(at(o.refine.as_ref().unwrap().display()))?,
        None => result,
    };
    if let Some(p) = &o.save_vfin {
        let v =
            vfin.ok_or_else(|| RunError::Usage("--save-vfin needs the aligned method".into()))?;
        write_out(p, &v, None, o.vtk.then_some("v_fin"), st, None)?;
    }
    write_out(
        out,
        &result,
        None,
        o.vtk.then_some("sdf"),
        st,
        o.vdb.as_deref(),
    )?;
    Ok(ApplySummary {
        dims: result.dims().to_vec(),
        deformations: n,
        seconds,
    })
}
