//! Seamless patch transitions for `pc-upsample run` (issue 41): every patch that contains an
//! input point contributes that point's r outputs, weighted by where the point sits in the patch
//! and by how long the patch has lived and will live, so that a point's outputs change
//! continuously when the decomposition hands it from one patch to another.
//!
//! The paper switches instantaneously: each input point takes the r outputs of the one patch
//! that owns it (the nearest centre), so when ownership changes between frames its outputs
//! jump to another patch's answer for the same point (0.94% of all output points jumped more
//! than half an output spacing per frame, 96% of those at a hand-over). Here the output of
//! source point j, branch b is
//!
//!   y_jb = Σ_p w_p(j) (c_p + R g_pjb) / Σ_p w_p(j),   w_p(j) = s(|x_j − c_p| / R) · τ_p,
//!
//! over the patches p whose rows hold j, with the spatial weight s(u) = (1 − u²)² (1 at the
//! centre, 0 with zero slope at the rim, so a point entering or leaving a patch fades) and the
//! temporal weight τ_p rising geometrically over the `fade` frames after a patch's birth and falling over the
//! `fade` frames before its death (births and deaths are known from the decomposition's patch
//! ids, a window of `fade` frames around each frame). Branches are matched by index: the r
//! branches of the network are its r output generators, the same learned functions in every
//! patch.

use std::collections::HashSet;

/// How `run` hands points between patches.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Transitions {
    /// Every patch containing a point contributes, weighted (see the module doc).
    Seamless,
    /// The paper's hand-over: each point takes its owning patch's outputs alone.
    Switch,
}

/// The spatial weight s(u) = (1 − u²)² of a point at u = distance / R from a patch centre.
pub fn spatial_weight(u: f32) -> f32 {
    let v = 1.0 - u * u;
    if v > 0.0 {
        v * v
    } else {
        0.0
    }
}

/// The weight of a patch in the frame it is born (or the last before it dies).
pub const FADE_FLOOR: f32 = 1e-3;

/// The temporal weight of a patch present for `before` frames before this one and `after`
/// frames after it (each counted up to `fade`; beyond the sequence counts as present): a
/// geometric ramp FLOOR^(1 − m/fade), m = min(before, after), from [`FADE_FLOOR`] in the frame
/// of its birth (or death) to 1 after `fade` frames. Geometric, not linear: patches are born
/// where the existing cover is weak (a point near the rims of its patches has a spatial
/// weight of a few percent), and a newcomer's share w/(w + w_existing) must pass through that
/// scale gradually, not in its first frame. 1 when `fade` is 0.
pub fn temporal_weight(before: usize, after: usize, fade: usize) -> f32 {
    let m = before.min(after);
    if fade == 0 || m >= fade {
        return 1.0;
    }
    FADE_FLOOR.powf(1.0 - m as f32 / fade as f32)
}

/// The patch ids of every frame of a decomposition, for the temporal weights.
#[derive(Debug, Clone, Default)]
pub struct Lifetimes {
    ids: Vec<HashSet<i64>>,
}

impl Lifetimes {
    pub fn new(ids: Vec<Vec<i64>>) -> Self {
        Lifetimes {
            ids: ids.into_iter().map(|v| v.into_iter().collect()).collect(),
        }
    }

    /// Frames (up to `fade`) patch `pid` is present before and after frame `at`, counting
    /// frames beyond the decomposition's ends as present.
    pub fn around(&self, at: usize, pid: i64, fade: usize) -> (usize, usize) {
        let present =
            |k: isize| k < 0 || k as usize >= self.ids.len() || self.ids[k as usize].contains(&pid);
        let count = |step: isize| {
            (1..=fade as isize)
                .take_while(|&i| present(at as isize + step * i))
                .count()
        };
        (count(-1), count(1))
    }
}

/// The weighted sums of one frame's outputs, per input point and branch.
pub struct Blend<const D: usize> {
    r: usize,
    acc: Vec<[f64; D]>,
    wsum: Vec<f64>,
    /// Per point: the largest contribution's weight and its patch id.
    best: Vec<(f32, i64)>,
}

impl<const D: usize> Blend<D> {
    pub fn new(points: usize, r: usize) -> Self {
        Blend {
            r,
            acc: vec![[0.0; D]; points * r],
            wsum: vec![0.0; points],
            best: vec![(0.0, -1); points],
        }
    }

    /// Adds patch `pid`'s r outputs `ys` (world positions) for point `j` with weight `w`.
    pub fn add(&mut self, j: usize, w: f32, pid: i64, ys: &[[f32; D]]) {
        if !(w > 0.0) {
            return;
        }
        let r = self.r;
        for (acc, y) in self.acc[j * r..(j + 1) * r].iter_mut().zip(ys) {
            for a in 0..D {
                acc[a] += w as f64 * y[a] as f64;
            }
        }
        self.wsum[j] += w as f64;
        if w > self.best[j].0 {
            self.best[j] = (w, pid);
        }
    }

    /// Whether point `j` got any contribution.
    pub fn covered(&self, j: usize) -> bool {
        self.wsum[j] > 0.0
    }

    /// Point `j`'s r blended outputs and the patch id that contributed most.
    pub fn outputs(&self, j: usize) -> (impl Iterator<Item = [f32; D]> + '_, i64) {
        let inv = 1.0 / self.wsum[j];
        let it = self.acc[j * self.r..(j + 1) * self.r]
            .iter()
            .map(move |a| std::array::from_fn(|k| (a[k] * inv) as f32));
        (it, self.best[j].1)
    }
}

/// Steady outputs: each output point follows the liquid's local motion from the frame before
/// ([`crate::points::motion`]: moved, turned and stretched with its source's neighbourhood)
/// and moves toward the network's answer only where it is more than `tau` from it, by `rate`
/// of the excess per frame and never more than `step`. The network places the points; the
/// liquid carries them. A pattern the network would have slide, turn against the liquid or
/// wobble by less than `tau` stays fixed in the material, as the dense ground truth's samples
/// are (paper B's Table 2 counts every point that slides from one truth sample to another); an
/// answer that moved by more is followed, gliding at most `step` per frame instead of jumping.
/// A carried point farther than `leash` from every input point has left the liquid (the affine
/// carry extrapolated it off a stretching surface or out of a splash) and follows its answer
/// without the dead zone, at the same rate, with a step of at least how far beyond the leash
/// it is (a point that drifted out faster than the step brought it back returns at once).
#[derive(Debug, Clone)]
pub struct Steady<const D: usize> {
    tau: f32,
    rate: f32,
    step: f32,
    leash: f32,
    radius: f32,
    prev: Option<Held<D>>,
}

/// The last frame's input points and output offsets.
#[derive(Debug, Clone)]
struct Held<const D: usize> {
    x: Vec<[f32; D]>,
    index: std::collections::HashMap<i64, usize>,
    start: Vec<usize>,
    off: Vec<[f32; D]>,
}

impl<const D: usize> Steady<D> {
    /// `tau` (world units, 0: the network's answer every frame), `rate` in (0, 1], `step` the
    /// longest correction per frame (world units, > 0; infinite: no limit), `leash` the
    /// distance from every input point beyond which a carried point has left the liquid and
    /// is corrected without the dead zone (world units; 0: never), `radius` of the local
    /// motion's neighbourhood (world units).
    pub fn new(tau: f32, rate: f32, step: f32, leash: f32, radius: f32) -> Self {
        Steady {
            tau,
            rate,
            step,
            leash,
            radius,
            prev: None,
        }
    }

    /// Moves this frame's outputs `pos` (the network's answer; source j's outputs are
    /// `pos[start[j]..start[j + 1]]`, `x` and `ids` the input points) to where the filter keeps
    /// them; returns how many output points stayed where the liquid carried them (within `tau`
    /// of the network's answer, inside the liquid).
    pub fn apply(
        &self,
        x: &[[f32; D]],
        ids: &[i64],
        start: &[usize],
        pos: &mut [[f32; D]],
    ) -> usize {
        let Some(h) = self.prev.as_ref().filter(|_| self.tau > 0.0) else {
            return 0;
        };
        let index: std::collections::HashMap<i64, usize> =
            ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let mut next: Vec<Option<usize>> = vec![None; h.x.len()];
        for (&id, &jp) in &h.index {
            next[jp] = index.get(&id).copied();
        }
        let motion = crate::points::motion::local_motion(&h.x, x, &next, self.radius);
        let (tau, leash) = (self.tau, self.leash);
        let grid = (leash > 0.0).then(|| crate::spatial::CellGrid::build(leash, x));
        // how far beyond the leash a point is from every input point (0: in the liquid, the
        // common case, found within one leash; beyond, looked for up to 4 leashes out)
        let gap = |c: [f32; D]| -> f32 {
            grid.as_ref().map_or(0.0, |g| {
                let mut inside = false;
                g.for_each_neighbor(x, c, leash, |_, _, _| inside = true);
                if inside {
                    return 0.0;
                }
                let mut best = (4.0 * leash) * (4.0 * leash);
                g.for_each_neighbor(x, c, 4.0 * leash, |_, _, d2| best = best.min(d2));
                (best.sqrt() - leash).max(0.0)
            })
        };
        use rayon::prelude::*;
        let moved: Vec<(usize, Vec<[f32; D]>, usize)> = (0..x.len())
            .into_par_iter()
            .filter_map(|j| {
                let jp = *h.index.get(&ids[j])?;
                let m = motion[jp]?;
                let (s, e) = (start[j], start[j + 1]);
                let (sp, ep) = (h.start[jp], h.start[jp + 1]);
                if e - s != ep - sp {
                    return None;
                }
                let mut held = 0;
                let out = (0..e - s)
                    .map(|b| {
                        // where the liquid carried the point, and how far the answer is
                        let c: [f32; D] = {
                            let adv = m.carry(h.off[sp + b]);
                            std::array::from_fn(|a| x[j][a] + adv[a])
                        };
                        let dv: [f32; D] = std::array::from_fn(|a| pos[s + b][a] - c[a]);
                        let n = dv.iter().map(|v| v * v).sum::<f32>().sqrt();
                        // `rate` of the excess beyond tau (of all of it once the point has
                        // left the liquid), never more than `step`
                        // a point out of the liquid: without the dead zone, and at once back
                        // to the leash's distance at least (it drifted there a little each
                        // frame, faster than the step could bring it back)
                        let g = gap(c);
                        let (zone, step) = if g == 0.0 {
                            (tau, self.step)
                        } else {
                            (0.0, self.step.max(g))
                        };
                        let pull = if n > zone {
                            (self.rate * (1.0 - zone / n)).min(step / n)
                        } else {
                            0.0
                        };
                        held += usize::from(pull == 0.0);
                        std::array::from_fn(|a| c[a] + pull * dv[a])
                    })
                    .collect();
                Some((s, out, held))
            })
            .collect();
        let mut held = 0;
        for (s, out, k) in moved {
            pos[s..s + out.len()].copy_from_slice(&out);
            held += k;
        }
        held
    }

    /// Keeps this frame's final outputs (after confinement and relaxation) for the next.
    pub fn remember(&mut self, x: &[[f32; D]], ids: &[i64], start: &[usize], pos: &[[f32; D]]) {
        if self.tau <= 0.0 {
            return;
        }
        let mut off = Vec::with_capacity(pos.len());
        for j in 0..x.len() {
            for p in &pos[start[j]..start[j + 1]] {
                off.push(std::array::from_fn(|a| p[a] - x[j][a]));
            }
        }
        self.prev = Some(Held {
            x: x.to_vec(),
            index: ids.iter().enumerate().map(|(i, &id)| (id, i)).collect(),
            start: start.to_vec(),
            off,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_fall_smoothly_to_zero_at_the_rim_and_at_birth_and_death() {
        assert_eq!(spatial_weight(0.0), 1.0);
        assert!((spatial_weight(0.5) - 0.5625).abs() < 1e-6);
        assert_eq!(spatial_weight(1.0), 0.0);
        assert_eq!(spatial_weight(1.5), 0.0);
        // slope zero at the rim: the weight just inside is second order in the distance
        assert!(spatial_weight(0.99) < 4.1e-4);
        assert_eq!(temporal_weight(0, 0, 0), 1.0);
        let w: Vec<f32> = (0..=4).map(|a| temporal_weight(a, 9, 3)).collect();
        assert!(w.windows(2).all(|p| p[0] < p[1] || p[1] == 1.0), "{w:?}");
        assert_eq!(w[0], FADE_FLOOR, "born this frame");
        // equal factors per frame: 10× each at fade 3
        assert!((w[1] / w[0] - 10.0).abs() < 1e-3 && (w[2] / w[1] - 10.0).abs() < 1e-3);
        assert_eq!(w[3], 1.0);
        assert_eq!(temporal_weight(9, 0, 3), w[0], "death mirrors birth");
    }

    #[test]
    fn lifetimes_count_presence_around_a_frame_and_treat_the_ends_as_present() {
        // patch 7 lives in frames 2..=4 of 0..=6; patch 1 in every frame
        let ids: Vec<Vec<i64>> = (0..7)
            .map(|k| {
                if (2..=4).contains(&k) {
                    vec![1, 7]
                } else {
                    vec![1]
                }
            })
            .collect();
        let l = Lifetimes::new(ids);
        assert_eq!(l.around(2, 7, 3), (0, 2));
        assert_eq!(l.around(3, 7, 3), (1, 1));
        assert_eq!(l.around(4, 7, 3), (2, 0));
        assert_eq!(
            l.around(0, 1, 3),
            (3, 3),
            "before frame 0 counts as present"
        );
        assert_eq!(l.around(6, 1, 2), (2, 2));
    }

    /// A disc turning rigidly: the first frame's outputs are carried along (turned with it)
    /// while the network's answer stays within tau; an answer moved by more is followed by
    /// `rate` of the excess per frame.
    #[test]
    fn steady_outputs_follow_the_liquid_and_the_network_beyond_tau() {
        let pts: Vec<[f32; 2]> = (0..100)
            .map(|i| [(i % 10) as f32 - 4.5, (i / 10) as f32 - 4.5])
            .collect();
        let ids: Vec<i64> = (0..100).collect();
        let start: Vec<usize> = (0..=100).collect();
        let turn = |p: [f32; 2], a: f32| {
            [
                p[0] * a.cos() - p[1] * a.sin(),
                p[0] * a.sin() + p[1] * a.cos(),
            ]
        };
        let mut st = Steady::<2>::new(0.1, 0.5, f32::INFINITY, 0.0, 2.2);
        let x0 = pts.clone();
        let y0: Vec<[f32; 2]> = x0.iter().map(|p| [p[0] + 0.3, p[1]]).collect();
        st.remember(&x0, &ids, &start, &y0);
        // frame 1: turned by 0.1 rad; the network answers the unturned offset (0.3, 0):
        // 0.03 from the carried one, inside tau: the carried (turned) offset is kept
        let x1: Vec<[f32; 2]> = pts.iter().map(|&p| turn(p, 0.1)).collect();
        let mut y1: Vec<[f32; 2]> = x1.iter().map(|p| [p[0] + 0.3, p[1]]).collect();
        assert_eq!(st.apply(&x1, &ids, &start, &mut y1), 100, "all within tau");
        let want = turn([0.3, 0.0], 0.1);
        for (y, x) in y1.iter().zip(&x1).skip(44).take(3) {
            assert!((y[0] - x[0] - want[0]).abs() < 1e-3 && (y[1] - x[1] - want[1]).abs() < 1e-3);
        }
        st.remember(&x1, &ids, &start, &y1);
        // frame 2: no motion; the network now answers 0.5 away along y: followed by half of the
        // excess over tau, 0.2
        let mut y2: Vec<[f32; 2]> = y1.iter().map(|p| [p[0], p[1] + 0.5]).collect();
        st.apply(&x1, &ids, &start, &mut y2);
        assert!(
            (y2[50][1] - (y1[50][1] + 0.2)).abs() < 1e-3,
            "{:?} {:?}",
            y2[50],
            y1[50]
        );
        // a step limit of 0.05: the same answer is followed by 0.05 per frame, along it
        let mut lim = Steady::<2>::new(0.1, 0.5, 0.05, 0.0, 2.2);
        lim.remember(&x1, &ids, &start, &y1);
        let mut y4: Vec<[f32; 2]> = y1.iter().map(|p| [p[0], p[1] + 0.5]).collect();
        lim.apply(&x1, &ids, &start, &mut y4);
        assert!(
            (y4[50][1] - (y1[50][1] + 0.05)).abs() < 1e-4 && (y4[50][0] - y1[50][0]).abs() < 1e-4,
            "{:?} {:?}",
            y4[50],
            y1[50]
        );
        // tau 0: the network's answer as it is
        let mut off = Steady::<2>::new(0.0, 0.5, f32::INFINITY, 0.0, 2.2);
        off.remember(&x1, &ids, &start, &y1);
        let mut y3 = y2.clone();
        assert_eq!(off.apply(&x1, &ids, &start, &mut y3), 0);
        assert_eq!(y3, y2);
    }

    /// A point the liquid carried out of the liquid (farther than the leash from every input
    /// point) follows its answer without the dead zone; one inside stays within it.
    #[test]
    fn a_carried_point_that_left_the_liquid_is_pulled_back_without_the_dead_zone() {
        let x: Vec<[f32; 2]> = (0..25).map(|i| [(i % 5) as f32, (i / 5) as f32]).collect();
        let ids: Vec<i64> = (0..25).collect();
        let start: Vec<usize> = (0..=25).collect();
        // point 0's output 3 from its source, outside the lattice; the others 0.3 inside
        let y0: Vec<[f32; 2]> = x
            .iter()
            .enumerate()
            .map(|(j, p)| {
                if j == 0 {
                    [p[0] - 3.0, p[1]]
                } else {
                    [p[0] + 0.3, p[1]]
                }
            })
            .collect();
        let mut st = Steady::<2>::new(10.0, 0.5, f32::INFINITY, 1.25, 2.2);
        st.remember(&x, &ids, &start, &y0);
        // no motion; every answer 1 toward +x: inside the dead zone of 10 for all
        let mut y1: Vec<[f32; 2]> = y0.iter().map(|p| [p[0] + 1.0, p[1]]).collect();
        assert_eq!(
            st.apply(&x, &ids, &start, &mut y1),
            24,
            "all but the stray held"
        );
        assert!((y1[0][0] - (y0[0][0] + 0.5)).abs() < 1e-5, "{:?}", y1[0]);
        assert!((y1[7][0] - y0[7][0]).abs() < 1e-6, "{:?}", y1[7]);
        // without the leash the stray is held too
        let mut free = Steady::<2>::new(10.0, 0.5, f32::INFINITY, 0.0, 2.2);
        free.remember(&x, &ids, &start, &y0);
        let mut y2: Vec<[f32; 2]> = y0.iter().map(|p| [p[0] + 1.0, p[1]]).collect();
        assert_eq!(free.apply(&x, &ids, &start, &mut y2), 25);
        // a step of 0.2: the stray, 1.75 beyond the leash, may move that far at once (the rate
        // takes it half way, 0.5); a point in the liquid glides 0.2
        let mut slow = Steady::<2>::new(0.5, 0.5, 0.2, 1.25, 2.2);
        slow.remember(&x, &ids, &start, &y0);
        let mut y4: Vec<[f32; 2]> = y0.iter().map(|p| [p[0] + 1.0, p[1]]).collect();
        slow.apply(&x, &ids, &start, &mut y4);
        assert!((y4[0][0] - (y0[0][0] + 0.5)).abs() < 1e-5, "{:?}", y4[0]);
        assert!((y4[7][0] - (y0[7][0] + 0.2)).abs() < 1e-5, "{:?}", y4[7]);
    }

    #[test]
    fn a_blend_is_the_weighted_mean_per_branch_and_names_the_heaviest_patch() {
        let mut b = Blend::<2>::new(2, 2);
        b.add(0, 1.0, 10, &[[0.0, 0.0], [1.0, 0.0]]);
        b.add(0, 3.0, 11, &[[4.0, 0.0], [1.0, 4.0]]);
        b.add(0, 0.0, 12, &[[99.0, 99.0], [99.0, 99.0]]);
        assert!(b.covered(0) && !b.covered(1));
        let (ys, pid) = b.outputs(0);
        let ys: Vec<[f32; 2]> = ys.collect();
        assert_eq!(ys, vec![[3.0, 0.0], [1.0, 3.0]]);
        assert_eq!(pid, 11);
    }
}
