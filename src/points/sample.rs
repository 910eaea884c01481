//! A particle frame's fields at other points: the normalised (Shepard) kernel average of the
//! particles around each point,
//!
//!   f(q) = Σ_j w(|q − x_j| / h) f_j / Σ_j w(|q − x_j| / h),   w(u) = (1 − u²)³ for u < 1
//!   (Zhu & Bridson's kernel, as the level set uses),
//!
//! exact for a constant field, and for a linear one up to the gradient times how far the
//! neighbours' weighted centroid lies from the point (small inside the liquid, where the
//! neighbourhood is balanced; toward the interior at a free surface). A point with no particle within h takes its nearest
//! particle's value (looked for up to 4h), and failing that its `fallback`'s.
//!
//! `pc-upsample run` gives its generated points the input's velocity (and density and pressure
//! where the input has them) this way at the points' final positions: the source point's own
//! value, what it wrote before, is the value up to several input spacings away once the liquid
//! has stretched the pattern the steady filter carries (docs/pc-upsample.md).

use crate::sdf::zb_kernel as weight;
use crate::spatial::CellGrid;
use rayon::prelude::*;

/// The kernel averages at `q` of the `c`-channel values `vals` (`vals[j * c..(j + 1) * c]` for
/// particle `j` at `x[j]`), over the particles within `h`; `fallback[i]` is the particle whose
/// value point `i` takes when no particle lies within 4h. Returns `q.len() * c` values.
pub fn kernel_average<const D: usize>(
    x: &[[f32; D]],
    vals: &[f32],
    c: usize,
    h: f32,
    q: &[[f32; D]],
    fallback: &[usize],
) -> Vec<f32> {
    assert_eq!(vals.len(), x.len() * c, "values per particle");
    assert_eq!(fallback.len(), q.len(), "a fallback per point");
    let mut out = vec![0f32; q.len() * c];
    if x.is_empty() || c == 0 {
        return out;
    }
    let grid = CellGrid::build(h, x);
    let inv_h2 = 1.0 / (h * h);
    out.par_chunks_mut(c)
        .zip(q.par_iter().zip(fallback.par_iter()))
        .for_each_init(
            || vec![0f64; c],
            |acc, (o, (&p, &fb))| {
                acc.iter_mut().for_each(|a| *a = 0.0);
                let mut wsum = 0f64;
                grid.for_each_neighbor(x, p, h, |j, _, d2| {
                    let w = f64::from(weight(d2 * inv_h2));
                    if w > 0.0 {
                        wsum += w;
                        let v = &vals[j as usize * c..(j as usize + 1) * c];
                        acc.iter_mut()
                            .zip(v)
                            .for_each(|(a, &b)| *a += w * f64::from(b));
                    }
                });
                if wsum > 0.0 {
                    o.iter_mut()
                        .zip(acc.iter())
                        .for_each(|(o, a)| *o = (a / wsum) as f32);
                    return;
                }
                let mut best = (f32::INFINITY, fb);
                grid.for_each_neighbor(x, p, 4.0 * h, |j, _, d2| {
                    if d2 < best.0 {
                        best = (d2, j as usize);
                    }
                });
                o.copy_from_slice(&vals[best.1 * c..(best.1 + 1) * c]);
            },
        );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(n: usize, s: f32) -> Vec<[f32; 3]> {
        let mut x = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    x.push([i as f32 * s, j as f32 * s, k as f32 * s]);
                }
            }
        }
        x
    }

    #[test]
    fn a_constant_field_is_exact_and_a_linear_one_holds_inside() {
        let s = 0.1;
        let x = lattice(12, s);
        // f = (2, a + b·x) per particle
        let f = |p: [f32; 3]| [2.0, 0.5 + 3.0 * p[0] - 1.0 * p[1] + 0.25 * p[2]];
        let vals: Vec<f32> = x.iter().flat_map(|&p| f(p)).collect();
        // points off the lattice, well inside (a balanced neighbourhood)
        let q: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let t = i as f32 / 50.0;
                [0.4 + 0.3 * t, 0.5 + 0.17 * (7.0 * t).sin(), 0.6 - 0.2 * t]
            })
            .collect();
        let out = kernel_average(&x, &vals, 2, 2.0 * s, &q, &vec![0; q.len()]);
        for (i, p) in q.iter().enumerate() {
            let want = f(*p);
            assert!((out[2 * i] - 2.0).abs() < 1e-6, "{}", out[2 * i]);
            // a linear field on a lattice: exact up to the lattice's asymmetry about q
            assert!(
                (out[2 * i + 1] - want[1]).abs() < 0.02 * s * 3.0,
                "{p:?}: {} vs {}",
                out[2 * i + 1],
                want[1]
            );
        }
    }

    #[test]
    fn a_point_away_from_the_particles_takes_the_nearest_value_or_its_fallback() {
        let x = vec![[0.0, 0.0], [1.0, 0.0]];
        let vals = vec![10.0, 20.0];
        // within h of particle 1 only, beyond h of both (within 4h of particle 1), beyond 4h
        let q = vec![[0.9, 0.0], [1.3, 0.0], [9.0, 0.0]];
        let out = kernel_average(&x, &vals, 1, 0.2, &q, &[0, 0, 0]);
        assert_eq!(out, vec![20.0, 20.0, 10.0]);
        // two particles at equal weight: their mean; the weight falls with distance
        let out = kernel_average(&x, &vals, 1, 0.8, &[[0.5, 0.0], [0.4, 0.0]], &[0, 0]);
        assert!((out[0] - 15.0).abs() < 1e-5, "{}", out[0]);
        assert!(out[1] > 10.0 && out[1] < 15.0, "{}", out[1]);
        assert!(kernel_average::<2>(&[], &[], 1, 0.2, &q, &[0, 0, 0])
            .iter()
            .all(|&v| v == 0.0));
    }
}
