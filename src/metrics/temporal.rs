//! Paper B's mingling measure by point groups, the latent-space temporal frequency (section 4,
//! appendix C) and Table 2 on whole sequences. Table 1's terms on patch batches are the training
//! loss's (`points::upsample::loss::patch_loss`, one convention; `report::table1`).

/// The mingling loss L_M (Eq. 6): the mean over point groups ψ(i) (the points generated from
/// the same input point) of |ψ(i)| / Σ_{g ∈ ψ(i)} |mean(ψ(i)) − ỹ_g|; large when groups collapse
/// into tight clusters (halos).
pub fn mingling<const D: usize>(points: &[[f32; D]], group: &[usize]) -> f64 {
    let ng = group.iter().copied().max().map_or(0, |g| g + 1);
    let mut sum = vec![[0f64; D]; ng];
    let mut count = vec![0usize; ng];
    for (p, &g) in points.iter().zip(group) {
        for k in 0..D {
            sum[g][k] += p[k] as f64;
        }
        count[g] += 1;
    }
    let mut spread = vec![0f64; ng];
    for (p, &g) in points.iter().zip(group) {
        let c: [f64; D] = std::array::from_fn(|k| sum[g][k] / count[g] as f64);
        spread[g] += (0..D)
            .map(|k| (c[k] - p[k] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
    }
    let used: Vec<usize> = (0..ng).filter(|&g| count[g] > 0).collect();
    if used.is_empty() {
        return f64::NAN;
    }
    used.iter()
        .map(|&g| count[g] as f64 / spread[g].max(1e-12))
        .sum::<f64>()
        / used.len() as f64
}

/// Latent-space temporal frequency (paper B, appendix C): `latent[s][t][d]` for S sequences of
/// T steps of a D-dimensional latent code. The mean over sequences, minus its temporal mean,
/// normalised by its maximum magnitude, per latent dimension; the Fourier magnitudes over the
/// T/2 + 1 non-negative frequencies, averaged over dimensions and normalised to sum 1 (f(x));
/// the result is the weighted integral ∫ x·f(x) dx with x the frequency index (cycles per
/// sequence). Higher values mean more high-frequency (flickering) latent content.
pub fn latent_frequency(latent: &[Vec<Vec<f32>>]) -> Option<f64> {
    let f = latent_spectrum(latent)?;
    Some(f.iter().enumerate().map(|(x, f)| x as f64 * f).sum())
}

/// The distribution f(x) behind [`latent_frequency`]: the Fourier magnitudes of the
/// normalised mean latent curves at the T/2 + 1 non-negative frequencies x (cycles per
/// sequence), summed over dimensions and normalised to sum 1 (all zero for a constant code).
pub fn latent_spectrum(latent: &[Vec<Vec<f32>>]) -> Option<Vec<f64>> {
    let s = latent.len();
    let t = latent.first()?.len();
    let d = latent.first()?.first()?.len();
    if t < 2 || d == 0 {
        return None;
    }
    let mut spectrum = vec![0f64; t / 2 + 1];
    for k in 0..d {
        let mean_seq: Vec<f64> = (0..t)
            .map(|i| latent.iter().map(|q| q[i][k] as f64).sum::<f64>() / s as f64)
            .collect();
        let mu = mean_seq.iter().sum::<f64>() / t as f64;
        let centred: Vec<f64> = mean_seq.iter().map(|x| x - mu).collect();
        let peak = centred.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if peak == 0.0 {
            continue;
        }
        for (f, out) in spectrum.iter_mut().enumerate() {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, x) in centred.iter().enumerate() {
                let ang = -2.0 * std::f64::consts::PI * (f * i) as f64 / t as f64;
                re += x / peak * ang.cos();
                im += x / peak * ang.sin();
            }
            *out += (re * re + im * im).sqrt();
        }
    }
    let total: f64 = spectrum.iter().sum();
    if total > 0.0 {
        spectrum.iter_mut().for_each(|f| *f /= total);
    }
    Some(spectrum)
}

/// Paper B's latent-space temporal frequency read literally from appendix C: the latent
/// components averaged over the sequences *and* the dimensions into one series z(t), its mean
/// subtracted, divided by its largest magnitude; f(x) the Fourier magnitudes at the T/2 + 1
/// non-negative frequencies x (cycles per sequence), not normalised; the result Σ x·f(x). (Not
/// a mean frequency: it grows with the spectrum's total magnitude too, which is how the
/// paper's 36.56 can exceed T/2 = 25.) Returns (the frequency, f); `None` for an empty dump or
/// a constant series.
pub fn latent_frequency_paper(latent: &[Vec<Vec<f32>>]) -> Option<(f64, Vec<f64>)> {
    let s = latent.len();
    let t = latent.first()?.len();
    let d = latent.first()?.first()?.len();
    if t < 2 || d == 0 || s == 0 {
        return None;
    }
    let z: Vec<f64> = (0..t)
        .map(|i| {
            latent
                .iter()
                .map(|q| q[i].iter().map(|&v| v as f64).sum::<f64>())
                .sum::<f64>()
                / (s * d) as f64
        })
        .collect();
    let mu = z.iter().sum::<f64>() / t as f64;
    let centred: Vec<f64> = z.iter().map(|x| x - mu).collect();
    let peak = centred.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if peak == 0.0 {
        return None;
    }
    let f: Vec<f64> = (0..t / 2 + 1)
        .map(|x| {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, v) in centred.iter().enumerate() {
                let ang = -2.0 * std::f64::consts::PI * (x * i) as f64 / t as f64;
                re += v / peak * ang.cos();
                im += v / peak * ang.sin();
            }
            (re * re + im * im).sqrt()
        })
        .collect();
    Some((f.iter().enumerate().map(|(x, f)| x as f64 * f).sum(), f))
}

/// A bootstrap interval of `stat` over sequences: `rounds` resamplings of the S sequences with
/// replacement (seeded), the 5th and 95th percentile of the statistic.
pub fn bootstrap_sequences(
    latent: &[Vec<Vec<f32>>],
    rounds: usize,
    seed: u64,
    stat: impl Fn(&[Vec<Vec<f32>>]) -> Option<f64>,
) -> Option<(f64, f64)> {
    let s = latent.len();
    if s == 0 || rounds == 0 {
        return None;
    }
    let mut state = seed | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut v: Vec<f64> = (0..rounds)
        .filter_map(|_| {
            let pick: Vec<Vec<Vec<f32>>> = (0..s)
                .map(|_| latent[(next() % s as u64) as usize].clone())
                .collect();
            stat(&pick)
        })
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Some((q(0.05), q(0.95)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_reading_is_the_unnormalised_first_moment_of_one_averaged_series() {
        // two sequences, two dimensions: the dimensions' sinusoids average into one of 3
        // cycles with amplitude 1 after normalising; its DFT magnitude at x = 3 is T/2
        let t = 64;
        let seq = |phase: f32| -> Vec<Vec<f32>> {
            (0..t)
                .map(|i| {
                    let a = 2.0 * std::f32::consts::PI * 3.0 * i as f32 / t as f32;
                    vec![(a).sin() + 7.0, (a).sin() - 1.0 + phase * 0.0]
                })
                .collect()
        };
        let (freq, f) = latent_frequency_paper(&[seq(0.0), seq(1.0)]).unwrap();
        assert_eq!(f.len(), t / 2 + 1);
        assert!((f[3] - t as f64 / 2.0).abs() < 1e-3, "{}", f[3]);
        assert!((freq - 3.0 * t as f64 / 2.0).abs() < 1e-2, "{freq}");
        // not a mean frequency: twice the cycles doubles it, and a noisier spectrum raises it
        let fast: Vec<Vec<f32>> = (0..t)
            .map(|i| vec![(2.0 * std::f32::consts::PI * 6.0 * i as f32 / t as f32).sin()])
            .collect();
        let (f6, _) = latent_frequency_paper(std::slice::from_ref(&fast)).unwrap();
        assert!((f6 - 6.0 * t as f64 / 2.0).abs() < 1e-2, "{f6}");
        // a constant code has no frequency; the bootstrap of identical sequences is a point
        assert!(latent_frequency_paper(&[vec![vec![1.0]; 8]]).is_none());
        let (lo, hi) = bootstrap_sequences(&[fast.clone(), fast], 50, 3, |l| {
            latent_frequency_paper(l).map(|r| r.0)
        })
        .unwrap();
        assert!((lo - f6).abs() < 1e-9 && (hi - f6).abs() < 1e-9);
    }

    fn moving(n: usize, t: usize, vel: [f32; 2]) -> Vec<Vec<[f32; 2]>> {
        (0..t)
            .map(|k| {
                (0..n)
                    .map(|i| {
                        [
                            i as f32 * 0.3 + vel[0] * k as f32,
                            (i % 4) as f32 * 0.2 + vel[1] * k as f32,
                        ]
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn table1_terms_vanish_for_equal_sequences_and_scale_with_a_velocity_offset() {
        use crate::points::upsample::loss::{patch_loss, LossWeights};
        let w = LossWeights::evaluation();
        let terms = |gen: &[Vec<[f32; 2]>], gt: &[Vec<[f32; 2]>]| {
            let g: [&[[f32; 2]]; 3] = std::array::from_fn(|f| &gen[f + 1][..]);
            let t: [&[[f32; 2]]; 3] = std::array::from_fn(|f| &gt[f + 1][..]);
            patch_loss(g, t, 1, &w, None)
        };
        let gt = moving(12, 5, [0.01, 0.0]);
        let m = terms(&gt, &gt);
        assert_eq!((m.l_ev, m.l_ea), (0.0, 0.0));
        assert!(
            m.l_2a.abs() < 1e-12,
            "constant velocity: no acceleration, {}",
            m.l_2a
        );
        assert!((m.l_2v - 1e-4).abs() < 1e-9, "{}", m.l_2v);
        // generated points drift with an extra constant velocity δ: L_EV = |δ|² per point, L_EA = 0
        for delta in [0.002f32, 0.004] {
            let gen = moving(12, 5, [0.01 + delta, 0.0]);
            let m = terms(&gen, &gt);
            assert!(
                (m.l_ev - (delta as f64).powi(2)).abs() < 1e-9,
                "δ = {delta}: {}",
                m.l_ev
            );
            assert!(m.l_ea.abs() < 1e-9);
        }
    }

    #[test]
    fn mingling_by_hand() {
        // group 0: (0,0), (2,0) → centre (1,0), spread 2 → 2/2 = 1; group 1: (0,1), (0,1.5),
        // (0,2) → centre (0,1.5), spread 1 → 3/1 = 3; mean 2
        let p = [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0], [0.0, 1.5], [0.0, 2.0]];
        assert!((mingling(&p, &[0, 0, 1, 1, 1]) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn latent_frequency_peaks_at_the_sinusoid_and_grows_with_frequency() {
        let seq = |f: f64| -> Vec<Vec<Vec<f32>>> {
            vec![(0..64)
                .map(|i| vec![(2.0 * std::f64::consts::PI * f * i as f64 / 64.0).sin() as f32])
                .collect()]
        };
        let (lo, hi) = (
            latent_frequency(&seq(3.0)).unwrap(),
            latent_frequency(&seq(10.0)).unwrap(),
        );
        assert!(
            (lo - 3.0).abs() < 1e-4 && (hi - 10.0).abs() < 1e-4,
            "{lo} {hi}"
        );
        assert!(hi > lo);
        // the spectrum is a distribution with all its mass at the sinusoid's frequency
        let f = latent_spectrum(&seq(3.0)).unwrap();
        assert_eq!(f.len(), 33);
        assert!((f.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(f[3] > 0.9999, "{f:?}");
    }
}

/// Paper B's Table 2 on whole sequences.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Table2 {
    /// Mean |Δm_i − Δy_i| of the subset mean positions' first differences against the samples'.
    pub velocity_error: f64,
    /// The same for second differences.
    pub acceleration_error: f64,
    /// Variance over samples and frames of the first and second differences of the relative
    /// density: the subset size over the frame's mean subset size (|Ỹ^t| / |Y^t|), so that 1 is
    /// the even density the paper asks for and clouds of different sizes (a low-res input, an
    /// upsampled output) compare on one scale.
    pub density_d1_variance: f64,
    pub density_d2_variance: f64,
    pub frames: usize,
}

/// Table 2: every generated point of frame t is assigned to its nearest ground-truth sample
/// (`gt[t]`, index-aligned over time); per sample, the mean position of its subset and the
/// subset size (density). Position derivatives count where the subsets are non-empty in every
/// frame involved.
pub fn table2<const D: usize>(gen: &[Vec<[f32; D]>], gt: &[Vec<[f32; D]>]) -> Table2 {
    let t_len = gen.len().min(gt.len());
    let n = gt.first().map_or(0, |g| g.len());
    // per frame: subset mean (None when empty) and size
    type FrameStats<const D: usize> = (Vec<Option<[f64; D]>>, Vec<f64>);
    let stats: Vec<FrameStats<D>> = (0..t_len)
        .map(|t| {
            let tree: kiddo::ImmutableKdTree<f32, D> =
                kiddo::ImmutableKdTree::new_from_slice(&gt[t]).expect("non-empty ground truth");
            let mut sum = vec![[0f64; D]; n];
            let mut cnt = vec![0f64; n];
            for p in &gen[t] {
                let j = tree
                    .query(p)
                    .nearest_one::<kiddo::SquaredEuclidean<f32>>()
                    .execute()
                    .item as usize;
                for k in 0..D {
                    sum[j][k] += p[k] as f64;
                }
                cnt[j] += 1.0;
            }
            let mean = (0..n)
                .map(|j| (cnt[j] > 0.0).then(|| std::array::from_fn(|k| sum[j][k] / cnt[j])))
                .collect();
            // relative density: 1 where the points are as dense as on average
            let per_sample = gen[t].len() as f64 / n.max(1) as f64;
            let density = cnt
                .iter()
                .map(|c| c / per_sample.max(f64::MIN_POSITIVE))
                .collect();
            (mean, density)
        })
        .collect();
    let (mut ve, mut nve, mut ae, mut nae) = (0.0, 0usize, 0.0, 0usize);
    let (mut d1, mut d2) = (Vec::new(), Vec::new());
    for t in 0..t_len.saturating_sub(1) {
        for i in 0..n {
            d1.push(stats[t + 1].1[i] - stats[t].1[i]);
            if let (Some(a), Some(b)) = (stats[t].0[i], stats[t + 1].0[i]) {
                let e: f64 = (0..D)
                    .map(|k| ((b[k] - a[k]) - (gt[t + 1][i][k] - gt[t][i][k]) as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                ve += e;
                nve += 1;
            }
            if t >= 1 {
                d2.push(stats[t + 1].1[i] - 2.0 * stats[t].1[i] + stats[t - 1].1[i]);
                if let (Some(a), Some(b), Some(c)) =
                    (stats[t - 1].0[i], stats[t].0[i], stats[t + 1].0[i])
                {
                    let e: f64 = (0..D)
                        .map(|k| {
                            ((c[k] - 2.0 * b[k] + a[k])
                                - (gt[t + 1][i][k] - 2.0 * gt[t][i][k] + gt[t - 1][i][k]) as f64)
                                .powi(2)
                        })
                        .sum::<f64>()
                        .sqrt();
                    ae += e;
                    nae += 1;
                }
            }
        }
    }
    let var = |v: &[f64]| {
        if v.is_empty() {
            return f64::NAN;
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let div = |x: f64, n: usize| if n > 0 { x / n as f64 } else { f64::NAN };
    Table2 {
        velocity_error: div(ve, nve),
        acceleration_error: div(ae, nae),
        density_d1_variance: var(&d1),
        density_d2_variance: var(&d2),
        frames: t_len,
    }
}

#[cfg(test)]
mod table2_tests {
    use super::*;

    #[test]
    fn a_generated_cloud_moving_with_the_samples_has_no_error() {
        // samples on a line moving with constant speed; the generated points: two per sample
        // at ±0.01 around it, moving along
        let gt: Vec<Vec<[f32; 2]>> = (0..5)
            .map(|t| {
                (0..10)
                    .map(|i| [i as f32 * 0.1 + 0.02 * t as f32, 0.0])
                    .collect()
            })
            .collect();
        let gen: Vec<Vec<[f32; 2]>> = gt
            .iter()
            .map(|f| {
                f.iter()
                    .flat_map(|p| [[p[0], 0.01], [p[0], -0.01]])
                    .collect()
            })
            .collect();
        let m = table2(&gen, &gt);
        assert!(
            m.velocity_error < 1e-6 && m.acceleration_error < 1e-6,
            "{m:?}"
        );
        assert_eq!((m.density_d1_variance, m.density_d2_variance), (0.0, 0.0));
        // a generated cloud that stands still while the samples move has the full velocity error
        let frozen: Vec<Vec<[f32; 2]>> = (0..5).map(|_| gen[0].clone()).collect();
        let m = table2(&frozen, &gt);
        assert!(m.velocity_error > 0.0);
    }

    #[test]
    fn density_variance_is_relative_to_the_mean_count() {
        // samples on a line; the generated cloud puts 1 or 3 points on a sample, alternating
        // over time: relative densities 0.5 / 1.5, first differences ±1 on every sample
        let gt: Vec<Vec<[f32; 2]>> = (0..4)
            .map(|_| (0..8).map(|i| [i as f32, 0.0]).collect())
            .collect();
        let gen = |copies: usize| -> Vec<Vec<[f32; 2]>> {
            (0..4)
                .map(|t| {
                    (0..8)
                        .flat_map(|i| {
                            let k = if (i + t) % 2 == 0 { 1 } else { 3 };
                            std::iter::repeat_n([i as f32, 0.01], k * copies)
                        })
                        .collect()
                })
                .collect()
        };
        let one = table2(&gen(1), &gt);
        // d1 = ±1 with mean 0: variance 1; d2 = 1.5 − 2·0.5 + 1.5 = 2 or 0.5 − 2·1.5 + 0.5 = −2:
        // variance 4
        assert!((one.density_d1_variance - 1.0).abs() < 1e-12, "{one:?}");
        assert!((one.density_d2_variance - 4.0).abs() < 1e-12, "{one:?}");
        // the same pattern with every point doubled: the same relative densities
        let two = table2(&gen(2), &gt);
        assert_eq!(one.density_d1_variance, two.density_d1_variance);
        assert_eq!(one.density_d2_variance, two.density_d2_variance);
    }
}
