//! Surface detection on particle clouds: which points lie on the liquid surface, and how far
//! every point is from it (the narrow band of paper B's patch centres).
//!
//! A point is on the surface when its neighbourhood within h = 2 spacings is lopsided: the mean
//! offset to its neighbours exceeds 0.2·h (a half-space neighbourhood gives 0.375·h in 3D and
//! 0.42·h in 2D, the second particle layer about 0.13·h, a full one ≈ 0), or when it has fewer
//! than a third of the neighbours of a full neighbourhood (spray).

use crate::spatial::CellGrid;
use rayon::prelude::*;

/// Neighbourhood radius in particle spacings.
pub const NEIGHBOURHOOD: f32 = 2.0;
/// Mean neighbour offset (fraction of the neighbourhood radius) above which a point is surface.
pub const OFFSET_THRESHOLD: f32 = 0.2;

/// Neighbours a full neighbourhood of radius `h` holds at particle spacing `s` (lattice estimate).
fn full_count<const D: usize>(h: f32, s: f32) -> f32 {
    let ratio = h / s;
    match D {
        2 => std::f32::consts::PI * ratio * ratio,
        _ => 4.0 / 3.0 * std::f32::consts::PI * ratio.powi(D as i32),
    }
}

/// Surface flags for every point of a cloud with particle spacing `spacing`.
pub fn surface_flags<const D: usize>(pos: &[[f32; D]], spacing: f32) -> Vec<bool> {
    let h = NEIGHBOURHOOD * spacing;
    let grid = CellGrid::build(0.5 * h, pos);
    let min_count = full_count::<D>(h, spacing) / 3.0;
    pos.par_iter()
        .enumerate()
        .map(|(i, &x)| {
            let mut sum = [0f32; D];
            let mut count = 0usize;
            grid.for_each_neighbor(pos, x, h, |j, d, _| {
                if j as usize != i {
                    for a in 0..D {
                        sum[a] += d[a];
                    }
                    count += 1;
                }
            });
            if (count as f32) < min_count {
                return true;
            }
            let mean = crate::vecn::norm(sum) / count as f32;
            mean > OFFSET_THRESHOLD * h
        })
        .collect()
}

/// Distance of every point to the nearest surface point, up to `cutoff` (0 on the surface;
/// infinite beyond the cutoff or when there is no surface point). A cell-grid search, so the
/// cost grows with the cutoff, not with the cloud's depth.
pub fn surface_distance<const D: usize>(pos: &[[f32; D]], flags: &[bool], cutoff: f32) -> Vec<f32> {
    let surf: Vec<[f32; D]> = pos
        .iter()
        .zip(flags)
        .filter(|(_, &f)| f)
        .map(|(p, _)| *p)
        .collect();
    if surf.is_empty() || !(cutoff > 0.0) {
        return flags
            .iter()
            .map(|&f| if f { 0.0 } else { f32::INFINITY })
            .collect();
    }
    let grid = CellGrid::build(0.5 * cutoff, &surf);
    pos.par_iter()
        .zip(flags.par_iter())
        .map(|(q, &f)| {
            if f {
                return 0.0;
            }
            let mut best = f32::INFINITY;
            grid.for_each_neighbor(&surf, *q, cutoff, |_, _, d2| best = best.min(d2));
            best.sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lattice points of spacing s in the box [0, n·s)^D.
    fn block<const D: usize>(n: usize, s: f32) -> Vec<[f32; D]> {
        (0..n.pow(D as u32))
            .map(|l| {
                let mut r = l;
                std::array::from_fn(|_| {
                    let k = r % n;
                    r /= n;
                    (k as f32 + 0.5) * s
                })
            })
            .collect()
    }

    fn check<const D: usize>(n: usize) {
        let s = 0.1;
        let pos = block::<D>(n, s);
        let flags = surface_flags(&pos, s);
        for (p, &f) in pos.iter().zip(&flags) {
            // distance to the nearest face of the block, in spacings (outer layer: 0.5)
            let depth = p
                .iter()
                .map(|&x| x.min(n as f32 * s - x) / s)
                .fold(f32::INFINITY, f32::min);
            if depth < 1.0 {
                assert!(f, "{D}D: outer-layer point {p:?} not flagged");
            } else if depth > 2.0 {
                assert!(!f, "{D}D: interior point {p:?} at depth {depth} flagged");
            }
        }
        let dist = surface_distance(&pos, &flags, 1.0);
        for (p, &d) in pos.iter().zip(&dist) {
            let depth = p
                .iter()
                .map(|&x| x.min(n as f32 * s - x))
                .fold(f32::INFINITY, f32::min);
            // the surface points are the outer one or two layers: distance ≈ depth − (0.5..1.5)s
            assert!(
                d <= depth && d >= depth - 1.6 * s,
                "{D}D: {p:?} depth {depth} dist {d}"
            );
        }
    }

    #[test]
    fn outer_layer_is_surface_interior_is_not() {
        check::<2>(14);
        check::<3>(10);
    }

    #[test]
    fn isolated_points_are_surface_and_no_surface_means_infinite_distance() {
        let pos = vec![[0.0f32, 0.0], [5.0, 5.0]];
        assert_eq!(surface_flags(&pos, 0.1), vec![true, true]);
        assert!(surface_distance(&pos, &[false, false], 1.0)
            .iter()
            .all(|d| d.is_infinite()));
    }
}
