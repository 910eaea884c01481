//! PLY point clouds through ply-rs-bw: vertex `x y z` plus optional float properties
//! `vx vy vz rho p` and int properties `id` (stable particle id) and `source` (in upsampled
//! frames, the input point each point came from). Binary little-endian or ASCII on output; any
//! PLY encoding on input.
//!
//! PLY has no notion of a 2D cloud: we write 2D clouds with z = 0 and a header comment
//! `liquid-dim 2`, and read a file back as 2D only when it carries that comment.

use super::{AtomicFile, IoError, Result};
use crate::particles::{Cloud, Particles};
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    DefaultElement, ElementDef, Encoding, Header, PropertyAccess, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;
use std::io::BufReader;
use std::path::Path;

/// How PLY frames are written (`--ply`, `--ply=ascii`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum PlyEncoding {
    /// Binary little-endian (compact; the default).
    Binary,
    /// ASCII (readable, about 3x larger).
    Ascii,
}

/// The properties we read and write, in file order.
const NAMES: [&str; 8] = ["x", "y", "z", "vx", "vy", "vz", "rho", "p"];
const DIM_COMMENT: &str = "liquid-dim 2";

/// The integer properties, in file order (after [`NAMES`]).
const INT_NAMES: [&str; 2] = ["id", "source"];

/// One vertex; `vals` follows [`NAMES`], `ints` [`INT_NAMES`]; `seen` records which float
/// properties the file had.
#[derive(Debug, Clone, Copy)]
struct Vertex {
    vals: [f32; 8],
    ints: [i64; 2],
    seen: u8,
}

fn slot(name: &str) -> Option<usize> {
    NAMES.iter().position(|n| *n == name)
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex {
            vals: [0.0; 8],
            ints: [0; 2],
            seen: 0,
        }
    }
    fn set_float(&mut self, name: &str, v: f32) -> ply_rs_bw::ply::PropertyAccessResult {
        if let Some(i) = slot(name) {
            self.vals[i] = v;
            self.seen |= 1 << i;
            return ply_rs_bw::ply::PropertyAccessResult::Set;
        }
        ply_rs_bw::ply::PropertyAccessResult::Ignored
    }
    fn set_double(&mut self, name: &str, v: f64) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_float(name, v as f32)
    }
    fn set_property(
        &mut self,
        name: &str,
        property: ply_rs_bw::ply::Property,
    ) -> ply_rs_bw::ply::PropertyAccessResult {
        if let Some(k) = INT_NAMES.iter().position(|n| *n == name) {
            use ply_rs_bw::ply::Property as P;
            let v = match property {
                P::Char(v) => v as i64,
                P::UChar(v) => v as i64,
                P::Short(v) => v as i64,
                P::UShort(v) => v as i64,
                P::Int(v) => v as i64,
                P::UInt(v) => v as i64,
                _ => return ply_rs_bw::ply::PropertyAccessResult::Ignored,
            };
            self.ints[k] = v;
            return ply_rs_bw::ply::PropertyAccessResult::Set;
        }
        // integer-typed coordinates and colours: keep what we know, ignore the rest
        if let (Some(_), Some(v)) = (slot(name), property.to_f32_lossy()) {
            return self.set_float(name, v);
        }
        ply_rs_bw::ply::PropertyAccessResult::Ignored
    }
    fn get_float(&self, name: &str) -> Option<f32> {
        slot(name).map(|i| self.vals[i])
    }
    fn get_int(&self, name: &str) -> Option<i32> {
        INT_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|k| self.ints[k] as i32)
    }
}

/// Reads a PLY point cloud (the `vertex` element; other elements are ignored).
pub fn read_ply(path: &Path) -> Result<Cloud> {
    let source: Box<dyn std::io::Read> = if super::is_stdio(path) {
        Box::new(super::stdin_bytes()?)
    } else {
        Box::new(super::open_file(path)?)
    };
    let mut reader = ply_rs_bw::parser::Reader::new(BufReader::new(source));
    let parser = Parser::<Vertex>::new();
    let header = parser
        .read_header(&mut reader)
        .map_err(|e| IoError::format(path, format!("not a valid PLY header ({e})")))?;
    let vertex_def = header
        .elements
        .get("vertex")
        .ok_or_else(|| IoError::format(path, "PLY file has no 'vertex' element"))?
        .clone();
    for axis in ["x", "y", "z"] {
        if !vertex_def.properties.contains_key(axis) {
            return Err(IoError::format(
                path,
                format!("PLY vertex element has no '{axis}' property"),
            ));
        }
    }
    let skip = Parser::<DefaultElement>::new();
    let mut vertices = Vec::new();
    for (name, def) in &header.elements {
        if name == "vertex" {
            vertices = parser
                .read_payload_for_element(&mut reader, def, &header)
                .map_err(|e| {
                    IoError::format(
                        path,
                        format!("PLY vertex data is truncated or malformed ({e})"),
                    )
                })?;
            break;
        }
        skip.read_payload_for_element(&mut reader, def, &header)
            .map_err(|e| {
                IoError::format(path, format!("PLY element '{name}' is malformed ({e})"))
            })?;
    }
    if vertices.len() != vertex_def.count {
        return Err(IoError::format(
            path,
            format!(
                "PLY file is truncated: {} of {} vertices",
                vertices.len(),
                vertex_def.count
            ),
        ));
    }
    let has = |n: &str| vertex_def.properties.contains_key(n);
    let is_2d = header.comments.iter().any(|c| c.trim() == DIM_COMMENT);
    let cloud = if is_2d {
        Cloud::D2(particles_from_vertices::<2>(&vertices, has))
    } else {
        if !vertices.is_empty() && vertices.iter().all(|v| v.vals[2] == 0.0) {
            return Err(IoError::format(
                path,
                format!(
                    "every vertex has z = 0 but the header lacks the comment '{DIM_COMMENT}': \
                     a 2D cloud? add 'comment {DIM_COMMENT}' to the header (or convert it to \
                     .npz with a [N, 2] 'pos') to read it as 2D"
                ),
            ));
        }
        Cloud::D3(particles_from_vertices::<3>(&vertices, has))
    };
    Ok(cloud)
}

fn particles_from_vertices<const D: usize>(
    v: &[Vertex],
    has: impl Fn(&str) -> bool,
) -> Particles<D> {
    let pos = v
        .iter()
        .map(|x| std::array::from_fn(|a| x.vals[a]))
        .collect();
    let vel = v
        .iter()
        .map(|x| std::array::from_fn(|a| x.vals[3 + a]))
        .collect();
    let scalar = |i: usize| has(NAMES[i]).then(|| v.iter().map(|x| x.vals[i]).collect());
    let int = |k: usize| has(INT_NAMES[k]).then(|| v.iter().map(|x| x.ints[k]).collect());
    Particles {
        pos,
        vel,
        rho: scalar(6),
        p: scalar(7),
        id: int(0),
        source: int(1),
        branch: None,
        patch: None,
    }
}

/// Writes a point cloud as PLY (binary little-endian unless `ascii`), atomically.
pub fn write_ply<const D: usize>(path: &Path, p: &Particles<D>, ascii: bool) -> Result<()> {
    assert!(D == 2 || D == 3, "PLY clouds are 2D or 3D");
    let mut header = Header::new();
    header.encoding = if ascii {
        Encoding::Ascii
    } else {
        Encoding::BinaryLittleEndian
    };
    header.comments.push(format!(
        "written by liquid-dl {}",
        env!("CARGO_PKG_VERSION")
    ));
    if D == 2 {
        header.comments.push(DIM_COMMENT.to_string());
    }
    let mut def = ElementDef::new("vertex".to_string());
    def.count = p.len();
    let mut used: Vec<usize> = (0..6).collect();
    if p.rho.is_some() {
        used.push(6);
    }
    if p.p.is_some() {
        used.push(7);
    }
    for &i in &used {
        let name = NAMES[i].to_string();
        def.properties.insert(
            name.clone(),
            PropertyDef::new(name, PropertyType::Scalar(ScalarType::Float)),
        );
    }
    let ints: [Option<&Vec<i64>>; 2] = [p.id.as_ref(), p.source.as_ref()];
    for (k, col) in ints.iter().enumerate() {
        let Some(col) = col else { continue };
        if let Some(bad) = col.iter().find(|v| i32::try_from(**v).is_err()) {
            return Err(IoError::format(
                path,
                format!(
                    "'{}' value {bad} does not fit PLY's 32-bit int",
                    INT_NAMES[k]
                ),
            ));
        }
        let name = INT_NAMES[k].to_string();
        def.properties.insert(
            name.clone(),
            PropertyDef::new(name, PropertyType::Scalar(ScalarType::Int)),
        );
    }
    header.elements.insert("vertex".to_string(), def.clone());

    let writer = Writer::<Vertex>::new();
    let mut f = AtomicFile::create(path)?;
    let werr = |e: std::io::Error| IoError::os(path, e);
    writer.write_header(&mut f, &header).map_err(werr)?;
    for i in 0..p.len() {
        let mut v = Vertex::new();
        for a in 0..D {
            v.vals[a] = p.pos[i][a];
            v.vals[3 + a] = p.vel[i][a];
        }
        if let Some(r) = &p.rho {
            v.vals[6] = r[i];
        }
        if let Some(pr) = &p.p {
            v.vals[7] = pr[i];
        }
        for (k, col) in ints.iter().enumerate() {
            if let Some(col) = col {
                v.ints[k] = col[i];
            }
        }
        if ascii {
            writer.write_ascii_element(&mut f, &v, &def).map_err(werr)?;
        } else {
            writer
                .write_little_endian_element(&mut f, &v, &def)
                .map_err(werr)?;
        }
    }
    f.commit()
}

/// Writes a triangle mesh as binary little-endian PLY (`vertex` x y z, `face` vertex_indices).
pub fn write_mesh_ply(path: &Path, m: &crate::mesh::Mesh) -> Result<()> {
    use std::io::Write;
    if m.cell_size != 3 {
        return Err(IoError::format(
            path,
            "PLY meshes hold triangles; write a 2D zero level set (segments) as .vtp",
        ));
    }
    let mut f = AtomicFile::create(path)?;
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by liquid-dl {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        env!("CARGO_PKG_VERSION"),
        m.vertices.len(),
        m.cells.len()
    );
    let mut buf = Vec::with_capacity(header.len() + m.vertices.len() * 12 + m.cells.len() * 13);
    buf.extend_from_slice(header.as_bytes());
    for v in &m.vertices {
        for c in v {
            buf.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in &m.cells {
        buf.push(3);
        for &i in t {
            buf.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    f.write_all(&buf).map_err(|e| IoError::os(path, e))?;
    f.commit()
}
