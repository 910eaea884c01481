//! Helpers shared by the unit and integration tests (not part of the tools' API).

/// A small deterministic generator (64-bit LCG) for test data, so tests need no rand crate.
pub struct Lcg(pub u64);

impl Lcg {
    /// The next value, uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Lattice points of spacing `s` (offset by `shift`·s on every axis) inside the ball of radius
/// `r` around `c`, each jittered by ±5% of s with an [`Lcg`] seeded by `seed`.
pub fn lattice_ball<const D: usize>(
    c: [f32; D],
    r: f32,
    s: f32,
    shift: f32,
    seed: u64,
) -> Vec<[f32; D]> {
    let n = (r / s).ceil() as i64 + 1;
    let side = (2 * n + 1) as usize;
    let mut rng = Lcg(seed);
    let mut out = Vec::new();
    for l in 0..side.pow(D as u32) {
        let mut ll = l;
        let x: [f32; D] = std::array::from_fn(|a| {
            let k = (ll % side) as i64 - n;
            ll /= side;
            c[a] + (k as f32 + shift) * s
        });
        let d2: f32 = (0..D).map(|a| (x[a] - c[a]).powi(2)).sum();
        if d2 < r * r {
            out.push(std::array::from_fn(|a| {
                x[a] + 0.1 * s * (rng.next_f32() - 0.5)
            }));
        }
    }
    out
}
