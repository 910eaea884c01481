//! Fused point-network ops for paper B's upsampler (candle custom ops with rayon forward and
//! backward): the hot path of a PointNet++ set-abstraction level and the feature interpolation.
//!
//! candle's CPU elementwise ops are single-threaded and allocate per op; a set-abstraction level
//! built from `index_select`, `broadcast_sub`, `tanh` and `max` spends most of its time there.
//! These ops fuse each chain into one pass:
//!
//! - [`BiasTanh`]: y = tanh(x + b) (a shared layer's bias and activation).
//! - [`GroupTanh`]: y[m, j] = tanh(p[idx[m, j]] − q[m]), the first layer of a level applied to
//!   the grouped points. With p = [x, f] Wᵀ per point and q = c W_xᵀ − b per group centre this
//!   is exactly tanh(W [x − c, f] + b) for every group member, at the cost of one matmul over the
//!   points instead of one over all group members (K times more rows).
//! - [`MaxBiasTanh`]: y[m] = tanh(max_j z[m, j] + b), the last layer and the max-pool (tanh is
//!   monotonic, so the bias and activation can follow the max).
//! - [`Interp`]: y[q] = Σ_t w[q, t] f[idx[q, t]], inverse-distance feature propagation.
//!
//! Indices never cross a patch: the gathers' backward passes (scatter-adds) run in parallel over
//! [`Segments`] (one per patch), each writing only its own rows.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Storage, Tensor};
use rayon::prelude::*;
use std::sync::Arc;

/// Per-patch row ranges of a gather: patch s reads input rows `inp[s]..inp[s + 1]` and writes
/// output rows (groups or query points) `out[s]..out[s + 1]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Segments {
    pub inp: Vec<usize>,
    pub out: Vec<usize>,
}

/// The f32 data of a contiguous CPU tensor (custom ops' forward passes).
pub(crate) fn contiguous<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what} needs contiguous f32 tensors"),
    }
}

/// Runs `f` on the contiguous f32 data of `t`.
fn with_data<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let t = t.contiguous()?;
    let (st, l) = t.storage_and_layout();
    match &*st {
        Storage::Cpu(s) => Ok(f(contiguous(s, l, "point op")?)),
        _ => candle_core::bail!("point ops run on the CPU"),
    }
}

fn rows_cols(l: &Layout, what: &str) -> candle_core::Result<(usize, usize)> {
    match l.shape().dims() {
        [r, c] => Ok((*r, *c)),
        d => candle_core::bail!("{what}: expected a matrix, got shape {d:?}"),
    }
}

fn tensor(data: Vec<f32>, shape: (usize, usize), like: &Tensor) -> candle_core::Result<Tensor> {
    Tensor::from_vec(data, shape, like.device())
}

/// tanh by a [13/6] rational approximation (plain multiply-adds: `mul_add` without the FMA
/// target feature is a libm call) on [−7.9, 7.9] (the coefficients of Eigen's float
/// tanh): branch-free, so the loops over it vectorise; within 2e-7 of the exact value, about ten
/// times faster than libm's `tanhf`, which took half of the network's time.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    const A: [f32; 7] = [
        4.893_524_6e-3,
        6.372_619_3e-4,
        1.485_722_4e-5,
        5.122_297e-8,
        -8.604_672e-11,
        2.000_188e-13,
        -2.760_768_5e-16,
    ];
    const B: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let p = x2 * A[6] + A[5];
    let p = x2 * p + A[4];
    let p = x2 * p + A[3];
    let p = x2 * p + A[2];
    let p = x2 * p + A[1];
    let p = x2 * p + A[0];
    let q = x2 * B[3] + B[2];
    let q = x2 * q + B[1];
    let q = x2 * q + B[0];
    x * p / q
}

/// tanh' from the output: g·(1 − y²).
fn dtanh(g: &[f32], y: &[f32]) -> Vec<f32> {
    let mut d = vec![0f32; g.len()];
    d.par_chunks_mut(4096)
        .zip(g.par_chunks(4096).zip(y.par_chunks(4096)))
        .for_each(|(d, (g, y))| {
            for ((d, g), y) in d.iter_mut().zip(g).zip(y) {
                *d = g * (1.0 - y * y);
            }
        });
    d
}

/// Column sums of a row-major [rows, c] matrix (scaled by `sign`).
fn column_sums(x: &[f32], c: usize, sign: f32) -> Vec<f32> {
    let rows_per = (65536 / c.max(1)).max(1);
    let parts: Vec<Vec<f32>> = x
        .par_chunks(rows_per * c)
        .map(|chunk| {
            let mut s = vec![0f32; c];
            for row in chunk.chunks_exact(c) {
                for (s, v) in s.iter_mut().zip(row) {
                    *s += v;
                }
            }
            s
        })
        .collect();
    // added in their order: the same bits for every thread count
    let sums = if parts.is_empty() {
        vec![0f32; c]
    } else {
        crate::par::add_vectors(&parts)
    };
    sums.into_iter().map(|v| sign * v).collect()
}

/// The backward pass of a gather: an [n, c] matrix with, for every entry e of the output rows
/// of each segment (entries `first(seg.out[s])..first(seg.out[s + 1])` for segment s), w·src
/// added to row `idx[e]`, where (src, w) = `entry(e)`. Segments write disjoint row ranges, so
/// they run in parallel.
fn scatter_rows<'a>(
    seg: &Segments,
    idx: &[u32],
    first: impl Fn(usize) -> usize + Sync,
    n: usize,
    c: usize,
    entry: impl Fn(usize) -> (&'a [f32], f32) + Sync,
) -> Vec<f32> {
    let mut out = vec![0f32; n * c];
    split_rows(&mut out, &seg.inp, c)
        .into_par_iter()
        .enumerate()
        .for_each(|(s, rows)| {
            let base = seg.inp[s];
            for e in first(seg.out[s])..first(seg.out[s + 1]) {
                let i = idx[e] as usize - base;
                let (src, w) = entry(e);
                for (a, v) in rows[i * c..(i + 1) * c].iter_mut().zip(src) {
                    *a += w * v;
                }
            }
        });
    out
}

/// Splits `v` (rows of `c` values) into the disjoint row ranges `offs[s]..offs[s + 1]`.
fn split_rows<'a>(mut v: &'a mut [f32], offs: &[usize], c: usize) -> Vec<&'a mut [f32]> {
    let mut out = Vec::with_capacity(offs.len().saturating_sub(1));
    let base = offs.first().copied().unwrap_or(0);
    let (_, rest) = v.split_at_mut(base * c);
    v = rest;
    for w in offs.windows(2) {
        let (a, rest) = v.split_at_mut((w[1] - w[0]) * c);
        out.push(a);
        v = rest;
    }
    out
}

/// y = tanh(x + b) for x [N, C], b [C].
#[derive(Debug, Clone, Copy)]
pub struct BiasTanh;

impl BiasTanh {
    pub fn apply(x: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
        x.contiguous()?.apply_op2(&b.contiguous()?, BiasTanh)
    }
}

impl CustomOp2 for BiasTanh {
    fn name(&self) -> &'static str {
        "bias-tanh"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c) = rows_cols(l1, "bias-tanh")?;
        let (x, b) = (
            contiguous(s1, l1, "bias-tanh")?,
            contiguous(s2, l2, "bias-tanh")?,
        );
        if b.len() != c {
            candle_core::bail!("bias-tanh: bias of {} for {c} columns", b.len());
        }
        let mut y = vec![0f32; n * c];
        let rows = (4096 / c.max(1)).max(1);
        y.par_chunks_mut(rows * c)
            .zip(x.par_chunks(rows * c))
            .for_each(|(y, x)| {
                for (yr, xr) in y.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
                    for ((y, x), b) in yr.iter_mut().zip(xr).zip(b) {
                        *y = tanh(x + b);
                    }
                }
            });
        Ok((CpuStorage::F32(y), Shape::from((n, c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, c) = x.dims2()?;
        let d = with_data(grad, |g| with_data(res, |y| dtanh(g, y)))??;
        let gb = column_sums(&d, c, 1.0);
        Ok((
            Some(tensor(d, (n, c), x)?),
            Some(Tensor::from_vec(gb, c, b.device())?),
        ))
    }
}

/// y[e] = tanh(p[idx[e]] − q[m]) for the entries e of group m, `starts[m]..starts[m + 1]`, with
/// p [N, C], q [M, C]: the first layer of a set-abstraction level over its M groups. Groups hold
/// distinct members (a ball with fewer points than the group size is not padded by repetition:
/// the max-pool over a repeated row is the same, and the rows would cost as much as real ones).
#[derive(Debug, Clone)]
pub struct GroupTanh {
    pub idx: Arc<Vec<u32>>,
    /// M + 1 entry offsets, from 0 to `idx.len()`.
    pub starts: Arc<Vec<usize>>,
    /// `out` in groups.
    pub seg: Arc<Segments>,
}

/// Entry offsets of M groups of K members each.
pub fn uniform_starts(m: usize, k: usize) -> Arc<Vec<usize>> {
    Arc::new((0..=m).map(|i| i * k).collect())
}

/// Whether `starts` are M + 1 non-decreasing offsets from 0 to `len` with no empty group.
fn valid_starts(starts: &[usize], m: usize, len: usize) -> bool {
    starts.len() == m + 1
        && starts.first() == Some(&0)
        && starts.last() == Some(&len)
        && starts.windows(2).all(|w| w[0] < w[1])
}

/// The rows of `x` ([rows, c]) split at `starts`, one chunk per group (the read-only
/// counterpart of [`split_rows`]).
fn group_chunks<'a, T>(x: &'a [T], starts: &[usize], c: usize) -> Vec<&'a [T]> {
    starts.windows(2).map(|w| &x[w[0] * c..w[1] * c]).collect()
}

impl GroupTanh {
    pub fn apply(&self, p: &Tensor, q: &Tensor) -> candle_core::Result<Tensor> {
        p.contiguous()?.apply_op2(&q.contiguous()?, self.clone())
    }
}

impl CustomOp2 for GroupTanh {
    fn name(&self) -> &'static str {
        "group-tanh"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c) = rows_cols(l1, "group-tanh")?;
        let (m, c2) = rows_cols(l2, "group-tanh")?;
        let e = self.idx.len();
        if c2 != c || !valid_starts(&self.starts, m, e) || self.idx.iter().any(|&i| i as usize >= n)
        {
            candle_core::bail!(
                "group-tanh: p [{n}, {c}], q [{m}, {c2}], {e} indices and {} group offsets",
                self.starts.len()
            );
        }
        let (p, q) = (
            contiguous(s1, l1, "group-tanh")?,
            contiguous(s2, l2, "group-tanh")?,
        );
        let mut y = vec![0f32; e * c];
        let idx = group_chunks(&self.idx, &self.starts, 1);
        split_rows(&mut y, &self.starts, c)
            .into_par_iter()
            .zip(q.par_chunks(c))
            .zip(idx)
            .for_each(|((y, qm), idx)| {
                for (yr, &i) in y.chunks_exact_mut(c).zip(idx) {
                    let pr = &p[i as usize * c..(i as usize + 1) * c];
                    for ((y, p), q) in yr.iter_mut().zip(pr).zip(qm) {
                        *y = tanh(p - q);
                    }
                }
            });
        Ok((CpuStorage::F32(y), Shape::from((e, c))))
    }

    fn bwd(
        &self,
        p: &Tensor,
        q: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, c) = p.dims2()?;
        let (m, _) = q.dims2()?;
        let d = with_data(grad, |g| with_data(res, |y| dtanh(g, y)))??;
        // dq[m] = −Σ_j d[m, j]
        let mut gq = vec![0f32; m * c];
        gq.par_chunks_mut(c)
            .zip(group_chunks(&d, &self.starts, c))
            .for_each(|(gq, dm)| {
                for row in dm.chunks_exact(c) {
                    for (g, v) in gq.iter_mut().zip(row) {
                        *g -= v;
                    }
                }
            });
        // dp[idx[m, j]] += d[m, j], per patch
        let starts = &self.starts;
        let gp = scatter_rows(
            &self.seg,
            &self.idx,
            |g| starts[g],
            n,
            c,
            |e| (&d[e * c..(e + 1) * c], 1.0),
        );
        Ok((Some(tensor(gp, (n, c), p)?), Some(tensor(gq, (m, c), q)?)))
    }
}

/// y[m] = tanh(max_e z[e] + b) over the rows e of group m (`starts[m]..starts[m + 1]`, as in
/// [`GroupTanh`]) for z [E, C], b [C]: a level's last layer and max-pool.
#[derive(Debug, Clone)]
pub struct MaxBiasTanh {
    pub starts: Arc<Vec<usize>>,
}

impl MaxBiasTanh {
    pub fn apply(&self, z: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
        z.contiguous()?.apply_op2(&b.contiguous()?, self.clone())
    }
}

/// Per column, the row index (within the group) of the maximum; first one on ties.
fn argmax_rows(z: &[f32], k: usize, c: usize, out: &mut [u32], max: &mut [f32]) {
    max.copy_from_slice(&z[..c]);
    out.iter_mut().for_each(|o| *o = 0);
    for j in 1..k {
        for ((m, o), v) in max
            .iter_mut()
            .zip(out.iter_mut())
            .zip(&z[j * c..(j + 1) * c])
        {
            if *v > *m {
                *m = *v;
                *o = j as u32;
            }
        }
    }
}

impl CustomOp2 for MaxBiasTanh {
    fn name(&self) -> &'static str {
        "max-bias-tanh"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (e, c) = rows_cols(l1, "max-bias-tanh")?;
        let (z, b) = (
            contiguous(s1, l1, "max-bias-tanh")?,
            contiguous(s2, l2, "max-bias-tanh")?,
        );
        let m = self.starts.len().saturating_sub(1);
        if !valid_starts(&self.starts, m, e) || b.len() != c {
            candle_core::bail!(
                "max-bias-tanh: {e} rows, {} group offsets, bias of {}",
                self.starts.len(),
                b.len()
            );
        }
        let mut y = vec![0f32; m * c];
        let zs = group_chunks(z, &self.starts, c);
        y.par_chunks_mut(c).zip(zs).for_each_init(
            || vec![0u32; c],
            |arg, (y, zm)| {
                argmax_rows(zm, zm.len() / c, c, arg, y);
                for (y, b) in y.iter_mut().zip(b) {
                    *y = tanh(*y + b);
                }
            },
        );
        Ok((CpuStorage::F32(y), Shape::from((m, c))))
    }

    fn bwd(
        &self,
        z: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (e, c) = z.dims2()?;
        let d = with_data(grad, |g| with_data(res, |y| dtanh(g, y)))??;
        let gb = column_sums(&d, c, 1.0);
        let mut gz = vec![0f32; e * c];
        with_data(z, |zs| {
            split_rows(&mut gz, &self.starts, c)
                .into_par_iter()
                .zip(group_chunks(zs, &self.starts, c))
                .zip(d.par_chunks(c))
                .for_each_init(
                    || (vec![0u32; c], vec![0f32; c]),
                    |(arg, max), ((gz, zm), dm)| {
                        argmax_rows(zm, zm.len() / c, c, arg, max);
                        for (ch, (&j, v)) in arg.iter().zip(dm).enumerate() {
                            gz[j as usize * c + ch] = *v;
                        }
                    },
                );
        })?;
        Ok((
            Some(tensor(gz, (e, c), z)?),
            Some(Tensor::from_vec(gb, c, b.device())?),
        ))
    }
}

/// y[q] = Σ_t w[q·T + t] f[idx[q·T + t]] for f [N, C]: feature propagation from a level's
/// centres back to the input points (T nearest centres, inverse-distance weights).
#[derive(Debug, Clone)]
pub struct Interp {
    pub idx: Arc<Vec<u32>>,
    pub w: Arc<Vec<f32>>,
    /// T, neighbours per query point.
    pub t: usize,
    /// `out` in query points.
    pub seg: Arc<Segments>,
}

impl Interp {
    pub fn apply(&self, f: &Tensor) -> candle_core::Result<Tensor> {
        f.contiguous()?.apply_op1(self.clone())
    }
}

impl CustomOp1 for Interp {
    fn name(&self) -> &'static str {
        "interp"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c) = rows_cols(l, "interp")?;
        let t = self.t;
        if t == 0 || !self.idx.len().is_multiple_of(t) || self.w.len() != self.idx.len() {
            candle_core::bail!(
                "interp: {} indices, {} weights, T = {t}",
                self.idx.len(),
                self.w.len()
            );
        }
        if self.idx.iter().any(|&i| i as usize >= n) {
            candle_core::bail!("interp: an index beyond the {n} rows");
        }
        let f = contiguous(s, l, "interp")?;
        let q = self.idx.len() / t;
        let mut y = vec![0f32; q * c];
        y.par_chunks_mut(c)
            .zip(self.idx.par_chunks(t).zip(self.w.par_chunks(t)))
            .for_each(|(y, (idx, w))| {
                for (&i, &w) in idx.iter().zip(w) {
                    let fr = &f[i as usize * c..(i as usize + 1) * c];
                    for (y, f) in y.iter_mut().zip(fr) {
                        *y += w * f;
                    }
                }
            });
        Ok((CpuStorage::F32(y), Shape::from((q, c))))
    }

    fn bwd(&self, f: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (n, c) = f.dims2()?;
        let t = self.t;
        let gf = with_data(grad, |g| {
            scatter_rows(
                &self.seg,
                &self.idx,
                |q| q * t,
                n,
                c,
                |e| (&g[(e / t) * c..(e / t + 1) * c], self.w[e]),
            )
        })?;
        Ok(Some(tensor(gf, (n, c), f)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Lcg;
    use candle_core::{Device, Var};

    fn rand(n: usize, seed: u64) -> Vec<f32> {
        let mut r = Lcg(seed);
        (0..n).map(|_| 2.0 * r.next_f32() - 1.0).collect()
    }

    fn var(n: usize, c: usize, seed: u64) -> Var {
        Var::from_vec(rand(n * c, seed), (n, c), &Device::Cpu).unwrap()
    }

    fn vec(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn close(a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{i}: {x} vs {y}");
        }
    }

    /// Forward values and the gradients of Σ y·r (r random) of the fused op and of the plain
    /// candle composition agree.
    fn check(vars: &[&Var], fused: &Tensor, plain: &Tensor, seed: u64) {
        close(&vec(fused), &vec(plain), 1e-5);
        let r =
            Tensor::from_vec(rand(fused.elem_count(), seed), fused.shape(), &Device::Cpu).unwrap();
        let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &r).unwrap().sum_all().unwrap().backward().unwrap();
        for v in vars {
            close(&vec(gf.get(v).unwrap()), &vec(gp.get(v).unwrap()), 1e-4);
        }
    }

    /// Two patches: 7 and 5 input rows, 3 and 2 groups of K = 4.
    fn two_patches(k: usize) -> (Vec<u32>, Segments) {
        let seg = Segments {
            inp: vec![0, 7, 12],
            out: vec![0, 3, 5],
        };
        let mut r = Lcg(9);
        let mut idx = Vec::new();
        for s in 0..2 {
            for _ in seg.out[s]..seg.out[s + 1] {
                for _ in 0..k {
                    let span = seg.inp[s + 1] - seg.inp[s];
                    idx.push((seg.inp[s] + (r.next_f32() * span as f32) as usize % span) as u32);
                }
            }
        }
        (idx, seg)
    }

    #[test]
    fn fast_tanh_is_accurate() {
        let mut worst = 0f64;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            let e = (tanh(x) as f64 - (x as f64).tanh()).abs();
            worst = worst.max(e);
        }
        assert!(worst < 5e-7, "max error {worst}");
        assert_eq!(tanh(40.0), tanh(7.905_311));
        assert!((tanh(40.0) - 1.0).abs() < 1e-6 && tanh(0.0) == 0.0);
    }

    #[test]
    fn bias_tanh_matches_candle() {
        let (x, b) = (
            var(6, 5, 1),
            Var::from_vec(rand(5, 2), 5, &Device::Cpu).unwrap(),
        );
        let fused = BiasTanh::apply(x.as_tensor(), b.as_tensor()).unwrap();
        let plain = x
            .as_tensor()
            .broadcast_add(b.as_tensor())
            .unwrap()
            .tanh()
            .unwrap();
        check(&[&x, &b], &fused, &plain, 3);
    }

    #[test]
    fn group_tanh_matches_index_select_composition() {
        let k = 4;
        let (idx, seg) = two_patches(k);
        let (p, q) = (var(12, 3, 4), var(5, 3, 5));
        let op = GroupTanh {
            idx: Arc::new(idx.clone()),
            starts: uniform_starts(5, k),
            seg: Arc::new(seg),
        };
        let fused = op.apply(p.as_tensor(), q.as_tensor()).unwrap();
        let it = Tensor::from_vec(idx, 5 * k, &Device::Cpu).unwrap();
        let gathered = p.as_tensor().index_select(&it, 0).unwrap();
        let qrep = q
            .as_tensor()
            .unsqueeze(1)
            .unwrap()
            .broadcast_as((5, k, 3))
            .unwrap()
            .reshape((5 * k, 3))
            .unwrap();
        let plain = (gathered - qrep).unwrap().tanh().unwrap();
        check(&[&p, &q], &fused, &plain, 6);
    }

    #[test]
    fn max_bias_tanh_matches_max_composition() {
        let k = 4;
        let (z, b) = (
            var(5 * k, 3, 7),
            Var::from_vec(rand(3, 8), 3, &Device::Cpu).unwrap(),
        );
        let fused = MaxBiasTanh {
            starts: uniform_starts(5, k),
        }
        .apply(z.as_tensor(), b.as_tensor())
        .unwrap();
        let plain = z
            .as_tensor()
            .reshape((5, k, 3))
            .unwrap()
            .max(1)
            .unwrap()
            .broadcast_add(b.as_tensor())
            .unwrap()
            .tanh()
            .unwrap();
        check(&[&z, &b], &fused, &plain, 10);
    }

    #[test]
    fn interp_matches_weighted_index_select() {
        let t = 3;
        let (idx, seg) = two_patches(t);
        let w = rand(idx.len(), 11);
        let f = var(12, 4, 12);
        let op = Interp {
            idx: Arc::new(idx.clone()),
            w: Arc::new(w.clone()),
            t,
            seg: Arc::new(seg),
        };
        let fused = op.apply(f.as_tensor()).unwrap();
        let it = Tensor::from_vec(idx, 5 * t, &Device::Cpu).unwrap();
        let wt = Tensor::from_vec(w, (5 * t, 1), &Device::Cpu).unwrap();
        let plain = f
            .as_tensor()
            .index_select(&it, 0)
            .unwrap()
            .broadcast_mul(&wt)
            .unwrap()
            .reshape((5, t, 4))
            .unwrap()
            .sum(1)
            .unwrap();
        check(&[&f], &fused, &plain, 13);
    }

    #[test]
    fn group_tanh_gradient_matches_finite_differences() {
        let k = 4;
        let (idx, seg) = two_patches(k);
        let op = GroupTanh {
            idx: Arc::new(idx),
            starts: uniform_starts(5, k),
            seg: Arc::new(seg),
        };
        let pv = rand(12 * 3, 14);
        let q = Tensor::from_vec(rand(15, 15), (5, 3), &Device::Cpu).unwrap();
        let r = Tensor::from_vec(rand(5 * k * 3, 16), (5 * k, 3), &Device::Cpu).unwrap();
        let f = |pv: &[f32]| -> f64 {
            let p = Tensor::from_vec(pv.to_vec(), (12, 3), &Device::Cpu).unwrap();
            let y = op.apply(&p, &q).unwrap();
            (y * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64
        };
        let p = Var::from_vec(pv.clone(), (12, 3), &Device::Cpu).unwrap();
        let y = op.apply(p.as_tensor(), &q).unwrap();
        let g = vec((y * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(&p)
            .unwrap());
        for i in [0, 5, 17, 35] {
            let h = 1e-2;
            let (mut a, mut b) = (pv.clone(), pv.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (f(&a) - f(&b)) / (2.0 * h as f64);
            assert!((fd - g[i] as f64).abs() < 1e-3, "{i}: {fd} vs {}", g[i]);
        }
    }

    /// Groups of uneven sizes give what PointNet++'s padding (repeating a group's first member
    /// up to K) gives, in the values and in the gradients of p, q and the bias.
    #[test]
    fn uneven_groups_match_groups_padded_by_repetition() {
        let k = 4;
        // two patches: rows 0..7 and 7..12; groups 0..3 and 3..5
        let seg = Segments {
            inp: vec![0, 7, 12],
            out: vec![0, 3, 5],
        };
        let groups: [&[u32]; 5] = [&[2, 0, 5], &[1], &[6, 3, 4, 0], &[9, 7], &[11, 8, 10]];
        let idx: Vec<u32> = groups.iter().flat_map(|g| g.iter().copied()).collect();
        let mut starts = vec![0];
        for g in &groups {
            starts.push(starts.last().unwrap() + g.len());
        }
        // PointNet++ repeats a short group's first member
        let padded: Vec<u32> = groups
            .iter()
            .flat_map(|g| (0..k).map(move |j| if j < g.len() { g[j] } else { g[0] }))
            .collect();
        let (p, q) = (var(12, 3, 21), var(5, 3, 22));
        let b = Var::from_vec(rand(3, 23), 3, &Device::Cpu).unwrap();
        let chain = |idx: Vec<u32>, starts: Arc<Vec<usize>>| {
            let g = GroupTanh {
                idx: Arc::new(idx),
                starts: starts.clone(),
                seg: Arc::new(seg.clone()),
            }
            .apply(p.as_tensor(), q.as_tensor())
            .unwrap();
            let y = MaxBiasTanh { starts }.apply(&g, b.as_tensor()).unwrap();
            let w = Tensor::from_vec(rand(15, 24), (5, 3), &Device::Cpu).unwrap();
            let grads = (&y * w).unwrap().sum_all().unwrap().backward().unwrap();
            let gs: Vec<Vec<f32>> = [&p, &q, &b]
                .iter()
                .map(|v| vec(grads.get(v).unwrap()))
                .collect();
            (vec(&y), gs)
        };
        let (y1, g1) = chain(idx, Arc::new(starts));
        let (y2, g2) = chain(padded, uniform_starts(5, k));
        close(&y1, &y2, 1e-7);
        for (a, b) in g1.iter().zip(&g2) {
            close(a, b, 1e-6);
        }
        // an empty group is an error, not a max over nothing
        let q3 = var(3, 3, 25);
        let bad = GroupTanh {
            idx: Arc::new(vec![0, 1, 2]),
            starts: Arc::new(vec![0, 2, 2, 3]),
            seg: Arc::new(Segments {
                inp: vec![0, 12],
                out: vec![0, 3],
            }),
        };
        assert!(bad.apply(p.as_tensor(), q3.as_tensor()).is_err());
    }
}
