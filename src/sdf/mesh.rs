//! Zero-level-set extraction for inspection: naive surface nets (Gibson 1998), the dual variant of
//! marching cubes. One vertex per grid cell that the surface crosses, at the mean of that cell's
//! edge crossings; one quad (3D, as two triangles) or one segment (2D) per grid edge with a sign
//! change, joining the cells around it. The result is watertight and needs no case tables.

use super::NodeField;
use crate::grid::Grid;
use rayon::prelude::*;

pub use crate::mesh::{Mesh, Surfaces};

/// Extracts the zero level set of a 2D or 3D scalar grid.
pub fn zero_level_set<const D: usize>(phi: &Grid<D>) -> Mesh {
    surface_nets(phi)
}

/// Surface nets over any node field, dense or block-sparse: cells are visited through the slot
/// of their lowest corner, so a sparse field only visits its stored blocks.
pub fn surface_nets<const D: usize, F: NodeField<D>>(phi: &F) -> Mesh {
    assert!(D == 2 || D == 3, "surface nets for 2D and 3D grids");
    let dims = phi.dims();
    let h = phi.spacing();
    let o = phi.origin();
    let inside = |idx: [usize; D]| phi.value(idx) < 0.0;
    // slots whose cells all have one sign (a sparse field's uniform blocks) have nothing
    let uniform = phi.uniform_cells();
    let skip = |slot: usize| uniform.as_ref().is_some_and(|(n, f)| f[slot / n]);
    // one vertex per crossed cell (indexed by its lowest corner's slot), in parallel (cells whose
    // corners agree in sign are skipped after the sign test); rayon's collect keeps the slot
    // order, so the output is deterministic
    let found: Vec<(usize, [f32; 3])> = (0..phi.num_slots())
        .into_par_iter()
        .filter_map(|slot| {
            if skip(slot) {
                return None;
            }
            let c = phi.node_of_slot(slot)?;
            if (0..D).any(|a| c[a] + 1 >= dims[a]) {
                return None;
            }
            let corner_idx = |corner: usize| -> [usize; D] {
                std::array::from_fn(|b| c[b] + ((corner >> b) & 1))
            };
            let s0 = inside(corner_idx(0));
            if (1..(1usize << D)).all(|k| inside(corner_idx(k)) == s0) {
                return None;
            }
            // edges of the cell: along axis a, from corners with bit a = 0
            let mut sum = [0f64; D];
            let mut count = 0;
            for corner in 0..(1usize << D) {
                let p0 = corner_idx(corner);
                for a in 0..D {
                    if (corner >> a) & 1 == 1 {
                        continue;
                    }
                    let mut p1 = p0;
                    p1[a] += 1;
                    let (f0, f1) = (phi.value(p0), phi.value(p1));
                    if (f0 < 0.0) != (f1 < 0.0) {
                        let t = (f0 / (f0 - f1)) as f64;
                        for b in 0..D {
                            sum[b] += o[b] + (p0[b] as f64 + if b == a { t } else { 0.0 }) * h[b];
                        }
                        count += 1;
                    }
                }
            }
            let v = std::array::from_fn(|b| {
                if b < D {
                    (sum[b] / count as f64) as f32
                } else {
                    0.0
                }
            });
            Some((slot, v))
        })
        .collect();
    // vertex id per cell (u32::MAX: none), indexed by the slot of the lowest corner
    let mut vertex_of: Vec<u32> = vec![u32::MAX; phi.num_slots()];
    let mut vertices = Vec::with_capacity(found.len());
    for (k, (cell, v)) in found.into_iter().enumerate() {
        vertex_of[cell] = k as u32;
        vertices.push(v);
    }
    // every grid edge with a sign change whose surrounding cells all exist, in parallel
    let quads: Vec<[[u32; 3]; 2]> = (0..phi.num_slots() * D)
        .into_par_iter()
        .filter_map(|e| {
            let (slot, a) = (e / D, e % D);
            if skip(slot) {
                return None;
            }
            let p0 = phi.node_of_slot(slot)?;
            if p0[a] + 1 >= dims[a] {
                return None;
            }
            let mut p1 = p0;
            p1[a] += 1;
            let (i0, i1) = (inside(p0), inside(p1));
            if i0 == i1 {
                return None;
            }
            let mut others = [0usize; 2];
            for (k, b) in (0..D).filter(|&b| b != a).enumerate() {
                others[k] = b;
            }
            if others[..D - 1]
                .iter()
                .any(|&b| p0[b] == 0 || p0[b] + 1 >= dims[b])
            {
                return None;
            }
            // the 2^(D−1) cells sharing this edge (lowest corners p0 − e_b or p0 along the
            // other axes), in counter-clockwise order in the plane of the other axes
            let cell = |d1: usize, d2: usize| -> u32 {
                let mut c = p0;
                c[others[0]] = p0[others[0]] - 1 + d1;
                if D == 3 {
                    c[others[1]] = p0[others[1]] - 1 + d2;
                }
                phi.slot_of(c).map_or(u32::MAX, |s| vertex_of[s])
            };
            let mut ids = if D == 2 {
                [cell(0, 0), cell(1, 0), 0, 0]
            } else {
                [cell(0, 0), cell(1, 0), cell(1, 1), cell(0, 1)]
            };
            if ids[..1 << (D - 1)].contains(&u32::MAX) {
                return None;
            }
            // orient the normals from inside to outside: the ring's normal is e_b1 × e_b2, which
            // is +e_a for a = 0, 2 and −e_a for a = 1; outside lies along +e_a when p0 is inside
            if D == 3 && (i0 != (a != 1)) {
                ids.reverse();
            }
            Some(if D == 2 {
                [[ids[0], ids[1], ids[1]], [u32::MAX; 3]]
            } else {
                [[ids[0], ids[1], ids[2]], [ids[0], ids[2], ids[3]]]
            })
        })
        .collect();
    let cells: Vec<[u32; 3]> = quads
        .into_iter()
        .flatten()
        .filter(|t| t[0] != u32::MAX)
        .collect();
    Mesh {
        vertices,
        cells,
        cell_size: if D == 2 { 2 } else { 3 },
    }
}

impl Mesh {
    /// Total length (2D) or area (3D) of the extracted set.
    pub fn measure(&self) -> f64 {
        let v = |i: u32| self.vertices[i as usize].map(|x| x as f64);
        self.cells
            .iter()
            .map(|c| {
                let (a, b, d) = (v(c[0]), v(c[1]), v(c[2]));
                if self.cell_size == 2 {
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                } else {
                    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                    let w = [d[0] - a[0], d[1] - a[1], d[2] - a[2]];
                    let n = [
                        u[1] * w[2] - u[2] * w[1],
                        u[2] * w[0] - u[0] * w[2],
                        u[0] * w[1] - u[1] * w[0],
                    ];
                    0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
                }
            })
            .sum()
    }
}

/// The zero level set of a scalar grid for viewing: one mesh of a 2D or 3D grid, or one per
/// time node of a 4D grid or of a 2D+t grid (`time_axis`, 3D: contour lines per time node), at
/// times `origin_t + k·spacing_t`.
pub fn surfaces(grid: &crate::grid::AnyGrid, time_axis: bool) -> Result<Surfaces, String> {
    use crate::grid::AnyGrid;
    let nc = crate::with_grid!(grid, g => g.ncomp());
    if nc != 1 {
        return Err(format!(
            "a surface needs a scalar grid, not {nc} components"
        ));
    }
    Ok(match grid {
        AnyGrid::D2(g) => Surfaces {
            meshes: vec![zero_level_set(g)],
            times: None,
        },
        AnyGrid::D3(g) if time_axis => surface_series::<3, 2>(g),
        AnyGrid::D3(g) => Surfaces {
            meshes: vec![zero_level_set(g)],
            times: None,
        },
        AnyGrid::D4(g) => surface_series::<4, 3>(g),
    })
}

/// One zero level set per time node of a space-time grid.
fn surface_series<const D: usize, const E: usize>(g: &Grid<D>) -> Surfaces {
    let n = g.dims()[D - 1];
    Surfaces {
        meshes: (0..n)
            .map(|k| zero_level_set(&g.time_slice::<E>(k).remove(0)))
            .collect(),
        times: Some((0..n).map(|k| g.time_of(k)).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn circle_and_sphere_have_the_right_length_and_area() {
        let c = Grid::<2>::from_fn([41, 41], [-1.0; 2], [0.05; 2], |p| {
            ((p[0] * p[0] + p[1] * p[1]).sqrt() - 0.6) as f32
        })
        .unwrap();
        let m = zero_level_set(&c);
        let want = 2.0 * std::f64::consts::PI * 0.6;
        assert!(
            (m.measure() / want - 1.0).abs() < 0.03,
            "length {} vs {want}",
            m.measure()
        );
        // closed: every vertex is used by exactly two segments
        let mut uses = vec![0; m.vertices.len()];
        for s in &m.cells {
            uses[s[0] as usize] += 1;
            uses[s[1] as usize] += 1;
        }
        assert!(uses.iter().all(|&u| u == 2));
        let s = Grid::<3>::from_fn([31, 31, 31], [-1.0; 3], [1.0 / 15.0; 3], |p| {
            ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.7) as f32
        })
        .unwrap();
        let m = zero_level_set(&s);
        let want = 4.0 * std::f64::consts::PI * 0.49;
        assert!(
            (m.measure() / want - 1.0).abs() < 0.05,
            "area {} vs {want}",
            m.measure()
        );
        // watertight: every edge is shared by exactly two triangles
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &m.cells {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        assert!(edges.values().all(|&n| n == 2), "mesh is not closed");
    }
}
