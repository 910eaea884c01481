//! Surface meshes as data: what `sdf::mesh` extracts and `io` writes (kept below both, so that
//! `io` needs nothing from the algorithms).

/// A triangle mesh (3D) or a set of line segments (2D) with vertices padded to 3D.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    /// Triangles (3D) or segments (2D, third index unused and equal to the second).
    pub cells: Vec<[u32; 3]>,
    /// 2 for segments, 3 for triangles.
    pub cell_size: usize,
}

/// A surface, or a time series of surfaces (`times`, one per mesh).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Surfaces {
    pub meshes: Vec<Mesh>,
    pub times: Option<Vec<f64>>,
}
