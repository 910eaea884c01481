//! Grids as NPZ (`values`, `origin`, `spacing`, optional `alpha`) and as VTK for ParaView.
//!
//! The dimension D is the length of `origin`; `values` has D axes for a scalar grid or D + 1
//! for C components per node, listed slowest first (`[nt?, nz?, ny, nx(, C)]`).

use super::npy::{check_shape, NpzIn, NpzOut};
use super::{IoError, Result};
use crate::grid::sparse::{SparseGrid, BLOCK};
use crate::grid::{AnyGrid, Grid};
use ndarray::{Array1, ArrayD, IxDyn};
use std::path::{Path, PathBuf};

/// A grid with the simulation parameters it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct GridFile {
    pub grid: AnyGrid,
    /// The normalised parameters α of the simulation it came from, if recorded.
    pub alpha: Option<Vec<f64>>,
    /// The last axis is time (always for 4D grids; for 3D grids a 2D+t space-time SDF, marked
    /// by the optional array `time_axis` = [1]).
    pub time_axis: bool,
    /// The tank (simulation domain) the SDF's liquid is in, min and max per spatial axis,
    /// if recorded (`domain_min`, `domain_max`).
    pub tank: Option<(Vec<f64>, Vec<f64>)>,
}

/// Reads a grid NPZ, checking that `values`, `origin` and `spacing` agree.
pub fn read_grid(path: &Path) -> Result<GridFile> {
    let z = NpzIn::open(path)?;
    if z.has("block_values") {
        // a narrow-band file: densified, ±background beyond the band
        let alpha = read_alpha(path)?;
        let grid = match read_sparse(&z)? {
            AnySparse::D2(g) => AnyGrid::D2(
                g.to_dense()
                    .map_err(|e| IoError::format(path, e.to_string()))?,
            ),
            AnySparse::D3(g) => AnyGrid::D3(
                g.to_dense()
                    .map_err(|e| IoError::format(path, e.to_string()))?,
            ),
        };
        return Ok(GridFile {
            grid,
            alpha,
            time_axis: false,
            tank: read_tank(&z, d_spatial_of(&z)?)?,
        });
    }
    let origin = z.read_f64_finite("origin")?;
    check_shape(
        path,
        "origin",
        origin.shape(),
        &[None],
        "[D] with D = 2, 3 or 4",
    )?;
    let d = origin.len();
    if !(2..=4).contains(&d) {
        return Err(IoError::Shape {
            path: path.to_path_buf(),
            name: "origin".into(),
            found: origin.shape().to_vec(),
            expected: "[D] with D = 2, 3 or 4".into(),
        });
    }
    let spacing = z.read_f64_finite("spacing")?;
    check_shape(
        path,
        "spacing",
        spacing.shape(),
        &[Some(d)],
        &format!("[{d}] like 'origin'"),
    )?;
    let values = read_values(&z)?;
    let alpha = match z.has("alpha") {
        true => {
            let a = z.read_f64_finite("alpha")?;
            check_shape(path, "alpha", a.shape(), &[None], "[N_alpha]")?;
            Some(super::npy::into_flat(a))
        }
        false => None,
    };
    let origin = super::npy::into_flat(origin);
    let spacing = super::npy::into_flat(spacing);
    let time_axis = d == 4
        || (z.has("time_axis") && z.read_i64("time_axis")?.iter().next().copied() == Some(1));
    let grid = match d {
        2 => AnyGrid::D2(grid_from_values::<2>(path, &origin, &spacing, values)?),
        3 => AnyGrid::D3(grid_from_values::<3>(path, &origin, &spacing, values)?),
        _ => AnyGrid::D4(grid_from_values::<4>(path, &origin, &spacing, values)?),
    };
    let spatial = if time_axis { d - 1 } else { d };
    Ok(GridFile {
        grid,
        alpha,
        time_axis,
        tank: read_tank(&z, spatial)?,
    })
}

/// A dense grid's values: `values` (float), or a packed grid's `values_q` (int16) times
/// `values_scale` (one positive number), as [`write_grid_packed`] stores them.
fn read_values(z: &NpzIn) -> Result<ArrayD<f32>> {
    if z.has("values") || !z.has("values_q") {
        return z.read_f32_finite("values");
    }
    let path = z.path();
    let q = match z.read("values_q")? {
        super::npy::AnyArray::I16(q) => q,
        other => {
            return Err(IoError::Dtype {
                path: path.to_path_buf(),
                name: "values_q".into(),
                found: other.dtype().into(),
                expected: "int16 (a packed grid's quantised values)".into(),
            })
        }
    };
    let scale = super::npy::into_flat(z.read_f64_finite("values_scale")?);
    match scale[..] {
        [s] if s > 0.0 => Ok(q.mapv(|v| (f64::from(v) * s) as f32)),
        _ => Err(IoError::format(
            path,
            format!("'values_scale' {scale:?}: expected one positive number"),
        )),
    }
}

/// The spatial dimension of a sparse grid file (its origin's length).
fn d_spatial_of(z: &NpzIn) -> Result<usize> {
    Ok(super::npy::into_flat(z.read_f64_finite("origin")?).len())
}

/// The optional tank of a grid file: `domain_min` and `domain_max`, `spatial` finite numbers
/// each with min < max.
fn read_tank(z: &NpzIn, spatial: usize) -> Result<Option<(Vec<f64>, Vec<f64>)>> {
    if !z.has("domain_min") && !z.has("domain_max") {
        return Ok(None);
    }
    let path = z.path().to_path_buf();
    let lo = super::npy::into_flat(z.read_f64_finite("domain_min")?);
    let hi = super::npy::into_flat(z.read_f64_finite("domain_max")?);
    if lo.len() != spatial || hi.len() != spatial || lo.iter().zip(&hi).any(|(a, b)| a >= b) {
        return Err(IoError::format(
            &path,
            format!(
                "'domain_min' {lo:?} and 'domain_max' {hi:?}: expected {spatial} numbers each, \
                 min < max"
            ),
        ));
    }
    Ok(Some((lo, hi)))
}

fn grid_from_values<const D: usize>(
    path: &Path,
    origin: &[f64],
    spacing: &[f64],
    values: ArrayD<f32>,
) -> Result<Grid<D>> {
    let shape = values.shape().to_vec();
    let ncomp = match shape.len() {
        n if n == D => 1,
        n if n == D + 1 => shape[D],
        _ => {
            return Err(IoError::Shape {
                path: path.to_path_buf(),
                name: "values".into(),
                found: shape,
                expected: format!(
                    "{D} axes (scalar) or {} axes (vector), since 'origin' has {D} entries",
                    D + 1
                ),
            })
        }
    };
    let dims: [usize; D] = std::array::from_fn(|a| shape[D - 1 - a]);
    let data = super::npy::into_flat(values);
    Grid::from_vec(
        dims,
        origin.try_into().unwrap(),
        spacing.try_into().unwrap(),
        ncomp,
        data,
    )
    .map_err(|e| IoError::format(path, e.to_string()))
}

/// Reads only the `alpha` of a grid NPZ (None if it has none), without decoding its values.
pub fn read_alpha(path: &Path) -> Result<Option<Vec<f64>>> {
    let z = NpzIn::open(path)?;
    if !z.has("alpha") {
        return Ok(None);
    }
    let a = z.read_f64_finite("alpha")?;
    check_shape(path, "alpha", a.shape(), &[None], "[N_alpha]")?;
    Ok(Some(super::npy::into_flat(a)))
}

/// A block-sparse grid of either dimension.
#[derive(Debug, Clone, PartialEq)]
pub enum AnySparse {
    D2(SparseGrid<2>),
    D3(SparseGrid<3>),
}

/// Reads a block-sparse grid NPZ (docs/FORMATS.md, "Sparse grid").
pub fn read_sparse_grid(path: &Path) -> Result<AnySparse> {
    read_sparse(&NpzIn::open(path)?)
}

fn read_sparse(z: &NpzIn) -> Result<AnySparse> {
    let path = z.path().to_path_buf();
    let origin = super::npy::into_flat(z.read_f64_finite("origin")?);
    let d = origin.len();
    if !(2..=3).contains(&d) {
        return Err(IoError::format(
            &path,
            format!("a sparse grid is 2D or 3D, 'origin' has {d} entries"),
        ));
    }
    let spacing = super::npy::into_flat(z.read_f64_finite("spacing")?);
    let dims = super::npy::into_flat(z.read_i64("dims")?);
    let block = super::npy::into_flat(z.read_i64("block_size")?);
    if block != [BLOCK as i64] {
        return Err(IoError::format(
            &path,
            format!("block_size {block:?}: this build reads blocks of {BLOCK}"),
        ));
    }
    if spacing.len() != d || dims.len() != d || spacing.iter().any(|&s| s != spacing[0]) {
        return Err(IoError::format(
            &path,
            format!("'spacing' and 'dims' need {d} entries, the spacings equal"),
        ));
    }
    if dims.iter().any(|n| !(1..=1 << 24).contains(n)) {
        return Err(IoError::format(
            &path,
            format!("'dims' {dims:?} out of range"),
        ));
    }
    let background = super::npy::into_flat(z.read_f32_finite("background")?);
    let [background] = background[..] else {
        return Err(IoError::format(&path, "'background' needs one entry"));
    };
    let coords = z.read_i64("block_coords")?;
    let values = z.read_f32_finite("block_values")?;
    let sign = z.read_i32("block_sign")?;
    let m = coords.shape().first().copied().unwrap_or(0);
    check_shape(
        &path,
        "block_coords",
        coords.shape(),
        &[Some(m), Some(d)],
        &format!("[M, {d}]"),
    )?;
    let bshape: Vec<Option<usize>> = std::iter::once(Some(m))
        .chain((0..d).map(|_| Some(BLOCK)))
        .collect();
    check_shape(
        &path,
        "block_values",
        values.shape(),
        &bshape,
        &format!("[M{}]", ", 4".repeat(d)),
    )?;
    let bdims: Vec<usize> = dims.iter().map(|&n| (n as usize).div_ceil(BLOCK)).collect();
    let sshape: Vec<Option<usize>> = bdims.iter().rev().map(|&n| Some(n)).collect();
    check_shape(
        &path,
        "block_sign",
        sign.shape(),
        &sshape,
        "[blocks along z?, y, x]",
    )?;
    let coords = super::npy::into_flat(coords);
    if coords.iter().any(|&c| c < 0) {
        return Err(IoError::format(&path, "negative block coordinate"));
    }
    if let Some(bad) = sign.iter().find(|&&s| !(-1..=1).contains(&s)) {
        return Err(IoError::format(
            &path,
            format!("'block_sign' holds {bad}: a block is -1 (inside), 1 (outside) or 0 (stored)"),
        ));
    }
    let inside: Vec<bool> = sign.iter().map(|&s| s < 0).collect();
    let values = super::npy::into_flat(values);
    /// values, block signs and background
    type Parts = (Vec<f32>, Vec<bool>, f32);
    fn build<const D: usize>(
        path: &Path,
        origin: &[f64],
        h: f64,
        dims: &[i64],
        coords: &[i64],
        (values, inside, background): Parts,
    ) -> Result<SparseGrid<D>> {
        let c = coords
            .chunks(D)
            .map(|c| std::array::from_fn(|a| c[a] as usize))
            .collect();
        SparseGrid::from_parts(
            origin.try_into().unwrap(),
            h,
            std::array::from_fn(|a| dims[a] as usize),
            c,
            values,
            inside,
            background,
        )
        .map_err(|e| IoError::format(path, e))
    }
    Ok(if d == 2 {
        AnySparse::D2(build::<2>(
            &path,
            &origin,
            spacing[0],
            &dims,
            &coords,
            (values, inside, background),
        )?)
    } else {
        AnySparse::D3(build::<3>(
            &path,
            &origin,
            spacing[0],
            &dims,
            &coords,
            (values, inside, background),
        )?)
    })
}

/// Writes a block-sparse grid NPZ atomically (docs/FORMATS.md, "Sparse grid").
pub fn write_sparse_grid<const D: usize>(
    path: &Path,
    g: &SparseGrid<D>,
    alpha: Option<&[f64]>,
) -> Result<()> {
    let m = g.num_blocks();
    let mut shape = vec![m];
    shape.extend([BLOCK; D]);
    let values = ArrayD::from_shape_vec(IxDyn(&shape), g.values().to_vec()).expect("block layout");
    let coords = ndarray::Array2::from_shape_vec(
        (m, D),
        g.coords()
            .iter()
            .flat_map(|c| c.map(|x| x as i64))
            .collect(),
    )
    .expect("coordinate layout");
    let bshape: Vec<usize> = g.block_dims().iter().rev().copied().collect();
    let stored: std::collections::HashSet<&[usize; D]> = g.coords().iter().collect();
    let bd = g.block_dims();
    let sign: Vec<i32> = g
        .block_inside()
        .iter()
        .enumerate()
        .map(|(b, &inside)| {
            if stored.contains(&crate::grid::sparse::unlinear(b, bd)) {
                0
            } else if inside {
                -1
            } else {
                1
            }
        })
        .collect();
    let sign = ArrayD::from_shape_vec(IxDyn(&bshape), sign).expect("block grid layout");
    let mut z = NpzOut::create(path, false)?;
    z.add_f32("block_values", &values)?;
    z.add_i64("block_coords", &coords)?;
    z.add_i32("block_sign", &sign)?;
    z.add_f64("origin", &Array1::from(g.origin().to_vec()))?;
    z.add_f64("spacing", &Array1::from(vec![g.cell(); D]))?;
    z.add_i64(
        "dims",
        &Array1::from(g.dims().iter().map(|&n| n as i64).collect::<Vec<_>>()),
    )?;
    z.add_i64("block_size", &Array1::from(vec![BLOCK as i64]))?;
    z.add_f32("background", &Array1::from(vec![g.background()]))?;
    if let Some(a) = alpha {
        z.add_f64("alpha", &Array1::from(a.to_vec()))?;
    }
    z.finish()
}

/// Writes a grid NPZ atomically.
pub fn write_grid<const D: usize>(path: &Path, g: &Grid<D>, alpha: Option<&[f64]>) -> Result<()> {
    write_grid_st(path, g, alpha, false)
}

/// [`write_grid`], marking a 2D+t grid's last axis as time (`time_axis` = [1]) with `time_axis`.
pub fn write_grid_st<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    time_axis: bool,
) -> Result<()> {
    write_grid_tank(path, g, alpha, time_axis, None)
}

/// [`write_grid_st`] recording the tank the liquid is in (`domain_min`, `domain_max`: the
/// simulation's domain, per spatial axis), which generation keeps its liquid inside.
pub fn write_grid_tank<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    time_axis: bool,
    tank: Option<(&[f64], &[f64])>,
) -> Result<()> {
    write_grid_npz(path, g, alpha, time_axis, tank, false).map(|_| ())
}

/// A packed grid file (docs/FORMATS.md, "Packed grid"): the values quantised to int16
/// (`values_q`, times `values_scale` = max |value| / 32767) in a deflate-compressed archive, a
/// quarter of the float32 file's size or less for smooth fields. Returns the largest absolute
/// difference between a stored value and the grid's (at most `values_scale` / 2).
pub fn write_grid_packed<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    time_axis: bool,
    tank: Option<(&[f64], &[f64])>,
) -> Result<f64> {
    write_grid_npz(path, g, alpha, time_axis, tank, true)
}

fn write_grid_npz<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    time_axis: bool,
    tank: Option<(&[f64], &[f64])>,
    packed: bool,
) -> Result<f64> {
    let mut shape: Vec<usize> = g.dims().iter().rev().copied().collect();
    if g.ncomp() > 1 {
        shape.push(g.ncomp());
    }
    let mut z = NpzOut::create(path, packed)?;
    let mut err = 0.0f64;
    if packed {
        let top = g
            .data()
            .iter()
            .fold(0.0f64, |m, &v| m.max(f64::from(v).abs()));
        let scale = if top > 0.0 { top / 32767.0 } else { 1.0 };
        let q: Vec<i16> = g
            .data()
            .iter()
            .map(|&v| {
                let q = (f64::from(v) / scale).round().clamp(-32767.0, 32767.0);
                err = err.max((q * scale - f64::from(v)).abs());
                q as i16
            })
            .collect();
        let q = ArrayD::from_shape_vec(IxDyn(&shape), q).expect("grid layout");
        z.add("values_q", &super::npy::AnyArray::I16(q))?;
        z.add_f64("values_scale", &Array1::from(vec![scale]))?;
    } else {
        let values = ArrayD::from_shape_vec(IxDyn(&shape), g.data().to_vec()).expect("grid layout");
        z.add_f32("values", &values)?;
    }
    z.add_f64("origin", &Array1::from(g.origin().to_vec()))?;
    z.add_f64("spacing", &Array1::from(g.spacing().to_vec()))?;
    if let Some(a) = alpha {
        z.add_f64("alpha", &Array1::from(a.to_vec()))?;
    }
    if time_axis && D == 3 {
        z.add_i64("time_axis", &Array1::from(vec![1i64]))?;
    }
    if let Some((lo, hi)) = tank {
        z.add_f64("domain_min", &Array1::from(lo.to_vec()))?;
        z.add_f64("domain_max", &Array1::from(hi.to_vec()))?;
    }
    z.finish()?;
    Ok(err)
}

/// `stem` with `suffix` appended to its file name (`out/gen` + `_surface.vtp`).
fn with_suffix(stem: &Path, suffix: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Writes any grid for ParaView next to `stem` and returns the file ParaView should open:
/// 2D/3D grids become `stem.vti`; a 4D grid becomes `stem_t00000.vti`, … (one 3D slice per
/// time node, at time `origin_t + k·spacing_t`) plus `stem.pvd`. For 4D vector grids the
/// spatial components form `name` and the time component becomes `name_t`.
pub fn write_grid_vtk(stem: &Path, grid: &AnyGrid, name: &str) -> Result<PathBuf> {
    write_grid_vtk_st(stem, grid, name, false)
}

/// [`write_grid_vtk`]; a 2D+t grid (`time_axis`, 3D) becomes `stem_t00000.vti`, … (one 2D slice
/// per time node) plus `stem.pvd`, as 4D grids do, instead of one 3D `.vti` with time as z.
pub fn write_grid_vtk_st(
    stem: &Path,
    grid: &AnyGrid,
    name: &str,
    time_axis: bool,
) -> Result<PathBuf> {
    let p = with_suffix(stem, ".vti");
    match grid {
        AnyGrid::D3(g) if time_axis => write_slices_vtk::<3, 2>(stem, g, name),
        AnyGrid::D4(g) => write_slices_vtk::<4, 3>(stem, g, name),
        AnyGrid::D2(g) => super::vtk::write_grid_vti(&p, g, name).map(|_| p),
        AnyGrid::D3(g) => super::vtk::write_grid_vti(&p, g, name).map(|_| p),
    }
}

/// A space-time grid as `stem_t00000.vti`, … (one slice per time node; a vector grid's spatial
/// components as `name`, its time component as `name_t`) plus `stem.pvd`.
fn write_slices_vtk<const D: usize, const E: usize>(
    stem: &Path,
    g: &Grid<D>,
    name: &str,
) -> Result<PathBuf> {
    let mut entries = Vec::new();
    for k in 0..g.dims()[D - 1] {
        let p = with_suffix(stem, &format!("_t{k:05}.vti"));
        match g.time_slice::<E>(k).as_slice() {
            [s] => super::vtk::write_grid_vti(&p, s, name)?,
            [s, t] => super::vtk::write_grid_vti_pair(&p, s, name, t, &format!("{name}_t"))?,
            _ => unreachable!("a slice is one grid or a vector and its time component"),
        }
        entries.push((g.time_of(k), p));
    }
    let pvd = with_suffix(stem, ".pvd");
    super::vtk::write_pvd(&pvd, &entries)?;
    Ok(pvd)
}

/// Writes the zero level set of a scalar grid (surface nets, `sdf::mesh`) for ParaView and
/// returns the file to open: one surface becomes `stem_surface.vtp`; a time series (a 4D grid's
/// surfaces from `sdf::mesh::surfaces`) `stem_surface_t00000.vtp`, … plus `stem_surface.pvd`.
pub fn write_surface_vtk(stem: &Path, s: &crate::mesh::Surfaces) -> Result<PathBuf> {
    let with_ext = |ext: &str| with_suffix(stem, ext);
    match &s.times {
        None => {
            let p = with_ext("_surface.vtp");
            let m = s
                .meshes
                .first()
                .ok_or_else(|| IoError::format(&p, "no surface to write"))?;
            super::vtk::write_mesh_vtp(&p, m)?;
            Ok(p)
        }
        Some(times) => {
            let mut entries = Vec::new();
            for (k, (m, t)) in s.meshes.iter().zip(times).enumerate() {
                let pk = with_ext(&format!("_surface_t{k:05}.vtp"));
                super::vtk::write_mesh_vtp(&pk, m)?;
                entries.push((*t, pk));
            }
            let pvd = with_ext("_surface.pvd");
            super::vtk::write_pvd(&pvd, &entries)?;
            Ok(pvd)
        }
    }
}

/// The file of time node (or frame) `k` of an OpenVDB series named after `path`
/// (`out/drop.vdb` → `out/drop.0001.vdb` for k = 0): 1-based, 4 digits, the `name.$F4.vdb`
/// pattern Houdini and Blender read as an image sequence.
pub fn vdb_series_path(path: &Path, k: usize) -> PathBuf {
    path.with_extension(format!("{:04}.vdb", k + 1))
}

/// Whether `path` names an OpenVDB file (`.vdb`).
pub fn is_vdb(path: &Path) -> bool {
    super::extension(path) == "vdb"
}

/// Writes a scalar SDF as OpenVDB level sets (grid "surface", [`super::vdb`]): a 3D grid to
/// `path`; a space-time grid (4D) as one file per time node, [`vdb_series_path`], each node's
/// contiguous block of the grid written in place. 2D grids (and 2D + t) are refused: OpenVDB
/// grids are 3D. Returns the files written.
pub fn write_grid_vdb<const D: usize>(
    path: &Path,
    g: &Grid<D>,
    time_axis: bool,
    creator: &str,
) -> Result<Vec<PathBuf>> {
    if !is_vdb(path) {
        return Err(IoError::format(path, "an OpenVDB output must end in .vdb"));
    }
    let nodes = match (D, time_axis) {
        (3, false) => 1,
        (4, _) => g.dims()[3],
        _ => {
            return Err(IoError::format(
                path,
                "OpenVDB grids are 3D: a 2D (or 2D + time) SDF has no .vdb form (write .npz, or --vtk for ParaView)",
            ))
        }
    };
    if g.ncomp() != 1 {
        return Err(IoError::format(
            path,
            format!(
                "a {}-component grid is not a level set (OpenVDB outputs take SDFs)",
                g.ncomp()
            ),
        ));
    }
    let n: usize = g.dims()[..3].iter().product();
    (0..nodes)
        .map(|k| {
            let p = if D == 4 {
                vdb_series_path(path, k)
            } else {
                path.to_path_buf()
            };
            let ls = super::vdb::LevelSet {
                name: "surface",
                dims: std::array::from_fn(|a| g.dims()[a]),
                origin: std::array::from_fn(|a| g.origin()[a]),
                spacing: std::array::from_fn(|a| g.spacing()[a]),
                values: &g.data()[k * n..(k + 1) * n],
                creator,
            };
            super::vdb::write_level_set(&p, &ls).map(|_| p)
        })
        .collect()
}

/// Writes an SDF where the tools' `-o OUT [--vdb FILE.vdb]` say: OUT as a grid .npz (with α, the
/// time axis and the tank), or, when OUT ends in .vdb, as OpenVDB level sets only; then `vdb`, if
/// given, as OpenVDB level sets too. Returns the files written.
pub fn write_sdf<const D: usize>(
    out: &Path,
    g: &Grid<D>,
    alpha: Option<&[f64]>,
    time_axis: bool,
    tank: Option<(&[f64], &[f64])>,
    vdb: Option<&Path>,
    creator: &str,
) -> Result<Vec<PathBuf>> {
    let mut files = if is_vdb(out) {
        write_grid_vdb(out, g, time_axis, creator)?
    } else {
        write_grid_tank(out, g, alpha, time_axis, tank)?;
        vec![out.to_path_buf()]
    };
    if let Some(v) = vdb {
        files.extend(write_grid_vdb(v, g, time_axis, creator)?);
    }
    Ok(files)
}
