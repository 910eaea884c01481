//! A procedural animated closed surface for paper B's Table 2 (the paper used an animated human
//! mesh, whose data is not public): a few star-shaped blobs, each a sphere whose radius along a
//! body direction d is modulated by low-order Legendre shape modes,
//!
//!   r(d, t) = R · (1 + Σ_k A_k sin(ω_k t + φ_k) P_{n_k}(d · e_k)),   n_k ∈ {1, 2, 3},
//!
//! spinning about the vertical axis and moving on a circle with a vertical bob. Σ |A_k| < 1 keeps
//! r positive, so every blob is a smooth closed surface at every time; the scene is refused when
//! two blobs could touch. A sample is a body direction d: its position at time t is
//! c(t) + Rot(spin·t) · r(d, t) d, so a pattern drawn once (Poisson-disk on the surface at t = 0,
//! as the paper resampled its mesh once) is carried along with the animation, index-aligned over
//! time — the dense ground truth of `eval-metrics surface` — and a sparser pattern drawn the same
//! way is the low-resolution input.

use crate::spatial::poisson_disk_subset;
use serde::{Deserialize, Serialize};

/// One shape mode A sin(ω t + φ) P_n(d · e) of a blob (body frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    /// Legendre order n: 1 (a sloshing shift), 2 (stretching), 3.
    pub order: u32,
    /// Unit axis e in the body frame.
    pub axis: [f64; 3],
    /// Relative amplitude A.
    pub amplitude: f64,
    /// Angular frequency ω (rad/s).
    pub omega: f64,
    /// Phase φ (rad).
    pub phase: f64,
}

/// One blob: radius, shape modes, spin and path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Centre of its circular path (world units).
    pub center: [f64; 3],
    /// Base radius R.
    pub radius: f64,
    /// Radius of its horizontal (x-z) circle.
    pub orbit: f64,
    /// Angular speed on that circle (rad/s) and the start angle (rad).
    pub orbit_omega: f64,
    pub orbit_phase: f64,
    /// Vertical bob: amplitude and angular frequency.
    pub bob: f64,
    pub bob_omega: f64,
    /// Spin about the vertical (y) axis, rad/s.
    pub spin: f64,
    pub modes: Vec<Mode>,
}

/// The animated scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Blobs {
    pub blobs: Vec<Blob>,
    /// The box holding the animation (with margin): the sequences' domain.
    pub domain_min: [f64; 3],
    pub domain_max: [f64; 3],
}

fn legendre(n: u32, x: f64) -> f64 {
    match n {
        1 => x,
        2 => 0.5 * (3.0 * x * x - 1.0),
        _ => 0.5 * (5.0 * x * x * x - 3.0 * x),
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalized(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

impl Blob {
    /// r(d, t) for a unit body direction d.
    pub fn shape_radius(&self, d: [f64; 3], t: f64) -> f64 {
        let s: f64 = self
            .modes
            .iter()
            .map(|m| {
                m.amplitude
                    * (m.omega * t + m.phase).sin()
                    * legendre(m.order, dot(d, normalized(m.axis)))
            })
            .sum();
        self.radius * (1.0 + s)
    }

    /// The largest r can be: R (1 + Σ |A_k|).
    pub fn max_radius(&self) -> f64 {
        self.radius * (1.0 + self.modes.iter().map(|m| m.amplitude.abs()).sum::<f64>())
    }

    /// The path's point at time t.
    pub fn center_at(&self, t: f64) -> [f64; 3] {
        let a = self.orbit_omega * t + self.orbit_phase;
        [
            self.center[0] + self.orbit * a.cos(),
            self.center[1] + self.bob * (self.bob_omega * t).sin(),
            self.center[2] + self.orbit * a.sin(),
        ]
    }

    /// The world position of the sample with body direction d at time t.
    pub fn position(&self, d: [f64; 3], t: f64) -> [f64; 3] {
        let r = self.shape_radius(d, t);
        let (s, c) = (self.spin * t).sin_cos();
        let q = [c * d[0] + s * d[2], d[1], -s * d[0] + c * d[2]];
        let o = self.center_at(t);
        [o[0] + r * q[0], o[1] + r * q[1], o[2] + r * q[2]]
    }

    /// Where a world point lies relative to the surface at time t: |x − c| / r(d, t) − 1 with d
    /// the body direction of x (0 on the surface, negative inside).
    pub fn level(&self, x: [f64; 3], t: f64) -> f64 {
        let o = self.center_at(t);
        let w = [x[0] - o[0], x[1] - o[1], x[2] - o[2]];
        let len = dot(w, w).sqrt();
        if len == 0.0 {
            return -1.0;
        }
        let (s, c) = (self.spin * t).sin_cos();
        // the inverse rotation
        let d = [
            (c * w[0] - s * w[2]) / len,
            w[1] / len,
            (s * w[0] + c * w[2]) / len,
        ];
        len / self.shape_radius(d, t) - 1.0
    }
}

/// A sample pattern: for each point, its blob and body direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    pub blob: Vec<usize>,
    pub dir: Vec<[f64; 3]>,
}

impl Blobs {
    /// The default scene: three blobs side by side in x, each with its own path, spin and three
    /// shape modes (stretching at 2.1–3.4 rad/s, sloshing, a third-order wobble), so that over
    /// 2 s every part of every surface moves and deforms.
    pub fn table2() -> Self {
        let mode = |order, axis, amplitude, omega, phase| Mode {
            order,
            axis,
            amplitude,
            omega,
            phase,
        };
        let blob = |x: f64, orbit_phase: f64, spin: f64, modes: Vec<Mode>| Blob {
            center: [x, 0.35, 0.3],
            radius: 0.14,
            orbit: 0.06,
            orbit_omega: 3.0,
            orbit_phase,
            bob: 0.04,
            bob_omega: 2.5,
            spin,
            modes,
        };
        Blobs {
            blobs: vec![
                blob(
                    0.3,
                    0.0,
                    0.8,
                    vec![
                        mode(2, [0.0, 1.0, 0.0], 0.18, 2.1, 0.0),
                        mode(1, [1.0, 0.0, 0.0], 0.08, 3.7, 1.0),
                        mode(3, [0.0, 0.6, 0.8], 0.07, 5.3, 2.0),
                    ],
                ),
                blob(
                    0.9,
                    2.0,
                    -1.1,
                    vec![
                        mode(2, [1.0, 0.0, 0.0], 0.16, 2.9, 0.5),
                        mode(2, [0.0, 0.0, 1.0], 0.1, 4.1, 1.5),
                        mode(3, [0.0, 1.0, 0.0], 0.07, 4.6, 0.2),
                    ],
                ),
                blob(
                    1.5,
                    4.0,
                    0.5,
                    vec![
                        mode(2, [0.6, 0.8, 0.0], 0.2, 3.4, 2.5),
                        mode(1, [0.0, 1.0, 0.0], 0.07, 2.3, 0.0),
                        mode(3, [0.0, 0.0, 1.0], 0.06, 6.0, 1.2),
                    ],
                ),
            ],
            domain_min: [0.0, 0.0, 0.0],
            domain_max: [1.8, 0.7, 0.6],
        }
    }

    /// Refuses what would not be a set of disjoint closed surfaces inside the domain: no blobs,
    /// non-finite numbers, a radius or mode sum that lets r reach 0, an order outside 1..=3, a
    /// zero axis, two blobs that could touch (their paths' centres closer than orbits, bobs and
    /// largest radii allow), or a blob that could leave the domain.
    pub fn validate(&self) -> Result<(), String> {
        if self.blobs.is_empty() {
            return Err("the scene has no blobs".into());
        }
        for (i, b) in self.blobs.iter().enumerate() {
            let nums = b
                .center
                .iter()
                .chain([
                    &b.radius,
                    &b.orbit,
                    &b.orbit_omega,
                    &b.orbit_phase,
                    &b.bob,
                    &b.bob_omega,
                    &b.spin,
                ])
                .copied()
                .chain(b.modes.iter().flat_map(|m| {
                    m.axis
                        .iter()
                        .copied()
                        .chain([m.amplitude, m.omega, m.phase])
                }));
            if nums.clone().any(|x| !x.is_finite()) {
                return Err(format!("blob {i} has a non-finite number"));
            }
            if b.radius <= 0.0 {
                return Err(format!("blob {i}: radius {} must be positive", b.radius));
            }
            let sum: f64 = b.modes.iter().map(|m| m.amplitude.abs()).sum();
            if sum >= 0.9 {
                return Err(format!(
                    "blob {i}: the modes' amplitudes sum to {sum}; below 0.9 keeps the surface \
                     star-shaped around its centre"
                ));
            }
            for m in &b.modes {
                if !(1..=3).contains(&m.order) {
                    return Err(format!("blob {i}: mode order {} is not 1, 2 or 3", m.order));
                }
                if dot(m.axis, m.axis) == 0.0 {
                    return Err(format!("blob {i}: a mode's axis is zero"));
                }
            }
            let reach = b.max_radius() + b.orbit.abs();
            for a in 0..3 {
                let bob = if a == 1 { b.bob.abs() } else { 0.0 };
                let orbit = if a == 1 { 0.0 } else { b.orbit.abs() };
                let ext = b.max_radius() + bob + orbit;
                if b.center[a] - ext <= self.domain_min[a]
                    || b.center[a] + ext >= self.domain_max[a]
                {
                    return Err(format!(
                        "blob {i} can leave the domain along axis {a} (reaches {} to {})",
                        b.center[a] - ext,
                        b.center[a] + ext
                    ));
                }
            }
            for (j, c) in self.blobs.iter().enumerate().skip(i + 1) {
                let w = [
                    b.center[0] - c.center[0],
                    b.center[1] - c.center[1],
                    b.center[2] - c.center[2],
                ];
                let apart = dot(w, w).sqrt();
                let need = reach + b.bob.abs() + c.max_radius() + c.orbit.abs() + c.bob.abs();
                if apart <= need {
                    return Err(format!(
                        "blobs {i} and {j} can touch: their paths' centres are {apart} apart, \
                         their reaches sum to {need}"
                    ));
                }
            }
        }
        Ok(())
    }

    /// An even sample pattern about `spacing` apart on the surface at t = 0: per blob, candidate
    /// directions on a Fibonacci sphere dense enough for about 40 candidates per disk of
    /// `spacing` at the blob's stretched extreme, mapped onto the surface and thinned by
    /// seeded Poisson-disk dart throwing (no two samples closer than `spacing`, every candidate
    /// within `spacing` of a sample). The surface's area element varies, the candidates' does
    /// not matter: a maximal disk set covers it evenly.
    pub fn pattern(&self, spacing: f64, seed: u64) -> Pattern {
        let mut out = Pattern {
            blob: Vec::new(),
            dir: Vec::new(),
        };
        for (bi, b) in self.blobs.iter().enumerate() {
            let n = Self::candidates_of(b, spacing) as usize;
            let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
            let dirs: Vec<[f64; 3]> = (0..n)
                .map(|k| {
                    let y = 1.0 - (2.0 * k as f64 + 1.0) / n as f64;
                    let s = (1.0 - y * y).max(0.0).sqrt();
                    let a = golden * k as f64;
                    [s * a.cos(), y, s * a.sin()]
                })
                .collect();
            let pts: Vec<[f32; 3]> = dirs
                .iter()
                .map(|&d| {
                    let p = b.position(d, 0.0);
                    [p[0] as f32, p[1] as f32, p[2] as f32]
                })
                .collect();
            for i in poisson_disk_subset(&pts, spacing as f32, seed.wrapping_add(bi as u64)) {
                out.blob.push(bi);
                out.dir.push(dirs[i]);
            }
        }
        out
    }

    fn candidates_of(b: &Blob, spacing: f64) -> f64 {
        let rmax = b.max_radius();
        let area = 4.0 * std::f64::consts::PI * rmax * rmax;
        (40.0 * area / (spacing * spacing)).ceil().max(64.0)
    }

    /// How many candidate directions [`Blobs::pattern`] draws at this spacing (for a memory
    /// check before drawing them).
    pub fn candidates(&self, spacing: f64) -> f64 {
        self.blobs
            .iter()
            .map(|b| Self::candidates_of(b, spacing))
            .sum()
    }

    /// The pattern's positions and velocities at time t; the velocity is the time derivative
    /// of the motion (a central difference of ±1e-5 s in double precision).
    pub fn frame(&self, pat: &Pattern, t: f64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let h = 1e-5;
        pat.blob
            .iter()
            .zip(&pat.dir)
            .map(|(&bi, &d)| {
                let b = &self.blobs[bi];
                let p = b.position(d, t);
                let (a, c) = (b.position(d, t + h), b.position(d, t - h));
                (
                    [p[0] as f32, p[1] as f32, p[2] as f32],
                    std::array::from_fn(|k| ((a[k] - c[k]) / (2.0 * h)) as f32),
                )
            })
            .unzip()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> Blobs {
        let mut s = Blobs::table2();
        s.blobs.truncate(2);
        s
    }

    #[test]
    fn the_default_scene_is_valid_and_overlaps_are_refused() {
        Blobs::table2().validate().unwrap();
        let mut s = Blobs::table2();
        s.blobs[1].center[0] = 0.5;
        assert!(s.validate().unwrap_err().contains("can touch"));
        let mut s = Blobs::table2();
        s.blobs[0].modes[0].amplitude = 0.8;
        assert!(s.validate().unwrap_err().contains("star-shaped"));
        let mut s = Blobs::table2();
        s.domain_max[1] = 0.5;
        assert!(s.validate().unwrap_err().contains("leave the domain"));
        let mut s = Blobs::table2();
        s.blobs[2].spin = f64::NAN;
        assert!(s.validate().unwrap_err().contains("non-finite"));
    }

    #[test]
    fn samples_stay_on_the_moving_surface_and_inside_the_domain() {
        let s = small();
        let pat = s.pattern(0.03, 1);
        assert!(pat.dir.len() > 200);
        for t in [0.0, 0.37, 1.0, 1.98] {
            let (pos, _) = s.frame(&pat, t);
            for (k, p) in pos.iter().enumerate() {
                let x = [p[0] as f64, p[1] as f64, p[2] as f64];
                let b = &s.blobs[pat.blob[k]];
                assert!(
                    b.level(x, t).abs() < 1e-6,
                    "t {t} sample {k}: {}",
                    b.level(x, t)
                );
                // outside every other blob
                for (j, o) in s.blobs.iter().enumerate() {
                    if j != pat.blob[k] {
                        assert!(o.level(x, t) > 0.0);
                    }
                }
                for a in 0..3 {
                    assert!(x[a] > s.domain_min[a] && x[a] < s.domain_max[a]);
                }
            }
        }
    }

    #[test]
    fn the_pattern_is_an_even_disk_set_at_time_zero() {
        let s = small();
        let h = 0.04;
        let pat = s.pattern(h, 3);
        let (pos, _) = s.frame(&pat, 0.0);
        let d2 = |a: &[f32; 3], b: &[f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
        // no two closer than the spacing (brute force)
        for i in 0..pos.len() {
            for j in 0..i {
                assert!(d2(&pos[i], &pos[j]) >= (h * h) as f32 * 0.9999);
            }
        }
        // covering: random surface points lie within the spacing of a sample
        let mut rng = crate::spatial::SplitMix64(5);
        for _ in 0..500 {
            let u = rng.next_u64() as f64 / u64::MAX as f64 * 2.0 - 1.0;
            let a = rng.next_u64() as f64 / u64::MAX as f64 * std::f64::consts::TAU;
            let r = (1.0 - u * u).sqrt();
            let bi = rng.below(2);
            let p = s.blobs[bi].position([r * a.cos(), u, r * a.sin()], 0.0);
            let p = [p[0] as f32, p[1] as f32, p[2] as f32];
            let near = pos.iter().map(|q| d2(&p, q)).fold(f32::INFINITY, f32::min);
            assert!(
                near.sqrt() < 1.05 * h as f32,
                "{} from the nearest sample",
                near.sqrt()
            );
        }
        // and the same seed gives the same pattern, another seed another one
        assert_eq!(s.pattern(h, 3), pat);
        assert_ne!(s.pattern(h, 4).dir, pat.dir);
    }

    #[test]
    fn velocities_are_the_derivative_of_the_motion() {
        let s = small();
        let pat = s.pattern(0.05, 2);
        let dt = 1e-3;
        let (a, v) = s.frame(&pat, 0.5);
        let (b, _) = s.frame(&pat, 0.5 + dt);
        let (c, _) = s.frame(&pat, 0.5 - dt);
        let mut worst = 0f64;
        let mut fastest = 0f64;
        for i in 0..a.len() {
            for k in 0..3 {
                let fd = (b[i][k] as f64 - c[i][k] as f64) / (2.0 * dt);
                worst = worst.max((fd - v[i][k] as f64).abs());
                fastest = fastest.max(v[i][k].abs() as f64);
            }
        }
        // f32 positions over 2 ms: about 1e-7 / 2e-3 = 5e-5 of rounding, plus O(dt²) terms
        assert!(
            worst < 2e-3 * fastest.max(1.0),
            "worst {worst}, fastest {fastest}"
        );
        assert!(fastest > 0.1, "the scene moves: {fastest} m/s");
    }
}
