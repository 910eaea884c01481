//! The sdf-from-particles pipeline over files: single frames, sequences (one grid per frame or a
//! stacked space-time grid) and sweeps (a directory of sequences), with grid placement from
//! `--bounds`, the sequence's `meta.json` domain, or the particles' bounds.

use super::{resample_axis, sdf_from_particles, stack, LevelSetParams, Placement, SdfError};
use crate::grid::{AnyGrid, Grid};
use crate::io::outputs::StagedDir;
use crate::io::sequence::Sequence;
use crate::io::{self, IoError};
use crate::particles::Cloud;
use crate::sph::sweep::SweepInfo;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}: {1}")]
    Sdf(String, SdfError),
    #[error("{0}")]
    Usage(String),
}

fn at(path: &Path) -> impl Fn(SdfError) -> RunError + '_ {
    move |e| RunError::Sdf(path.display().to_string(), e)
}

/// Everything the command line decides.
#[derive(Debug, Clone, Default)]
pub struct SdfOptions {
    pub res: Option<usize>,
    pub dx: Option<f64>,
    /// Explicit bounds (2·D numbers: min then max).
    pub bounds: Option<Vec<f64>>,
    /// Particle spacing override.
    pub spacing: Option<f64>,
    pub radius_scale: f64,
    pub kernel_radius: f64,
    pub band: Option<f64>,
    /// Compute at this many times the resolution, then down-sample with a tent filter.
    pub supersample: usize,
    /// A block-sparse narrow band instead of the dense grid (single frames).
    pub sparse: bool,
    pub stack: bool,
    /// Frame selection start:end:step (end exclusive).
    pub frames: (usize, Option<usize>, usize),
    /// Number of time nodes of a stacked grid (resampled with filtering).
    pub res_t: Option<usize>,
    pub vtk: bool,
    /// Also write OpenVDB level sets here (a 3D grid: this file; a space-time grid or a
    /// sequence's frames: one file per time node or frame, `io::grid::vdb_series_path`).
    pub vdb: Option<PathBuf>,
    pub mesh: Option<PathBuf>,
    /// Where the mesh's vertices go in their cells.
    pub mesh_vertices: super::mesh::VertexPlacement,
}

/// What was written.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    pub grids: usize,
    pub dims: Vec<usize>,
    pub outputs: Vec<PathBuf>,
}

/// Particle spacings the grid extends beyond the domain's walls.
pub const WALL_PAD: f64 = 2.0;

fn placement<const D: usize>(
    opts: &SdfOptions,
    domain: Option<(&[f64], &[f64])>,
    pos: &[[f32; D]],
    s: f64,
) -> Result<Placement<D>, RunError> {
    let (lo, hi): ([f64; D], [f64; D]) = match (&opts.bounds, domain) {
        (Some(b), _) => {
            if b.len() != 2 * D {
                return Err(RunError::Usage(format!(
                    "--bounds needs {} numbers for {D}D data (min then max), got {}",
                    2 * D,
                    b.len()
                )));
            }
            (
                std::array::from_fn(|a| b[a]),
                std::array::from_fn(|a| b[D + a]),
            )
        }
        // the domain plus two spacings beyond its walls: liquid touching a wall gets a closed
        // surface (the SDF turns positive outside), not a contour cut open at the grid's edge
        (None, Some((lo, hi))) => (
            std::array::from_fn(|a| lo[a] - WALL_PAD * s),
            std::array::from_fn(|a| hi[a] + WALL_PAD * s),
        ),
        (None, None) => {
            let (plo, phi) = super::bounds(pos);
            // the particles' bounds plus two spacings, so the surface lies inside
            (
                std::array::from_fn(|a| plo[a] as f64 - 2.0 * s),
                std::array::from_fn(|a| phi[a] as f64 + 2.0 * s),
            )
        }
    };
    let res = if opts.res.is_none() && opts.dx.is_none() {
        Some(64)
    } else {
        opts.res
    };
    let pl = Placement::new(lo, hi, res, opts.dx).map_err(|e| RunError::Usage(e.to_string()))?;
    // the grid, supersampled, with the level set's working arrays
    let k = opts.supersample.max(1) as f64;
    let nodes: f64 = pl.dims.iter().map(|&n| (n - 1) as f64 * k + 1.0).product();
    let per_node = if opts.sparse {
        BYTES_PER_NODE_SPARSE
    } else {
        BYTES_PER_NODE
    };
    crate::budget::check(nodes * per_node, || {
        let dims: Vec<String> = pl.dims.iter().map(|n| n.to_string()).collect();
        format!(
            "the SDF grid of {} nodes{} (from --res/--dx/--bounds or the particles' extent)",
            dims.join(" × "),
            if k > 1.0 {
                format!(", supersampled {k}×")
            } else {
                String::new()
            }
        )
    })
    .map_err(RunError::Usage)?;
    Ok(pl)
}

/// Memory per grid node of one frame's SDF: the values, the redistancing's nearest interface
/// sample and the level set's weights (an estimate for the memory budget).
const BYTES_PER_NODE: f64 = 16.0;
/// The same for a narrow band, whose dense parts are the hierarchy's coarse levels and the
/// per-block tables (the band itself grows with the surface's area).
const BYTES_PER_NODE_SPARSE: f64 = 1.0;

/// One frame's SDF with optional supersampling.
fn frame_grid<const D: usize>(
    pos: &[[f32; D]],
    s: f64,
    opts: &SdfOptions,
    pl: &Placement<D>,
) -> Result<Grid<D>, SdfError> {
    let prm = LevelSetParams {
        spacing: s,
        kernel_radius: opts.kernel_radius,
        radius_scale: opts.radius_scale,
    };
    let k = opts.supersample.max(1);
    if k == 1 {
        return sdf_from_particles(pos, &prm, pl, opts.band);
    }
    let fine = Placement {
        origin: pl.origin,
        spacing: pl.spacing / k as f64,
        dims: std::array::from_fn(|a| (pl.dims[a] - 1) * k + 1),
    };
    let mut g = sdf_from_particles(pos, &prm, &fine, opts.band)?;
    for a in 0..D {
        g = resample_axis(&g, a, pl.dims[a])?;
    }
    Ok(g)
}

fn spacing_of<const D: usize>(
    opts: &SdfOptions,
    meta_spacing: Option<f64>,
    pos: &[[f32; D]],
    path: &Path,
) -> Result<f64, RunError> {
    opts.spacing
        .or(meta_spacing)
        .or_else(|| super::estimate_spacing(pos))
        .ok_or_else(|| {
            RunError::Usage(format!(
                "{}: cannot tell the particle spacing; give --spacing",
                path.display()
            ))
        })
}

fn vtk_stem(out: &Path) -> PathBuf {
    out.with_extension("")
}

/// What writes OpenVDB files: the "creator" metadata.
const VDB_CREATOR: &str = concat!("liquid-dl sdf-from-particles ", env!("CARGO_PKG_VERSION"));

/// Writes a grid (and with `vtk` its ParaView files, with `vdb` its OpenVDB level sets);
/// `time_axis`: a space-time grid. An output ending in .vdb is written as OpenVDB only.
fn write_any(
    out: &Path,
    g: AnyGrid,
    alpha: Option<&[f64]>,
    vtk: bool,
    time_axis: bool,
    tank: Option<(&[f64], &[f64])>,
    vdb: Option<&Path>,
) -> Result<Vec<PathBuf>, RunError> {
    let mut files = crate::with_grid!(&g, x => io::grid::write_sdf(out, x, alpha, time_axis, tank, vdb, VDB_CREATOR))?;
    if vtk {
        files.push(io::grid::write_grid_vtk_st(
            &vtk_stem(out),
            &g,
            "phi",
            time_axis,
        )?);
    }
    Ok(files)
}

/// Runs the pipeline from `input` (a frame file, a sequence directory, or a directory of
/// sequences `run_*`) into `out`.
pub fn run(input: &Path, out: &Path, opts: &SdfOptions) -> Result<Summary, RunError> {
    if input.is_file() || io::is_stdio(input) {
        if opts.stack {
            return Err(RunError::Usage(
                "--stack needs a sequence directory, not a single frame".into(),
            ));
        }
        return run_frame(input, out, opts);
    }
    if opts.mesh.is_some() {
        return Err(RunError::Usage("--mesh applies to a single frame".into()));
    }
    if opts.sparse {
        return Err(RunError::Usage("--sparse applies to a single frame".into()));
    }
    let sweep = input.is_dir() && !input.join("meta.json").exists();
    if sweep && opts.vdb.is_some() {
        return Err(RunError::Usage(
            "--vdb applies to one frame or one sequence, not a directory of runs".into(),
        ));
    }
    if io::grid::is_vdb(out) && (sweep || !opts.stack) {
        return Err(RunError::Usage(format!(
            "-o {}: a sequence's frames are a directory of grids; write them with --vdb NAME.vdb \
             (NAME.0001.vdb, …) or stack them (--stack) into one space-time grid",
            out.display()
        )));
    }
    if !input.is_dir() || (!sweep && opts.stack) {
        return run_sequence(input, out, opts);
    }
    // a directory output: built beside `out` and moved into it once complete, so a failure
    // leaves an earlier result as it was
    let staged = StagedDir::create(out)?;
    let mut s = if sweep {
        run_sweep(input, staged.path(), opts)?
    } else {
        run_sequence(input, staged.path(), opts)?
    };
    s.outputs = s.outputs.iter().map(|p| staged.rebase(p)).collect();
    staged.commit(|name| {
        if sweep {
            name.starts_with("run_") || name == SweepInfo::FILE
        } else {
            name.starts_with("sdf_") || name == "sdf.pvd"
        }
    })?;
    Ok(s)
}

/// A directory of sequences `run_*`: one output per run, in parallel.
fn run_sweep(input: &Path, out: &Path, opts: &SdfOptions) -> Result<Summary, RunError> {
    let runs = io::list_dir(input, |p| p.is_dir() && p.join("meta.json").is_file())?;
    if runs.is_empty() {
        // let the sequence reader give its precise error (no frames, no meta.json)
        Sequence::open(input)?;
    }
    let results: Vec<Result<Summary, RunError>> = runs
        .par_iter()
        .map(|r| {
            let name = r.file_name().unwrap_or_default();
            let target = if opts.stack {
                out.join(name).with_extension("npz")
            } else {
                out.join(name)
            };
            run_sequence(r, &target, opts)
        })
        .collect();
    let mut total = Summary::default();
    for r in results {
        let s = r?;
        total.grids += s.grids;
        total.dims = s.dims;
        total.outputs.extend(s.outputs);
    }
    // the sweep's parameter names, physical ranges and tank, for the models trained on it
    let metas = runs
        .iter()
        .map(|r| Ok(Sequence::open(r)?.meta().clone()))
        .collect::<Result<Vec<_>, RunError>>()?;
    if let Some(info) = SweepInfo::from_runs(&metas) {
        let p = out.join(SweepInfo::FILE);
        io::write_json(&p, &info)?;
        total.outputs.push(p);
    }
    Ok(total)
}

fn run_frame(input: &Path, out: &Path, opts: &SdfOptions) -> Result<Summary, RunError> {
    let cloud = io::frame::read_frame(input)?;
    let (g, files) = match cloud {
        Cloud::D2(p) => frame_to_file::<2>(&p.pos, input, out, opts, None, None)?,
        Cloud::D3(p) => frame_to_file::<3>(&p.pos, input, out, opts, None, None)?,
    };
    Ok(Summary {
        grids: 1,
        dims: g,
        outputs: files,
    })
}

fn frame_to_file<const D: usize>(
    pos: &[[f32; D]],
    input: &Path,
    out: &Path,
    opts: &SdfOptions,
    meta: Option<&crate::io::sequence::Meta>,
    pl: Option<Placement<D>>,
) -> Result<(Vec<usize>, Vec<PathBuf>), RunError> {
    let s = spacing_of(opts, meta.map(|m| m.spacing), pos, input)?;
    let pl = match pl {
        Some(p) => p,
        None => placement(
            opts,
            meta.map(|m| (&m.domain_min[..], &m.domain_max[..])),
            pos,
            s,
        )?,
    };
    let alpha = meta.and_then(|m| m.alpha.as_deref());
    if opts.sparse {
        let prm = LevelSetParams {
            spacing: s,
            kernel_radius: opts.kernel_radius,
            radius_scale: opts.radius_scale,
        };
        let g = super::sparse::narrow_band(pos, &prm, &pl, opts.band).map_err(at(input))?;
        let mut files = Vec::new();
        if let Some(mesh_path) = &opts.mesh {
            write_mesh(
                mesh_path,
                &super::mesh::surface_nets_with(&g, opts.mesh_vertices),
            )?;
            files.push(mesh_path.clone());
        }
        // the dense form, made once, for what cannot take the band (OpenVDB, ParaView)
        let dense = if opts.vdb.is_some() || io::grid::is_vdb(out) || opts.vtk {
            Some(g.to_dense().map_err(|e| at(input)(e.into()))?)
        } else {
            None
        };
        if let Some(v) = &opts.vdb {
            let d = dense.as_ref().expect("made for --vdb");
            files.extend(io::grid::write_grid_vdb(v, d, false, VDB_CREATOR)?);
        }
        if io::grid::is_vdb(out) {
            let d = dense.as_ref().expect("made for -o .vdb");
            files.extend(io::grid::write_grid_vdb(out, d, false, VDB_CREATOR)?);
        } else {
            io::grid::write_sparse_grid(out, &g, alpha)?;
            files.push(out.to_path_buf());
        }
        if let (true, Some(d)) = (opts.vtk, dense) {
            files.push(io::grid::write_grid_vtk_st(
                &vtk_stem(out),
                &AnyGrid::from_dim(d),
                "phi",
                false,
            )?);
        }
        return Ok((g.dims().to_vec(), files));
    }
    let g = frame_grid(pos, s, opts, &pl).map_err(at(input))?;
    let dims = g.dims().to_vec();
    let mut files = Vec::new();
    if let Some(mesh_path) = &opts.mesh {
        write_mesh(
            mesh_path,
            &super::mesh::surface_nets_with(&g, opts.mesh_vertices),
        )?;
        files.push(mesh_path.clone());
    }
    let any = AnyGrid::from_dim(g);
    files.extend(write_any(
        out,
        any,
        alpha,
        opts.vtk,
        false,
        None,
        opts.vdb.as_deref(),
    )?);
    Ok((dims, files))
}

fn write_mesh(mesh_path: &Path, m: &crate::mesh::Mesh) -> Result<(), RunError> {
    match io::extension(mesh_path).as_str() {
        "ply" => io::ply::write_mesh_ply(mesh_path, m)?,
        "vtp" => io::vtk::write_mesh_vtp(mesh_path, m)?,
        other => {
            return Err(RunError::Usage(format!(
                "--mesh {}: unknown mesh type '.{other}' (expected .ply or .vtp)",
                mesh_path.display()
            )))
        }
    }
    Ok(())
}

fn run_sequence(dir: &Path, out: &Path, opts: &SdfOptions) -> Result<Summary, RunError> {
    let seq = Sequence::open(dir)?;
    let picked = seq.select(opts.frames).map_err(RunError::Usage)?;
    match seq.meta().dim {
        2 => sequence_dim::<2, 3>(&seq, &picked, out, opts),
        _ => sequence_dim::<3, 4>(&seq, &picked, out, opts),
    }
}

fn sequence_dim<const D: usize, const E: usize>(
    seq: &Sequence,
    picked: &[usize],
    out: &Path,
    opts: &SdfOptions,
) -> Result<Summary, RunError> {
    let meta = seq.meta();
    let read = |k: usize| -> Result<Vec<[f32; D]>, RunError> {
        Ok(seq
            .read(k)?
            .into_dim::<D>()
            .expect("Sequence::read checks the dimension")
            .pos)
    };
    let first = read(picked[0])?;
    let s = spacing_of(opts, Some(meta.spacing), &first, seq.dir())?;
    let pl = placement(opts, Some((&meta.domain_min, &meta.domain_max)), &first, s)?;
    let grid_of = |k: usize| -> Result<Grid<D>, RunError> {
        let pos = read(k)?;
        frame_grid(&pos, s, opts, &pl).map_err(at(seq.frame_path(k)))
    };
    if opts.stack {
        let frames: Vec<Grid<D>> = picked
            .iter()
            .map(|&k| grid_of(k))
            .collect::<Result<_, _>>()?;
        let dt = meta.dt_frame * opts.frames.2 as f64;
        let mut g: Grid<E> =
            stack(&frames, picked[0] as f64 * meta.dt_frame, dt).map_err(at(seq.dir()))?;
        if let Some(nt) = opts.res_t {
            g = resample_axis(&g, D, nt).map_err(at(seq.dir()))?;
        }
        let dims = g.dims().to_vec();
        let any = AnyGrid::from_dim(g);
        let tank = Some((&meta.domain_min[..], &meta.domain_max[..]));
        let files = write_any(
            out,
            any,
            meta.alpha.as_deref(),
            opts.vtk,
            true,
            tank,
            opts.vdb.as_deref(),
        )?;
        return Ok(Summary {
            grids: 1,
            dims,
            outputs: files,
        });
    }
    io::create_dir_all(out)?;
    let mut outputs = Vec::new();
    let mut pvd = Vec::new();
    let mut dims = Vec::new();
    for (n, &k) in picked.iter().enumerate() {
        let g = grid_of(k)?;
        dims = g.dims().to_vec();
        let path = out.join(format!("sdf_{k:05}.npz"));
        let any = AnyGrid::from_dim(g);
        let tank = Some((&meta.domain_min[..], &meta.domain_max[..]));
        // the frames as one OpenVDB series: the n-th selected frame is name.{n+1:04}.vdb
        let vdb = opts.vdb.as_ref().map(|v| io::grid::vdb_series_path(v, n));
        let files = write_any(
            &path,
            any,
            meta.alpha.as_deref(),
            opts.vtk,
            false,
            tank,
            vdb.as_deref(),
        )?;
        if opts.vtk {
            // the ParaView file is the last written
            pvd.push((k as f64 * meta.dt_frame, files[files.len() - 1].clone()));
        }
        outputs.extend(files);
    }
    if opts.vtk {
        let p = out.join("sdf.pvd");
        io::vtk::write_pvd(&p, &pvd)?;
        outputs.push(p);
    }
    Ok(Summary {
        grids: picked.len(),
        dims,
        outputs,
    })
}
