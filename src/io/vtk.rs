//! What ParaView opens: XML PolyData (`.vtp`) for particles, XML ImageData (`.vti`) for 2D and
//! 3D grids, and `.pvd` collections for time series (hand-written; vtkio has no writer).
//!
//! Points always get one `verts` cell each, otherwise ParaView draws nothing. 2D data is
//! written with z = 0; 2-component vectors are padded to 3 components so that ParaView's glyph
//! and stream filters accept them.

use super::{write_atomic, AtomicFile, IoError, Result};
use crate::grid::Grid;
use crate::particles::Particles;
use std::io::Write;
use std::path::{Path, PathBuf};
use vtkio::model::{
    Attribute, Attributes, ByteOrder, DataArray, DataSet, ElementType, Extent, IOBuffer,
    ImageDataPiece, Piece, PolyDataPiece, Version, VertexNumbers, Vtk,
};

/// One named point-data array.
#[derive(Debug, Clone, PartialEq)]
pub struct PointArray {
    pub name: String,
    pub ncomp: usize,
    pub data: ArrayData,
}

/// The values of a [`PointArray`].
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I64(Vec<i64>),
}

impl ArrayData {
    pub fn len(&self) -> usize {
        match self {
            ArrayData::F32(v) => v.len(),
            ArrayData::F64(v) => v.len(),
            ArrayData::I64(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The values as f64 (for checks and tests).
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            ArrayData::F32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::F64(v) => v.clone(),
            ArrayData::I64(v) => v.iter().map(|&x| x as f64).collect(),
        }
    }
}

impl PointArray {
    pub fn i64(name: &str, data: Vec<i64>) -> Self {
        PointArray {
            name: name.to_string(),
            ncomp: 1,
            data: ArrayData::I64(data),
        }
    }

    pub fn f32(name: &str, ncomp: usize, data: Vec<f32>) -> Self {
        PointArray {
            name: name.to_string(),
            ncomp,
            data: ArrayData::F32(data),
        }
    }

    fn into_attribute(self) -> Attribute {
        let elem = if self.ncomp == 3 {
            ElementType::Vectors
        } else {
            ElementType::Scalars {
                num_comp: self.ncomp as u32,
                lookup_table: None,
            }
        };
        let data = match self.data {
            ArrayData::F32(v) => IOBuffer::F32(v),
            ArrayData::F64(v) => IOBuffer::F64(v),
            ArrayData::I64(v) => IOBuffer::I64(v),
        };
        Attribute::DataArray(DataArray {
            name: self.name,
            elem,
            data,
        })
    }
}

/// Pads `D`-vectors to 3 components (z = 0 for 2D).
pub fn pad3<const D: usize>(v: &[[f32; D]]) -> Vec<f32> {
    let mut out = Vec::with_capacity(v.len() * 3);
    for x in v {
        for a in 0..3 {
            out.push(if a < D { x[a] } else { 0.0 });
        }
    }
    out
}

/// A VTK XML file around one data set.
fn vtk_file(data: DataSet) -> Vtk {
    Vtk {
        version: Version::Auto,
        title: String::new(),
        byte_order: ByteOrder::LittleEndian,
        file_path: None,
        data,
    }
}

fn serialise(path: &Path, vtk: Vtk) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    vtk.write_xml(&mut f)
        .map_err(|e| IoError::format(path, format!("cannot write VTK XML: {e}")))?;
    f.commit()
}

/// Writes points (flat x, y, z triples) with point-data arrays as `.vtp`.
pub fn write_points_vtp(path: &Path, points_xyz: Vec<f32>, arrays: Vec<PointArray>) -> Result<()> {
    let n = points_xyz.len() / 3;
    for a in &arrays {
        if a.data.len() != n * a.ncomp {
            return Err(IoError::format(
                path,
                format!(
                    "point array '{}' has {} values, expected {} × {}",
                    a.name,
                    a.data.len(),
                    n,
                    a.ncomp
                ),
            ));
        }
    }
    let verts = VertexNumbers::XML {
        connectivity: (0..n as u64).collect(),
        offsets: (1..=n as u64).collect(),
    };
    let piece = PolyDataPiece {
        points: IOBuffer::F32(points_xyz),
        verts: Some(verts),
        lines: None,
        polys: None,
        strips: None,
        data: Attributes {
            point: arrays.into_iter().map(PointArray::into_attribute).collect(),
            cell: vec![],
        },
    };
    serialise(path, vtk_file(DataSet::inline(piece)))
}

/// Writes a particle frame as `.vtp`: `velocity` (3-vector) and whichever of `density`,
/// `pressure`, `id`, `source`, `branch`, `patch` the frame has.
pub fn write_particles_vtp<const D: usize>(path: &Path, p: &Particles<D>) -> Result<()> {
    let mut arrays = vec![PointArray::f32("velocity", 3, pad3(&p.vel))];
    if let Some(r) = &p.rho {
        arrays.push(PointArray::f32("density", 1, r.clone()));
    }
    if let Some(pr) = &p.p {
        arrays.push(PointArray::f32("pressure", 1, pr.clone()));
    }
    for (name, v) in [
        ("id", &p.id),
        ("source", &p.source),
        ("branch", &p.branch),
        ("patch", &p.patch),
    ] {
        if let Some(v) = v {
            arrays.push(PointArray {
                name: name.into(),
                ncomp: 1,
                data: ArrayData::I64(v.clone()),
            });
        }
    }
    write_points_vtp(path, pad3(&p.pos), arrays)
}

/// Writes a 2D or 3D grid as `.vti` with its values as point data named `name` (vectors of a
/// 2D grid padded to 3 components).
pub fn write_grid_vti<const D: usize>(path: &Path, g: &Grid<D>, name: &str) -> Result<()> {
    write_grids_vti(path, &[(name, g)])
}

/// Writes two grids of the same placement into one `.vti` as two point-data arrays.
pub fn write_grid_vti_pair<const D: usize>(
    path: &Path,
    a: &Grid<D>,
    name_a: &str,
    b: &Grid<D>,
    name_b: &str,
) -> Result<()> {
    write_grids_vti(path, &[(name_a, a), (name_b, b)])
}

/// Writes grids of one placement as point-data arrays of one `.vti`.
pub fn write_grids_vti<const D: usize>(path: &Path, grids: &[(&str, &Grid<D>)]) -> Result<()> {
    assert!(
        D == 2 || D == 3,
        "VTI holds 2D or 3D grids; 4D grids go through io::grid"
    );
    let g = grids.first().expect("at least one grid").1;
    if let Some((name, _)) = grids.iter().find(|(_, o)| {
        o.dims() != g.dims() || o.origin() != g.origin() || o.spacing() != g.spacing()
    }) {
        return Err(IoError::format(
            path,
            format!("grid '{name}' has a different placement from the first grid"),
        ));
    }
    let dims = g.dims();
    let ext: [std::ops::RangeInclusive<i32>; 3] =
        std::array::from_fn(|a| 0..=(if a < D { dims[a] as i32 - 1 } else { 0 }));
    let origin: [f32; 3] = std::array::from_fn(|a| if a < D { g.origin()[a] as f32 } else { 0.0 });
    let spacing: [f32; 3] =
        std::array::from_fn(|a| if a < D { g.spacing()[a] as f32 } else { 1.0 });
    let point = grids
        .iter()
        .map(|(name, g)| {
            let (ncomp, values) = if D == 2 && g.ncomp() == 2 {
                let v: Vec<[f32; 2]> = g.data().chunks_exact(2).map(|c| [c[0], c[1]]).collect();
                (3, pad3(&v))
            } else {
                (g.ncomp(), g.data().to_vec())
            };
            PointArray::f32(name, ncomp, values).into_attribute()
        })
        .collect();
    let piece = ImageDataPiece {
        extent: Extent::Ranges(ext.clone()),
        data: Attributes {
            point,
            cell: vec![],
        },
    };
    serialise(
        path,
        vtk_file(DataSet::ImageData {
            extent: Extent::Ranges(ext),
            origin,
            spacing,
            meta: None,
            pieces: vec![Piece::Inline(Box::new(piece))],
        }),
    )
}

/// Writes a `.pvd` collection: `(time, file)` pairs, files stored relative to the `.pvd`'s
/// directory (ParaView resolves them from there).
pub fn write_pvd(path: &Path, entries: &[(f64, PathBuf)]) -> Result<()> {
    let base = path.parent().unwrap_or(Path::new(""));
    let mut xml = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for (t, file) in entries {
        let rel = file.strip_prefix(base).unwrap_or(file);
        let rel = rel
            .to_string_lossy()
            .replace('&', "&amp;")
            .replace('"', "&quot;")
            .replace('<', "&lt;");
        xml.push_str(&format!(
            "    <DataSet timestep=\"{t}\" group=\"\" part=\"0\" file=\"{rel}\"/>\n"
        ));
    }
    xml.push_str("  </Collection>\n</VTKFile>\n");
    write_atomic(path, |w| w.write_all(xml.as_bytes()))
}

/// Reads the `(time, file)` entries of a `.pvd` written by [`write_pvd`] (files resolved
/// against the `.pvd`'s directory).
pub fn read_pvd(path: &Path) -> Result<Vec<(f64, PathBuf)>> {
    let text = super::read_to_string(path)?;
    let base = path.parent().unwrap_or(Path::new(""));
    let attr = |tag: &str, key: &str| -> Option<String> {
        let start = tag.find(&format!("{key}=\""))? + key.len() + 2;
        let end = tag[start..].find('"')? + start;
        Some(
            tag[start..end]
                .replace("&quot;", "\"")
                .replace("&lt;", "<")
                .replace("&amp;", "&"),
        )
    };
    let mut out = Vec::new();
    for tag in text.split("<DataSet").skip(1) {
        let t = attr(tag, "timestep")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| IoError::format(path, "DataSet entry without a numeric timestep"))?;
        let file = attr(tag, "file")
            .ok_or_else(|| IoError::format(path, "DataSet entry without a file"))?;
        out.push((t, base.join(file)));
    }
    Ok(out)
}

/// Points and point-data arrays of a `.vtp` (for checks, tests and inspection).
#[derive(Debug, Clone, PartialEq)]
pub struct VtpContent {
    pub points: Vec<[f32; 3]>,
    pub verts: usize,
    pub arrays: Vec<PointArray>,
}

fn buffer_data(path: &Path, name: &str, b: IOBuffer) -> Result<ArrayData> {
    Ok(match b {
        IOBuffer::F32(v) => ArrayData::F32(v),
        IOBuffer::F64(v) => ArrayData::F64(v),
        IOBuffer::I64(v) => ArrayData::I64(v),
        IOBuffer::I32(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        IOBuffer::U64(v) => ArrayData::I64(v.into_iter().map(|x| x as i64).collect()),
        // SPlisHSPlasH writes its ids as unsigned 32-bit integers
        IOBuffer::U32(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        IOBuffer::I16(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        IOBuffer::U16(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        IOBuffer::I8(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        IOBuffer::U8(v) => ArrayData::I64(v.into_iter().map(i64::from).collect()),
        other => {
            // the variant's name only, not its values
            let kind = format!("{other:?}");
            let kind = kind.split('(').next().unwrap_or("?");
            return Err(IoError::format(
                path,
                format!("array '{name}' has an unsupported type ({kind})"),
            ));
        }
    })
}

/// Reads a legacy `.vtk` with vtkio, without the METADATA blocks of VTK 5.1 files (ParaView's
/// `SaveData(..., FileType=...)`), which vtkio does not know; XML files go to [`super::vtkxml`].
fn import_legacy(path: &Path) -> Result<Vtk> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    let bytes = strip_metadata(bytes);
    // vtkio's reader can panic on some inputs: turn that into an error
    match super::catch_quietly(move || Vtk::parse_legacy_be(&bytes[..])) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(IoError::format(
            path,
            format!("cannot read legacy VTK file ({e})"),
        )),
        Err(_) => Err(IoError::format(
            path,
            "cannot read legacy VTK file (the reader failed on its content)",
        )),
    }
}

/// Removes each `METADATA` block (a line `METADATA`, up to and including the next empty line)
/// from a legacy VTK file: it only names the arrays' component names and information keys.
fn strip_metadata(mut bytes: Vec<u8>) -> Vec<u8> {
    const TAG: &[u8] = b"\nMETADATA";
    let mut from = 0;
    while let Some(k) = bytes[from..].windows(TAG.len()).position(|w| w == TAG) {
        let at = from + k + 1;
        let after = &bytes[at + TAG.len() - 1..];
        if !matches!(after.first(), Some(b'\n') | Some(b'\r')) {
            from = at;
            continue;
        }
        let end = after
            .windows(2)
            .position(|w| w == b"\n\n")
            .map_or(bytes.len(), |e| at + TAG.len() - 1 + e + 2);
        bytes.drain(at..end);
        from = at;
    }
    bytes
}

fn attributes(path: &Path, attrs: Vec<Attribute>) -> Result<Vec<PointArray>> {
    let mut arrays = Vec::new();
    for a in attrs {
        match a {
            Attribute::DataArray(d) => {
                let ncomp = match d.elem {
                    ElementType::Vectors | ElementType::Normals => 3,
                    ElementType::Scalars { num_comp, .. } => num_comp as usize,
                    ElementType::Generic(n) => n as usize,
                    _ => 1,
                };
                let data = buffer_data(path, &d.name, d.data)?;
                arrays.push(PointArray {
                    name: d.name,
                    ncomp,
                    data,
                });
            }
            // legacy files keep all but the active arrays in a FIELD block
            Attribute::Field { data_array, .. } => {
                for f in data_array {
                    let data = buffer_data(path, &f.name, f.data)?;
                    arrays.push(PointArray {
                        name: f.name,
                        ncomp: f.elem as usize,
                        data,
                    });
                }
            }
        }
    }
    Ok(arrays)
}

/// Reads a point cloud with its point data from a `.vtp`, or from a legacy `.vtk` / XML `.vtu`
/// (PolyData or UnstructuredGrid, as SPlisHSPlasH's and DualSPHysics' particle exports are).
pub fn read_vtp(path: &Path) -> Result<VtpContent> {
    if super::extension(path) != "vtk" {
        let c = super::vtkxml::read(path)?;
        if c.kind == "ImageData" {
            return Err(IoError::format(
                path,
                "an ImageData file (a grid), not particles: expected PolyData or UnstructuredGrid",
            ));
        }
        return Ok(VtpContent {
            points: c
                .points
                .chunks_exact(3)
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect(),
            verts: c.cells,
            arrays: c.arrays,
        });
    }
    let vtk = import_legacy(path)?;
    let single = |n: usize| {
        IoError::format(
            path,
            format!("{n} pieces: only single-piece, inline point data is supported"),
        )
    };
    let (points, verts, data) = match vtk.data {
        DataSet::PolyData { mut pieces, .. } => match (pieces.len(), pieces.pop()) {
            (1, Some(Piece::Inline(p))) => {
                let verts = p.verts.as_ref().map_or(0, |v| v.num_cells());
                (p.points, verts, p.data)
            }
            (n, _) => return Err(single(n)),
        },
        DataSet::UnstructuredGrid { mut pieces, .. } => match (pieces.len(), pieces.pop()) {
            (1, Some(Piece::Inline(p))) => {
                let verts = p.cells.types.len();
                (p.points, verts, p.data)
            }
            (n, _) => return Err(single(n)),
        },
        _ => {
            return Err(IoError::format(
                path,
                "not a PolyData or UnstructuredGrid file (no particles)",
            ))
        }
    };
    let pts = points
        .cast_into::<f32>()
        .ok_or_else(|| IoError::format(path, "points are not numeric"))?;
    let points = pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok(VtpContent {
        points,
        verts,
        arrays: attributes(path, data.point)?,
    })
}

/// Point-data names other solvers use, per quantity (compared case-insensitively).
const VELOCITY_NAMES: [&str; 6] = ["vel", "velocity", "velocities", "v", "u", "velocity_mag3"];
const DENSITY_NAMES: [&str; 4] = ["rho", "density", "rhop", "densities"];
const PRESSURE_NAMES: [&str; 3] = ["p", "pressure", "press"];
const ID_NAMES: [&str; 4] = ["id", "ids", "idp", "particle_id"];

/// A particle frame from a VTK particle file (`.vtp`, `.vtu` or legacy `.vtk`): positions,
/// and velocity, density, pressure and id where an array of a known name holds them (others are
/// ignored), and whether a velocity array was there (else the velocities are zero). `dim` 2
/// keeps x and y (z must then be one constant).
pub fn read_vtk_particles(path: &Path, dim: usize) -> Result<(crate::particles::Cloud, bool)> {
    use crate::particles::{Cloud, Particles};
    let c = read_vtp(path)?;
    let n = c.points.len();
    // an array of a known name must have the shape its quantity has: a velocity of the wrong
    // length or component count is an error, not a silently zero velocity
    let find = |names: &[&str], ncomps: &[usize], what: &str| -> Result<Option<&PointArray>> {
        let Some(a) = c
            .arrays
            .iter()
            .find(|a| names.iter().any(|m| a.name.eq_ignore_ascii_case(m)))
        else {
            return Ok(None);
        };
        if ncomps.contains(&a.ncomp) && a.data.len() == n * a.ncomp {
            return Ok(Some(a));
        }
        let want = ncomps
            .iter()
            .map(|k| k.to_string())
            .collect::<Vec<_>>()
            .join(" or ");
        Err(IoError::format(
            path,
            format!(
                "array '{}' (the {what}) has {} values of {} component(s) for {n} points; \
                 expected {want} per point",
                a.name,
                a.data.len(),
                a.ncomp
            ),
        ))
    };
    let vel_comps: &[usize] = if dim == 2 { &[3, 2] } else { &[3] };
    let vel = find(&VELOCITY_NAMES, vel_comps, "velocity")?.map(|a| (a.ncomp, a.data.to_f64()));
    let scalar = |names: &[&str], what: &str| -> Result<Option<Vec<f32>>> {
        Ok(find(names, &[1], what)?.map(|a| {
            a.data
                .to_f64()
                .iter()
                .map(|&x| x as f32)
                .collect::<Vec<f32>>()
        }))
    };
    let id: Option<Vec<i64>> = find(&ID_NAMES, &[1], "particle ids")?
        .map(|a| a.data.to_f64().iter().map(|&x| x as i64).collect());
    fn build<const D: usize>(
        c: &VtpContent,
        vel: &Option<(usize, Vec<f64>)>,
        rho: Option<Vec<f32>>,
        p: Option<Vec<f32>>,
        id: Option<Vec<i64>>,
    ) -> Particles<D> {
        Particles {
            pos: c
                .points
                .iter()
                .map(|x| std::array::from_fn(|a| x[a]))
                .collect(),
            vel: match vel {
                Some((k, v)) => v
                    .chunks_exact(*k)
                    .map(|x| std::array::from_fn(|a| x[a] as f32))
                    .collect(),
                None => vec![[0.0; D]; c.points.len()],
            },
            rho,
            p,
            id,
            source: None,
            branch: None,
            patch: None,
        }
    }
    let (rho, p) = (
        scalar(&DENSITY_NAMES, "density")?,
        scalar(&PRESSURE_NAMES, "pressure")?,
    );
    let cloud = match dim {
        2 => {
            if let Some(z) = c.points.first().map(|x| x[2]) {
                if c.points.iter().any(|x| x[2] != z) {
                    return Err(IoError::format(
                        path,
                        "--dim 2 but the points' z varies: not a 2D cloud",
                    ));
                }
            }
            Cloud::D2(build::<2>(&c, &vel, rho, p, id))
        }
        3 => Cloud::D3(build::<3>(&c, &vel, rho, p, id)),
        d => {
            return Err(IoError::format(
                path,
                format!("dimension {d}: expected 2 or 3"),
            ))
        }
    };
    if cloud.is_empty() {
        return Err(IoError::format(path, "no particles"));
    }
    crate::with_cloud!(&cloud, q => q.check().map_err(|m| IoError::format(path, m)))?;
    Ok((cloud, vel.is_some()))
}

/// Node counts, origin, spacing and point-data arrays of a `.vti`.
#[derive(Debug, Clone, PartialEq)]
pub struct VtiContent {
    pub dims: [usize; 3],
    pub origin: [f32; 3],
    pub spacing: [f32; 3],
    pub arrays: Vec<PointArray>,
}

/// Reads a single-piece `.vti`.
pub fn read_vti(path: &Path) -> Result<VtiContent> {
    let c = super::vtkxml::read(path)?;
    let Some(im) = c.image.as_ref() else {
        return Err(IoError::format(path, "not an ImageData file (a grid)"));
    };
    Ok(VtiContent {
        dims: im.dims(),
        origin: im.origin.map(|v| v as f32),
        spacing: im.spacing.map(|v| v as f32),
        arrays: c.arrays,
    })
}

/// Writes a mesh as `.vtp`: triangles as `polys` (cell size 3) or segments as `lines` (2).
pub fn write_mesh_vtp(path: &Path, m: &crate::mesh::Mesh) -> Result<()> {
    write_mesh_vtp_with(path, m, Vec::new())
}

/// [`write_mesh_vtp`] with integer cell arrays (name, one value per cell), e.g. sph-sim's
/// `geometry.vtp` with its `kind` per cell.
pub fn write_labelled_mesh_vtp(
    path: &Path,
    m: &crate::mesh::Mesh,
    labels: &[(&str, Vec<i64>)],
) -> Result<()> {
    let mut cell = Vec::new();
    for (name, v) in labels {
        if v.len() != m.cells.len() {
            return Err(IoError::format(
                path,
                format!(
                    "cell array '{name}' has {} values for {} cells",
                    v.len(),
                    m.cells.len()
                ),
            ));
        }
        cell.push(PointArray::i64(name, v.clone()).into_attribute());
    }
    write_mesh_vtp_with(path, m, cell)
}

fn write_mesh_vtp_with(path: &Path, m: &crate::mesh::Mesh, cell: Vec<Attribute>) -> Result<()> {
    let n = m.cells.len() as u64;
    let k = m.cell_size as u64;
    let connectivity: Vec<u64> = m
        .cells
        .iter()
        .flat_map(|c| c[..m.cell_size].iter().map(|&i| i as u64))
        .collect();
    let cells = VertexNumbers::XML {
        connectivity,
        offsets: (1..=n).map(|i| i * k).collect(),
    };
    let (lines, polys) = if m.cell_size == 2 {
        (Some(cells), None)
    } else {
        (None, Some(cells))
    };
    let piece = PolyDataPiece {
        points: IOBuffer::F32(m.vertices.iter().flatten().copied().collect()),
        verts: None,
        lines,
        polys,
        strips: None,
        data: Attributes {
            point: vec![],
            cell,
        },
    };
    serialise(path, vtk_file(DataSet::inline(piece)))
}
