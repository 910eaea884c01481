//! The local motion of a particle's neighbourhood between two frames: the affine map
//! x ↦ x + d_j + G_j (x − x_j) fitted by least squares to the displacements of the particles
//! within a radius of particle j (paper B's outputs sit around their input point; carried
//! along by this map they move, turn and stretch with the liquid, as a pattern fixed in the
//! material would). Used by `pc-upsample run`'s steady outputs and by `eval-metrics jitter`,
//! which measures motion relative to it.

use crate::spatial::CellGrid;
use rayon::prelude::*;

/// The affine motion of one particle's neighbourhood from one frame to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalMotion<const D: usize> {
    /// The particle's own displacement d_j.
    pub d: [f32; D],
    /// The displacement gradient G_j (row a: ∂d_a/∂x): zero where too few neighbours moved.
    pub g: [[f32; D]; D],
}

impl<const D: usize> LocalMotion<D> {
    /// Where a point at offset `o` from the particle (in the first frame) is in the second,
    /// as an offset from the particle there: o + G o.
    pub fn carry(&self, o: [f32; D]) -> [f32; D] {
        std::array::from_fn(|a| o[a] + (0..D).map(|b| self.g[a][b] * o[b]).sum::<f32>())
    }
}

/// Inverts a D × D matrix by Gauss–Jordan elimination with partial pivoting; `None` when
/// singular.
fn invert<const D: usize>(mut m: [[f64; D]; D]) -> Option<[[f64; D]; D]> {
    let mut inv = [[0.0; D]; D];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for c in 0..D {
        let p = (c..D).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))?;
        if m[p][c].abs() < 1e-300 {
            return None;
        }
        m.swap(c, p);
        inv.swap(c, p);
        let s = 1.0 / m[c][c];
        for k in 0..D {
            m[c][k] *= s;
            inv[c][k] *= s;
        }
        for r in 0..D {
            if r != c {
                let f = m[r][c];
                for k in 0..D {
                    m[r][k] -= f * m[c][k];
                    inv[r][k] -= f * inv[c][k];
                }
            }
        }
    }
    Some(inv)
}

/// The local motion from frame `a` to frame `b` of every particle of `a` that `b` has
/// (`next[j]`: its index in `b`, None where it vanished), from the neighbours within `radius`
/// that both frames have: G = (Σ Δd Δxᵀ)(Σ Δx Δxᵀ + ε I)⁻¹ with Δx, Δd the neighbours' offsets
/// and displacements relative to the particle's, ε = 10⁻³ radius² (a particle with fewer than
/// D + 1 moving neighbours gets G = 0: it moves rigidly).
pub fn local_motion<const D: usize>(
    a: &[[f32; D]],
    b: &[[f32; D]],
    next: &[Option<usize>],
    radius: f32,
) -> Vec<Option<LocalMotion<D>>> {
    let grid = CellGrid::build(0.5 * radius, a);
    let disp = |j: usize| -> Option<[f64; D]> {
        next[j].map(|n| std::array::from_fn(|k| b[n][k] as f64 - a[j][k] as f64))
    };
    let eps = 1e-3 * (radius as f64) * (radius as f64);
    (0..a.len())
        .into_par_iter()
        .map(|j| {
            let dj = disp(j)?;
            let mut xx = [[0.0f64; D]; D];
            let mut dx = [[0.0f64; D]; D];
            let mut count = 0;
            grid.for_each_neighbor(a, a[j], radius, |k, _, _| {
                let k = k as usize;
                if k == j {
                    return;
                }
                let Some(dk) = disp(k) else { return };
                let ox: [f64; D] = std::array::from_fn(|c| a[k][c] as f64 - a[j][c] as f64);
                for r in 0..D {
                    for c in 0..D {
                        xx[r][c] += ox[r] * ox[c];
                        dx[r][c] += (dk[r] - dj[r]) * ox[c];
                    }
                }
                count += 1;
            });
            let mut g = [[0f32; D]; D];
            if count > D {
                for (r, row) in xx.iter_mut().enumerate() {
                    row[r] += eps;
                }
                if let Some(inv) = invert(xx) {
                    for r in 0..D {
                        for c in 0..D {
                            g[r][c] = (0..D).map(|k| dx[r][k] * inv[k][c]).sum::<f64>() as f32;
                        }
                    }
                }
            }
            Some(LocalMotion {
                d: std::array::from_fn(|k| dj[k] as f32),
                g,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_affine_flow_is_recovered_exactly_and_carries_offsets_with_it() {
        // a lattice turned by 0.1 rad about z and stretched 5% along x, then moved by (1, 2, 3)
        let a: Vec<[f32; 3]> = (0..216)
            .map(|i| {
                [
                    (i % 6) as f32 * 0.1,
                    ((i / 6) % 6) as f32 * 0.1,
                    (i / 36) as f32 * 0.1,
                ]
            })
            .collect();
        let (c, s) = (0.1f32.cos(), 0.1f32.sin());
        let m = [[1.05 * c, -s, 0.0], [1.05 * s, c, 0.0], [0.0, 0.0, 1.0]];
        let map = |p: [f32; 3]| -> [f32; 3] {
            std::array::from_fn(|r| {
                (0..3).map(|k| m[r][k] * p[k]).sum::<f32>() + [1.0, 2.0, 3.0][r]
            })
        };
        // b in reverse order: indices differ, identities do not
        let b: Vec<[f32; 3]> = a.iter().rev().map(|&p| map(p)).collect();
        let next: Vec<Option<usize>> = (0..a.len()).map(|j| Some(a.len() - 1 - j)).collect();
        let lm = local_motion(&a, &b, &next, 0.25);
        for j in [0, 43, 100, 215] {
            let l = lm[j].expect("moved");
            for r in 0..3 {
                for k in 0..3 {
                    let want = m[r][k] - if r == k { 1.0 } else { 0.0 };
                    assert!((l.g[r][k] - want).abs() < 2e-3, "{j}: G {:?}", l.g);
                }
            }
            // an offset o from particle j lands where the map takes a[j] + o
            let o = [0.03f32, -0.02, 0.01];
            let got = l.carry(o);
            let p = map(std::array::from_fn(|k| a[j][k] + o[k]));
            let q = b[next[j].unwrap()];
            for k in 0..3 {
                assert!((got[k] - (p[k] - q[k])).abs() < 1e-4, "{got:?}");
            }
        }
        // a particle that vanished has no motion; one whose neighbours all vanished moves rigidly
        let mut next2 = next.clone();
        next2[5] = None;
        assert!(local_motion(&a, &b, &next2, 0.25)[5].is_none());
        let lone: Vec<Option<usize>> = (0..a.len())
            .map(|j| (j == 7).then(|| next[7].unwrap()))
            .collect();
        assert_eq!(
            local_motion(&a, &b, &lone, 0.25)[7].unwrap().g,
            [[0.0; 3]; 3]
        );
    }
}
