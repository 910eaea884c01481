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
