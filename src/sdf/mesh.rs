//! Zero-level-set extraction for inspection: naive surface nets (Gibson 1998), the dual variant of
//! marching cubes. One vertex per grid cell that the surface crosses, at the mean of that cell's
//! edge crossings; one quad (3D, as two triangles) or one segment (2D) per grid edge with a sign
//! change, joining the cells around it. The result is watertight and needs no case tables.

use super::NodeField;
use crate::grid::Grid;
use rayon::prelude::*;

pub use crate::mesh::{Mesh, Surfaces};

/// Where a crossed cell's vertex goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum VertexPlacement {
    /// The mean of the cell's edge crossings (naive surface nets).
    #[default]
    Mean,
    /// The point nearest, in the least-squares sense, to the tangent lines or planes at the
    /// cell's edge crossings (the quadratic error function of dual contouring, Ju et al. 2002),
    /// with normals from the field's gradient, regularised towards the mean and kept in the
    /// cell: edges and corners of the level set stay sharp.
    Sharp,
}

/// Weight of the pull towards the crossings' mean in the sharp placement, relative to one
/// tangent plane: directions the planes leave open (along a flat face, along an edge) stay at
/// the mean.
const QEF_REG: f64 = 0.05;

/// Extracts the zero level set of a 2D or 3D scalar grid.
pub fn zero_level_set<const D: usize>(phi: &Grid<D>) -> Mesh {
    surface_nets(phi)
}

/// Surface nets over any node field with the default vertex placement.
pub fn surface_nets<const D: usize, F: NodeField<D>>(phi: &F) -> Mesh {
    surface_nets_with(phi, VertexPlacement::default())
}

/// The x minimising Σ_k (n_k·(x − p_k))² + λ|x − c|² over the crossings p_k with unit normals
/// n_k, c their mean, in the box `lo ..= lo + h` (relative coordinates about c; Gaussian
/// elimination of the small symmetric positive definite system).
fn qef_point<const D: usize>(
    pts: &[[f64; D]],
    nrm: &[[f64; D]],
    c: [f64; D],
    lo: [f64; D],
    h: [f64; D],
) -> [f64; D] {
    let mut a = [[0f64; D]; D];
    let mut b = [0f64; D];
    for (p, n) in pts.iter().zip(nrm) {
        let d: f64 = (0..D).map(|k| n[k] * (p[k] - c[k])).sum();
        for r in 0..D {
            for k in 0..D {
                a[r][k] += n[r] * n[k];
            }
            b[r] += n[r] * d;
        }
    }
    for (r, row) in a.iter_mut().enumerate() {
        row[r] += QEF_REG;
    }
    // forward elimination (no pivoting needed: A + λI is symmetric positive definite)
    for col in 0..D {
        for r in col + 1..D {
            let f = a[r][col] / a[col][col];
            for k in col..D {
                a[r][k] -= f * a[col][k];
            }
            b[r] -= f * b[col];
        }
    }
    let mut y = [0f64; D];
    for r in (0..D).rev() {
        let s: f64 = (r + 1..D).map(|k| a[r][k] * y[k]).sum();
        y[r] = (b[r] - s) / a[r][r];
    }
    std::array::from_fn(|k| (c[k] + y[k]).clamp(lo[k], lo[k] + h[k]))
}

/// Surface nets over any node field, dense or block-sparse: cells are visited through the slot
/// of their lowest corner, so a sparse field only visits its stored blocks.
pub fn surface_nets_with<const D: usize, F: NodeField<D>>(
    phi: &F,
    placement: VertexPlacement,
) -> Mesh {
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
            // crossings and normals for the sharp placement (at most 12 edges in 3D)
            let mut pts = [[0f64; D]; 12];
            let mut nrm = [[0f64; D]; 12];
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
                        let x: [f64; D] = std::array::from_fn(|b| {
                            o[b] + (p0[b] as f64 + if b == a { t } else { 0.0 }) * h[b]
                        });
                        for b in 0..D {
                            sum[b] += x[b];
                        }
                        if placement == VertexPlacement::Sharp {
                            let (g0, g1) = (phi.gradient_at(p0), phi.gradient_at(p1));
                            let g: [f64; D] = std::array::from_fn(|b| {
                                (1.0 - t) * g0[b] as f64 + t * g1[b] as f64
                            });
                            let len = g.iter().map(|v| v * v).sum::<f64>().sqrt();
                            pts[count] = x;
                            nrm[count] = if len > 0.0 {
                                g.map(|v| v / len)
                            } else {
                                [0.0; D]
                            };
                        }
                        count += 1;
                    }
                }
            }
            let mean: [f64; D] = std::array::from_fn(|b| sum[b] / count as f64);
            let at = match placement {
                VertexPlacement::Mean => mean,
                VertexPlacement::Sharp => {
                    let lo: [f64; D] = std::array::from_fn(|b| o[b] + c[b] as f64 * h[b]);
                    qef_point(&pts[..count], &nrm[..count], mean, lo, h)
                }
            };
            let v = std::array::from_fn(|b| if b < D { at[b] as f32 } else { 0.0 });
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

    /// Exact signed distance to the box |x − c| ≤ e, and the unsigned distance of a point to
    /// its surface.
    fn box_sdf(p: [f64; 3], c: [f64; 3], e: [f64; 3]) -> f64 {
        let q: [f64; 3] = std::array::from_fn(|a| (p[a] - c[a]).abs() - e[a]);
        let out = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
        out + q[0].max(q[1]).max(q[2]).min(0.0)
    }

    #[test]
    fn sharp_placement_keeps_a_box_edges_and_corners_and_the_same_topology() {
        // a box whose faces, edges and corners fall between nodes
        let (c, e) = ([0.013, -0.021, 0.007], [0.53, 0.41, 0.37]);
        let h = 0.05;
        let g = Grid::<3>::from_fn([31, 31, 31], [-0.75; 3], [h; 3], |p| {
            box_sdf(p, c, e) as f32
        })
        .unwrap();
        let worst = |m: &Mesh| {
            m.vertices
                .iter()
                .map(|v| box_sdf(v.map(|x| x as f64), c, e).abs() / h)
                .fold(0.0, f64::max)
        };
        let (mean, sharp) = (
            surface_nets_with(&g, VertexPlacement::Mean),
            surface_nets_with(&g, VertexPlacement::Sharp),
        );
        // the mean rounds edges and corners by up to half a cell; the tangent planes meet near
        // them (central-difference normals are exact on faces but blurred within a cell of an
        // edge, where the outside distance is rounded): measured 0.45 → 0.23 cells worst,
        // 0.080 → 0.039 rms
        let rms = |m: &Mesh| {
            (m.vertices
                .iter()
                .map(|v| (box_sdf(v.map(|x| x as f64), c, e) / h).powi(2))
                .sum::<f64>()
                / m.vertices.len() as f64)
                .sqrt()
        };
        let (wm, ws) = (worst(&mean), worst(&sharp));
        let (rm, rs) = (rms(&mean), rms(&sharp));
        assert!(
            wm > 0.4 && rm > 0.07,
            "mean placement: worst {wm}, rms {rm} cells"
        );
        assert!(
            ws < 0.3 && rs < 0.5 * rm,
            "sharp placement: worst {ws}, rms {rs} cells"
        );
        assert_eq!(mean.cells, sharp.cells);
        // the area comes closer to the box's (the mean cuts edges and corners off)
        let area = 8.0 * (e[0] * e[1] + e[1] * e[2] + e[0] * e[2]);
        let (am, asharp) = (mean.measure() / area - 1.0, sharp.measure() / area - 1.0);
        assert!(
            asharp.abs() < am.abs() && asharp.abs() < 0.05,
            "area {am} {asharp}"
        );
        // in 2D the same for a rectangle's corners
        let g2 = Grid::<2>::from_fn([31, 31], [-0.75; 2], [h; 2], |p| {
            box_sdf([p[0], p[1], 0.0], c, [e[0], e[1], 1.0]) as f32
        })
        .unwrap();
        let worst2 = |m: &Mesh| {
            m.vertices
                .iter()
                .map(|v| box_sdf([v[0] as f64, v[1] as f64, 0.0], c, [e[0], e[1], 1.0]).abs() / h)
                .fold(0.0, f64::max)
        };
        let (m2, s2) = (
            surface_nets_with(&g2, VertexPlacement::Mean),
            surface_nets_with(&g2, VertexPlacement::Sharp),
        );
        // measured 0.39 → 0.12 cells worst
        let (w2m, w2s) = (worst2(&m2), worst2(&s2));
        assert!(
            w2m > 0.3 && w2s < 0.5 * w2m,
            "2D: worst {w2m} (mean), {w2s} (sharp)"
        );
    }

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
