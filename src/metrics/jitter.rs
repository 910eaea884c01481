//! Jitter and patch hand-overs of an upsampled sequence (issue 41): how much each output point
//! moves between frames relative to the input point it came from, and whether the moves that
//! jump come where the decomposition hands points from one patch to another.
//!
//! An output point is identified over time by its source particle's id (the input sequence's
//! `id`, or its index) and its branch (`branch`, 0..r). For frames t − 1 and t, its jitter is
//!
//!   J = |(y_t − y_{t−1}) − (d_j + G_j (y_{t−1} − x_{j,t−1}))| / h,
//!
//! y the output point, x_j its source input point, d_j + G_j (·) the local affine motion of the
//! source's neighbourhood ([`crate::points::motion`]: the input particles within 2.2 input
//! spacings), h the output spacing: zero for outputs carried along with the liquid as a pattern
//! fixed in the material would be (moved, turned and stretched with it). A jump is J > 0.5; an
//! owner change is a point whose `patch` (the patch that contributed most; −1 passed through)
//! differs between the two frames.

use crate::points::motion::local_motion;
use serde::Serialize;
use std::collections::HashMap;

/// One frame of an upsampled sequence with its identities.
#[derive(Debug, Clone)]
pub struct UpFrame<const D: usize> {
    pub pos: Vec<[f32; D]>,
    /// Index into the input frame of each output point.
    pub source: Vec<i64>,
    pub branch: Vec<i64>,
    pub patch: Vec<i64>,
}

/// One input frame: positions and particle ids.
#[derive(Debug, Clone)]
pub struct LoFrame<const D: usize> {
    pub pos: Vec<[f32; D]>,
    pub ids: Vec<i64>,
}

/// The jitter statistics of one frame (against the one before) or of all frames pooled.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct JitterRow {
    /// The later frame of the pair (the pooled row: the number of frame pairs).
    pub frame: usize,
    /// Output points present in both frames (matched by source id and branch).
    pub points: usize,
    /// Jitter J in output spacings: median, 95th and 99th percentile, mean.
    pub median: f64,
    pub p95: f64,
    pub p99: f64,
    pub mean: f64,
    /// Fraction of points with J > 0.5 (a jump).
    pub jump_fraction: f64,
    /// Fraction of points whose owning patch changed.
    pub owner_changed_fraction: f64,
    /// The jump fraction among points whose owner stayed and among those whose owner changed.
    pub jump_owner_same: f64,
    pub jump_owner_changed: f64,
}

/// A jump: more than half an output spacing against the source's own motion.
pub const JUMP: f64 = 0.5;

fn percentile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i] as f64
}

/// The statistics of jitter values `j` with owner-changed flags `changed`.
fn row(frame: usize, mut j: Vec<f32>, changed: &[bool]) -> JitterRow {
    let n = j.len();
    let (mut jumps, mut ch, mut jumps_same, mut jumps_ch) = (0usize, 0usize, 0usize, 0usize);
    for (&v, &c) in j.iter().zip(changed) {
        let jump = v as f64 > JUMP;
        jumps += jump as usize;
        ch += c as usize;
        if c {
            jumps_ch += jump as usize;
        } else {
            jumps_same += jump as usize;
        }
    }
    let mean = j.iter().map(|&v| v as f64).sum::<f64>() / n.max(1) as f64;
    j.sort_unstable_by(f32::total_cmp);
    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    JitterRow {
        frame,
        points: n,
        median: percentile(&j, 0.5),
        p95: percentile(&j, 0.95),
        p99: percentile(&j, 0.99),
        mean,
        jump_fraction: frac(jumps, n),
        owner_changed_fraction: frac(ch, n),
        jump_owner_same: frac(jumps_same, n - ch),
        jump_owner_changed: frac(jumps_ch, ch),
    }
}

/// Neighbourhood of the local motion, in input spacings.
pub const MOTION_RADIUS: f32 = 2.2;

/// Per frame pair (t − 1, t) and pooled over all pairs: `up[k]` was made from `lo[k]`, `h` the
/// output spacing, `s` the input spacing. Output points whose source or (source, branch) is
/// missing in either frame are left out (particles that appear or vanish).
pub fn jitter<const D: usize>(
    up: &[UpFrame<D>],
    lo: &[LoFrame<D>],
    h: f64,
    s: f64,
) -> (Vec<JitterRow>, JitterRow) {
    let inv_h = 1.0 / h;
    let mut rows = Vec::new();
    let (mut all, mut all_changed) = (Vec::new(), Vec::new());
    let key = |u: &UpFrame<D>, l: &LoFrame<D>, i: usize| -> Option<(i64, i64)> {
        let s = usize::try_from(u.source[i]).ok()?;
        Some((*l.ids.get(s)?, u.branch[i]))
    };
    for t in 1..up.len().min(lo.len()) {
        let (u0, u1, l0, l1) = (&up[t - 1], &up[t], &lo[t - 1], &lo[t]);
        let index1: HashMap<i64, usize> =
            l1.ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let next: Vec<Option<usize>> = l0.ids.iter().map(|id| index1.get(id).copied()).collect();
        let motion = local_motion(&l0.pos, &l1.pos, &next, MOTION_RADIUS * s as f32);
        let mut before: HashMap<(i64, i64), usize> = HashMap::with_capacity(u0.pos.len());
        for i in 0..u0.pos.len() {
            if let Some(k) = key(u0, l0, i) {
                before.insert(k, i);
            }
        }
        let (mut j, mut changed) = (Vec::new(), Vec::new());
        for i in 0..u1.pos.len() {
            let Some(i0) = key(u1, l1, i).and_then(|k| before.get(&k).copied()) else {
                continue;
            };
            let s0 = u0.source[i0] as usize;
            let Some(m) = motion[s0] else { continue };
            // where the liquid around the source carries the point
            let o: [f32; D] = std::array::from_fn(|a| u0.pos[i0][a] - l0.pos[s0][a]);
            let carried = m.carry(o);
            let mut d2 = 0.0f64;
            for a in 0..D {
                let dy = u1.pos[i][a] as f64 - u0.pos[i0][a] as f64;
                let dx = (m.d[a] + carried[a] - o[a]) as f64;
                d2 += (dy - dx) * (dy - dx);
            }
            j.push((d2.sqrt() * inv_h) as f32);
            changed.push(u1.patch[i] != u0.patch[i0]);
        }
        all.extend_from_slice(&j);
        all_changed.extend_from_slice(&changed);
        rows.push(row(t, j, &changed));
    }
    let pairs = rows.len();
    (rows, row(pairs, all, &all_changed))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2D input of `n` points moving by `v` per frame, and its upsampling by r = 2 with
    /// offsets ±(0.1, 0) in patch `patch(t, j)`.
    fn sequence(
        n: usize,
        frames: usize,
        v: [f32; 2],
        patch: impl Fn(usize, usize) -> i64,
    ) -> (Vec<UpFrame<2>>, Vec<LoFrame<2>>) {
        let mut up = Vec::new();
        let mut lo = Vec::new();
        for t in 0..frames {
            let x: Vec<[f32; 2]> = (0..n)
                .map(|j| [j as f32 + v[0] * t as f32, v[1] * t as f32])
                .collect();
            // the input's order is reversed every other frame: identity is by id, not index
            let order: Vec<usize> = if t % 2 == 0 {
                (0..n).collect()
            } else {
                (0..n).rev().collect()
            };
            let l = LoFrame {
                pos: order.iter().map(|&j| x[j]).collect(),
                ids: order.iter().map(|&j| 100 + j as i64).collect(),
            };
            let mut u = UpFrame {
                pos: vec![],
                source: vec![],
                branch: vec![],
                patch: vec![],
            };
            for (s, &j) in order.iter().enumerate() {
                for b in 0..2 {
                    let off = if b == 0 { 0.1 } else { -0.1 };
                    u.pos.push([x[j][0] + off, x[j][1]]);
                    u.source.push(s as i64);
                    u.branch.push(b);
                    u.patch.push(patch(t, j));
                }
            }
            lo.push(l);
            up.push(u);
        }
        (up, lo)
    }

    #[test]
    fn a_rigid_translation_has_zero_jitter() {
        let (up, lo) = sequence(20, 5, [0.7, -0.3], |_, j| (j / 5) as i64);
        let (rows, all) = jitter(&up, &lo, 0.1, 1.0);
        assert_eq!(rows.len(), 4);
        assert_eq!(all.points, 4 * 40);
        assert!(all.p99 < 1e-5 && all.jump_fraction == 0.0, "{all:?}");
        assert_eq!(all.owner_changed_fraction, 0.0);
    }

    #[test]
    fn a_swapped_patch_counts_exactly_its_points_and_injected_jitter_is_measured() {
        // points 0..5 change owner at frame 2 and their outputs jump by 0.3 (3 spacings)
        let (mut up, lo) = sequence(
            20,
            4,
            [0.0, 0.0],
            |t, j| if j < 5 && t >= 2 { 9 } else { 0 },
        );
        for t in 2..4 {
            // from frame 2 on (and staying there)
            for (i, s) in up[t].source.clone().iter().enumerate() {
                if lo[t].ids[*s as usize] - 100 < 5 {
                    up[t].pos[i][1] += 0.3;
                }
            }
        }
        let (rows, all) = jitter(&up, &lo, 0.1, 1.0);
        let r2 = &rows[1];
        assert_eq!(r2.frame, 2);
        assert_eq!(r2.owner_changed_fraction, 10.0 / 40.0);
        assert_eq!(r2.jump_fraction, 10.0 / 40.0);
        assert_eq!((r2.jump_owner_changed, r2.jump_owner_same), (1.0, 0.0));
        assert!((r2.p99 - 3.0).abs() < 1e-4, "{r2:?}");
        assert_eq!(rows[0].jump_fraction, 0.0);
        assert_eq!(rows[2].jump_fraction, 0.0);
        assert_eq!(all.jump_fraction, 10.0 / 120.0);
        // white jitter of 0.02 (0.2 spacings) on every output: a median near 0.2·sqrt(2)·0.8
        let (mut up, lo) = sequence(200, 3, [0.1, 0.0], |_, _| 0);
        let mut s = 1u64;
        for u in &mut up {
            for p in &mut u.pos {
                for a in 0..2 {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    p[a] += 0.02 * ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0);
                }
            }
        }
        let (_, all) = jitter(&up, &lo, 0.1, 1.0);
        assert!(all.median > 0.1 && all.median < 0.3, "{all:?}");
    }

    /// A disc of input points turning about its centre: outputs turning with it (a pattern
    /// fixed in the material) have zero jitter; outputs that keep their offsets (translated
    /// with the source, not turned) have the turn's displacement, |ω| |o| per frame.
    #[test]
    fn outputs_turning_with_the_liquid_have_zero_jitter_and_unturned_ones_do_not() {
        let pts: Vec<[f32; 2]> = (0..400)
            .map(|i| [(i % 20) as f32 - 9.5, (i / 20) as f32 - 9.5])
            .collect();
        let (w, off) = (0.05f32, [0.3f32, 0.0]);
        let turn = |p: [f32; 2], a: f32| {
            [
                p[0] * a.cos() - p[1] * a.sin(),
                p[0] * a.sin() + p[1] * a.cos(),
            ]
        };
        let make = |follow: bool| {
            let mut up = Vec::new();
            let mut lo = Vec::new();
            for t in 0..3 {
                let a = w * t as f32;
                let x: Vec<[f32; 2]> = pts.iter().map(|&p| turn(p, a)).collect();
                let o = if follow { turn(off, a) } else { off };
                up.push(UpFrame {
                    pos: x.iter().map(|p| [p[0] + o[0], p[1] + o[1]]).collect(),
                    source: (0..400).collect(),
                    branch: vec![0; 400],
                    patch: vec![0; 400],
                });
                lo.push(LoFrame {
                    pos: x,
                    ids: (0..400).collect(),
                });
            }
            jitter(&up, &lo, 0.1, 1.0).1
        };
        let follow = make(true);
        assert!(follow.p99 < 1e-3, "{follow:?}");
        let rigid = make(false);
        let want = (w * 0.3 / 0.1) as f64; // |ω × o| / h
        assert!(
            (rigid.median - want).abs() < 0.02 * want,
            "{rigid:?} vs {want}"
        );
    }
}
