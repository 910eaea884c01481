//! Where liquid points may be: the tank's interior minus its solid obstacles (axis-aligned
//! boxes, as sph-sim's scenes have them). Generated points that leave it are projected back
//! (`pc-upsample run`), and `eval-metrics clean` counts the points of any sequence outside it.
//! Paper B's network knows nothing of walls; this is our addition, so that upsampled liquid never
//! sits inside a wall or below the floor.

/// The region, with every wall moved inwards (and every obstacle grown) by `margin`.
#[derive(Debug, Clone, PartialEq)]
pub struct Confinement<const D: usize> {
    lo: [f32; D],
    hi: [f32; D],
    obstacles: Vec<([f32; D], [f32; D])>,
}

impl<const D: usize> Confinement<D> {
    /// From the domain corners and the obstacle boxes `(min, max)`, each `D` long (entries of
    /// other lengths are an error naming them), with walls `margin` thick.
    pub fn new(
        domain_min: &[f64],
        domain_max: &[f64],
        obstacles: &[(Vec<f64>, Vec<f64>)],
        margin: f32,
    ) -> Result<Self, String> {
        let corner = |v: &[f64], what: &str| -> Result<[f32; D], String> {
            if v.len() != D || v.iter().any(|x| !x.is_finite()) {
                return Err(format!("{what} {v:?} is not {D} finite numbers"));
            }
            Ok(std::array::from_fn(|a| v[a] as f32))
        };
        let (dlo, dhi) = (
            corner(domain_min, "domain_min")?,
            corner(domain_max, "domain_max")?,
        );
        if !(margin >= 0.0) {
            return Err(format!("margin {margin} is not ≥ 0"));
        }
        let mut lo = dlo;
        let mut hi = dhi;
        for a in 0..D {
            if !(dlo[a] < dhi[a]) {
                return Err(format!(
                    "the domain {domain_min:?} .. {domain_max:?} is empty along axis {a}"
                ));
            }
            // a margin wider than half the tank would leave nothing: keep the middle plane
            let m = margin.min(0.5 * (dhi[a] - dlo[a]));
            lo[a] += m;
            hi[a] -= m;
        }
        let obstacles = obstacles
            .iter()
            .enumerate()
            .map(|(i, (a, b))| {
                let (mut a, mut b) = (
                    corner(a, &format!("obstacles[{i}].min"))?,
                    corner(b, &format!("obstacles[{i}].max"))?,
                );
                for k in 0..D {
                    a[k] -= margin;
                    b[k] += margin;
                }
                Ok((a, b))
            })
            .collect::<Result<_, String>>()?;
        Ok(Confinement { lo, hi, obstacles })
    }

    /// Whether `p` lies in the region (on its boundary counts as inside).
    pub fn contains(&self, p: &[f32; D]) -> bool {
        (0..D).all(|a| p[a] >= self.lo[a] && p[a] <= self.hi[a])
            && !self.obstacles.iter().any(|o| strictly_inside(p, o))
    }

    /// Moves `p` to a near point of the region: mirrored at the tank's walls (a point d beyond a
    /// wall lands d inside it, so that what overflows a wall keeps its spread instead of piling
    /// up in the wall's plane; clamped where the mirror image would cross the opposite wall),
    /// then, if inside a solid, moved to the nearest of the points reached by one (else two)
    /// moves onto a face of an obstacle, along one axis each, that lie in the region. Returns
    /// whether it moved.
    pub fn project(&self, p: &mut [f32; D]) -> bool {
        if self.contains(p) {
            return false;
        }
        for a in 0..D {
            if p[a] < self.lo[a] {
                p[a] = 2.0 * self.lo[a] - p[a];
            } else if p[a] > self.hi[a] {
                p[a] = 2.0 * self.hi[a] - p[a];
            }
        }
        self.clamp(p);
        if self.contains(p) {
            return true;
        }
        let from = *p;
        let dist2 = |q: &[f32; D]| (0..D).map(|a| (q[a] - from[a]).powi(2)).sum::<f32>();
        let mut frontier = vec![from];
        for _round in 0..2 {
            let mut next = Vec::new();
            let mut best: Option<[f32; D]> = None;
            for q in &frontier {
                for o in &self.obstacles {
                    for a in 0..D {
                        for face in [o.0[a], o.1[a]] {
                            let mut c = *q;
                            c[a] = face;
                            self.clamp(&mut c);
                            if self.contains(&c) {
                                if best.is_none_or(|b| dist2(&c) < dist2(&b)) {
                                    best = Some(c);
                                }
                            } else {
                                next.push(c);
                            }
                        }
                    }
                }
            }
            if let Some(b) = best {
                *p = b;
                return true;
            }
            frontier = next;
        }
        true
    }

    fn clamp(&self, p: &mut [f32; D]) {
        for a in 0..D {
            p[a] = p[a].clamp(self.lo[a], self.hi[a]);
        }
    }
}

fn strictly_inside<const D: usize>(p: &[f32; D], o: &([f32; D], [f32; D])) -> bool {
    (0..D).all(|a| p[a] > o.0[a] && p[a] < o.1[a])
}

/// The fraction of points that have another point closer than `dist` (clumping; brute force
/// within a cell grid of cell size `dist`).
pub fn clumped_fraction<const D: usize>(pos: &[[f32; D]], dist: f32) -> f64 {
    if pos.len() < 2 || !(dist > 0.0) {
        return 0.0;
    }
    let grid = crate::spatial::CellGrid::<D>::build(dist, pos);
    let d2 = dist * dist;
    use rayon::prelude::*;
    let n = (0..pos.len())
        .into_par_iter()
        .filter(|&i| {
            let mut near = false;
            grid.for_each_neighbor(pos, pos[i], dist, |j, _, r2| {
                if j as usize != i && r2 < d2 {
                    near = true;
                }
            });
            near
        })
        .count();
    n as f64 / pos.len() as f64
}

/// Separates points closer than `dist` to each other: `iters` Jacobi sweeps in which every point
/// of a pair at distance d < dist moves (dist − d)/4 away from the other (half the deficit shared
/// by the two, halved again so that a point with several close neighbours does not overshoot),
/// the moves of all pairs summed per point from the positions before the sweep, then the point
/// projected into `confine` ([`Confinement::project`]). The moves vanish as d reaches dist, so
/// the result is a continuous function of the input: points that move smoothly over frames keep
/// moving smoothly (no point jumps), unlike a rejection or a re-sampling would make them. Pairs
/// at one position separate along an axis picked from their indices. Deterministic for any
/// thread count (each point sums its neighbours in the cell grid's fixed order). Returns how
/// many points moved (had a neighbour closer than `dist` in some sweep).
pub fn relax<const D: usize>(
    pos: &mut [[f32; D]],
    dist: f32,
    iters: usize,
    confine: &Confinement<D>,
) -> usize {
    use rayon::prelude::*;
    if pos.len() < 2 || !(dist > 0.0) || iters == 0 {
        return 0;
    }
    let mut moved = vec![false; pos.len()];
    let mut grid = crate::spatial::CellGrid::<D>::new(dist);
    let mut next = pos.to_vec();
    for _ in 0..iters {
        grid.rebuild(pos);
        let cur: &[[f32; D]] = pos;
        let any = next
            .par_iter_mut()
            .zip(moved.par_iter_mut())
            .enumerate()
            .map(|(i, (q, m))| {
                let p = cur[i];
                let mut push = [0f32; D];
                let mut near = false;
                grid.for_each_neighbor(cur, p, dist, |j, d, r2| {
                    let j = j as usize;
                    if j == i {
                        return;
                    }
                    near = true;
                    let r = r2.sqrt();
                    let dir: [f32; D] = if r > 1e-7 * dist {
                        std::array::from_fn(|a| d[a] / r)
                    } else {
                        // coincident: opposite directions for the two, along an axis of the pair
                        let axis = (i.min(j) ^ i.max(j)) % D;
                        let s = if i < j { 1.0 } else { -1.0 };
                        std::array::from_fn(|a| if a == axis { s } else { 0.0 })
                    };
                    let k = 0.25 * (dist - r);
                    for a in 0..D {
                        push[a] += k * dir[a];
                    }
                });
                *q = p;
                if near {
                    for a in 0..D {
                        q[a] += push[a];
                    }
                    confine.project(q);
                    *m = true;
                }
                near
            })
            .reduce(|| false, |a, b| a || b);
        pos.copy_from_slice(&next);
        if !any {
            break;
        }
    }
    moved.iter().filter(|&&m| m).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tank() -> Confinement<2> {
        // a 1 × 1 tank with a step [0, 0.4] × [0, 0.3] on its floor, walls 0.01 thick
        Confinement::new(
            &[0.0, 0.0],
            &[1.0, 1.0],
            &[(vec![0.0, 0.0], vec![0.4, 0.3])],
            0.01,
        )
        .unwrap()
    }

    #[test]
    fn points_inside_stay_and_points_outside_come_back_to_the_nearest_face() {
        let c = tank();
        let mut p = [0.5, 0.5];
        assert!(!c.project(&mut p));
        assert_eq!(p, [0.5, 0.5]);
        // 0.21 below the floor's margin: mirrored, 0.21 above it
        let mut p = [0.7, -0.2];
        assert!(c.project(&mut p));
        assert!(
            (p[0] - 0.7).abs() < 1e-6 && (p[1] - 0.22).abs() < 1e-6,
            "{p:?}"
        );
        // beyond the right wall and the ceiling: mirrored at both
        let mut p = [1.3, 1.2];
        assert!(c.project(&mut p));
        assert!(
            (p[0] - 0.68).abs() < 1e-6 && (p[1] - 0.78).abs() < 1e-6,
            "{p:?}"
        );
        // so far out that the mirror image crosses the opposite wall: clamped there
        let mut p = [0.7, 2.5];
        assert!(c.project(&mut p));
        assert_eq!(p, [0.7, 0.01]);
        // inside the step, nearer its top (0.3 + 0.01) than its right face (0.4 + 0.01)
        let mut p = [0.2, 0.28];
        assert!(c.project(&mut p));
        assert!(
            (p[0] - 0.2).abs() < 1e-6 && (p[1] - 0.31).abs() < 1e-6,
            "{p:?}"
        );
        // nearer its right face; its left face is flush with the tank wall and not a way out
        let mut p = [0.395, 0.1];
        assert!(c.project(&mut p));
        assert!(
            (p[0] - 0.41).abs() < 1e-6 && (p[1] - 0.1).abs() < 1e-6,
            "{p:?}"
        );
        let mut p = [0.005, 0.1];
        assert!(c.project(&mut p));
        assert!(c.contains(&p), "{p:?}");
        assert!(
            (p[0] - 0.41).abs() < 1e-6 || (p[1] - 0.31).abs() < 1e-6,
            "{p:?}"
        );
        for p in [[0.5f32, 0.0], [0.2, 0.2], [1.0, 0.5]] {
            assert!(!c.contains(&p), "{p:?}");
        }
    }

    #[test]
    fn what_overflows_a_wall_keeps_its_spread_instead_of_a_sheet_on_the_wall() {
        // a blob straddling the floor: clamping put every point below onto the floor's plane
        // (the "row of points pinned along the floor" of the upsampled dam break)
        let c = tank();
        let mut rng = crate::spatial::SplitMix64(3);
        let mut u = || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let pts: Vec<[f32; 2]> = (0..2000)
            .map(|_| [0.5 + 0.1 * u(), -0.05 + 0.1 * u()])
            .collect();
        let below = pts.iter().filter(|p| p[1] < 0.01).count();
        assert!(below > 1000, "{below}");
        let mut moved = pts.clone();
        for p in &mut moved {
            c.project(p);
            assert!(c.contains(p));
        }
        let on_plane = moved.iter().filter(|p| (p[1] - 0.01).abs() < 1e-4).count();
        assert!(
            on_plane <= 10,
            "{on_plane} of {below} points on the floor's plane"
        );
        // each mirrored point is as far above the plane as it was below
        for (a, b) in pts.iter().zip(&moved) {
            if a[1] < 0.01 {
                assert!(((b[1] - 0.01) - (0.01 - a[1])).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn every_projected_point_is_contained() {
        let c = Confinement::<3>::new(
            &[0.0; 3],
            &[1.0, 0.6, 0.5],
            &[
                (vec![0.2, 0.0, 0.0], vec![0.5, 0.2, 0.5]),
                (vec![0.5, 0.0, 0.0], vec![0.7, 0.35, 0.5]),
            ],
            0.02,
        )
        .unwrap();
        let mut rng = crate::spatial::SplitMix64(7);
        for _ in 0..20000 {
            let mut p: [f32; 3] = std::array::from_fn(|_| {
                (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 1.6 - 0.3
            });
            c.project(&mut p);
            assert!(c.contains(&p), "{p:?}");
        }
    }

    #[test]
    fn bad_corners_are_named() {
        let e = Confinement::<3>::new(&[0.0; 3], &[1.0, 1.0], &[], 0.0).unwrap_err();
        assert!(e.contains("domain_max"), "{e}");
        let e = Confinement::<2>::new(&[0.0; 2], &[1.0; 2], &[(vec![0.0], vec![1.0])], 0.0)
            .unwrap_err();
        assert!(e.contains("obstacles[0].min"), "{e}");
        assert!(Confinement::<2>::new(&[0.0; 2], &[0.0, 1.0], &[], 0.0).is_err());
    }

    fn open_box() -> Confinement<3> {
        Confinement::new(&[-10.0; 3], &[10.0; 3], &[], 0.0).unwrap()
    }

    #[test]
    fn relaxation_halves_a_pairs_deficit_per_sweep_about_its_midpoint() {
        // two points 0.1 apart, dist 1: each sweep moves both a quarter of the deficit apart,
        // so the deficit after n sweeps is 0.9 / 2^n, the midpoint fixed
        for n in [1usize, 3, 6] {
            let mut pos = vec![[0.3f32, 0.2, 0.1], [0.4, 0.2, 0.1]];
            assert_eq!(relax(&mut pos, 1.0, n, &open_box()), 2);
            let d = pos[1][0] - pos[0][0];
            let want = 1.0 - 0.9 / (1u32 << n) as f32;
            assert!((d - want).abs() < 1e-5, "{n} sweeps: {d} vs {want}");
            assert!((pos[0][0] + pos[1][0] - 0.7).abs() < 1e-5);
            assert_eq!((pos[0][1], pos[1][2]), (0.2, 0.1));
        }
        // coincident points separate along one axis, in opposite directions
        let mut pos = vec![[1.0f32, 1.0, 1.0]; 2];
        relax(&mut pos, 0.5, 1, &open_box());
        let d: Vec<f32> = (0..3).map(|a| pos[1][a] - pos[0][a]).collect();
        assert!(
            (d.iter().map(|x| x.abs()).sum::<f32>() - 0.25).abs() < 1e-6,
            "{d:?}"
        );
    }

    #[test]
    fn relaxation_leaves_separated_points_and_keeps_all_inside() {
        // a lattice a little wider than dist: nothing moves
        let lattice: Vec<[f32; 3]> = (0..125)
            .map(|i| [(i % 5) as f32, (i / 5 % 5) as f32, (i / 25) as f32])
            .collect();
        let mut pos = lattice.clone();
        assert_eq!(relax(&mut pos, 0.99, 10, &open_box()), 0);
        assert_eq!(pos, lattice);
        // a random cloud, clumped, in a tank with a step: after relaxing none is closer than a
        // quarter of dist to another and every point is inside
        let c = Confinement::<3>::new(
            &[0.0; 3],
            &[1.0, 0.6, 0.3],
            &[(vec![0.5, 0.0, 0.0], vec![1.0, 0.2, 0.3])],
            0.01,
        )
        .unwrap();
        let mut rng = crate::spatial::SplitMix64(3);
        let mut pos: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                let mut p: [f32; 3] = std::array::from_fn(|a| {
                    (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * [1.0, 0.6, 0.3][a]
                });
                c.project(&mut p);
                p
            })
            .collect();
        // dist half the mean spacing (0.037), as pc-upsample uses it
        let dist = 0.018;
        let before = clumped_fraction(&pos, 0.25 * dist);
        assert!(before > 0.01, "{before}");
        let moved = relax(&mut pos, dist, 10, &c);
        assert!(moved > 100, "{moved}");
        assert!(pos.iter().all(|p| c.contains(p)));
        assert_eq!(clumped_fraction(&pos, 0.25 * dist), 0.0);
        // the same for any thread count
        let again = |threads| {
            let mut q: Vec<[f32; 3]> = lattice
                .iter()
                .map(|p| [p[0] * 0.02, p[1] * 0.015, p[2] * 0.01])
                .collect();
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| relax(&mut q, dist, 10, &c));
            q
        };
        assert_eq!(again(1), again(3));
    }

    #[test]
    fn clumping_counts_points_with_a_close_neighbour() {
        // a lattice of spacing 1 with two extra points 0.1 from lattice points
        let mut pos: Vec<[f32; 2]> = (0..100)
            .map(|i| [(i % 10) as f32, (i / 10) as f32])
            .collect();
        pos.push([3.1, 3.0]);
        pos.push([5.0, 5.1]);
        let f = clumped_fraction(&pos, 0.25);
        assert!((f - 4.0 / 102.0).abs() < 1e-12, "{f}");
        assert_eq!(clumped_fraction(&pos[..100], 0.25), 0.0);
        assert_eq!(clumped_fraction(&pos[..100], 1.01), 1.0);
    }
}
