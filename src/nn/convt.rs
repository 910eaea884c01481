//! Transposed convolution in 1 to 4 spatial dimensions as a candle custom op with its own
//! rayon forward and backward (candle has no 3D/4D convolutions, and building one from
//! candle's ops costs about a second per 4D forward + backward, see the defo-train issue).
//!
//! Layouts: input [B, C_in, n_{D−1}, …, n_0] (the last axis, x, fastest: the grid layout of
//! `Grid`), weight [C_in, C_out, K^D] with the tap index x fastest, output
//! [B, C_out, m_{D−1}, …, m_0] with m = (n − 1)·S − 2P + K. Output node y receives input node x
//! through tap k where y = x·S − P + k on every axis.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Geometry of a transposed convolution.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvTranspose {
    /// Spatial input sizes, axis 0 (x) first.
    pub input: Vec<usize>,
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl ConvTranspose {
    pub fn dim(&self) -> usize {
        self.input.len()
    }

    /// Spatial output sizes, axis 0 first.
    pub fn output(&self) -> Vec<usize> {
        self.input
            .iter()
            .map(|&n| (n - 1) * self.stride + self.kernel - 2 * self.padding)
            .collect()
    }

    fn taps(&self) -> usize {
        self.kernel.pow(self.dim() as u32)
    }

    /// Per axis, per input index: the (output index, tap) pairs it reaches.
    fn scatter_table(&self) -> Vec<Vec<Vec<(usize, usize)>>> {
        let out = self.output();
        (0..self.dim())
            .map(|a| {
                (0..self.input[a])
                    .map(|x| {
                        (0..self.kernel)
                            .filter_map(|k| {
                                let y = (x * self.stride + k) as isize - self.padding as isize;
                                (y >= 0 && (y as usize) < out[a]).then_some((y as usize, k))
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect()
    }

    /// Weight [C_in, C_out, K^D] re-laid as [K^D, C_in, C_out].
    fn weight_by_tap(&self, w: &[f32]) -> Vec<f32> {
        let (ci, co) = (self.c_in, self.c_out);
        self.relayout(w, |k, i, o| (k * ci + i) * co + o)
    }

    /// The weight with element (i, o, k) moved to `at(k, i, o)`.
    fn relayout(&self, w: &[f32], at: impl Fn(usize, usize, usize) -> usize) -> Vec<f32> {
        let (ci, co, kk) = (self.c_in, self.c_out, self.taps());
        let mut out = vec![0f32; w.len()];
        for i in 0..ci {
            for o in 0..co {
                for k in 0..kk {
                    out[at(k, i, o)] = w[(i * co + o) * kk + k];
                }
            }
        }
        out
    }

    /// [B, C, N] → [B, N, C].
    fn channels_last(x: &[f32], _b: usize, c: usize, n: usize) -> Vec<f32> {
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(n * c).enumerate().for_each(|(bi, o)| {
            let src = &x[bi * c * n..(bi + 1) * c * n];
            for ch in 0..c {
                for v in 0..n {
                    o[v * c + ch] = src[ch * n + v];
                }
            }
        });
        out
    }

    /// [B, N, C] → [B, C, N].
    fn channels_first(x: &[f32], b: usize, c: usize, n: usize) -> Vec<f32> {
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(n * c).enumerate().for_each(|(bi, o)| {
            let src = &x[bi * c * n..(bi + 1) * c * n];
            for v in 0..n {
                for ch in 0..c {
                    o[ch * n + v] = src[v * c + ch];
                }
            }
        });
        let _ = b;
        out
    }

    /// Enumerates the cartesian product of per-axis (index, tap) lists: calls f(linear index,
    /// linear tap). Inlined, so that it runs compiled for AVX2 inside the forward pass's kernel.
    #[inline(always)]
    fn for_each_combo(
        lists: &[&[(usize, usize)]],
        strides: &[usize],
        kernel: usize,
        mut f: impl FnMut(usize, usize),
    ) {
        let d = lists.len();
        if lists.iter().any(|l| l.is_empty()) {
            return;
        }
        let mut pos = [0usize; 4];
        loop {
            let (mut lin, mut tap, mut kstride) = (0usize, 0usize, 1usize);
            for a in 0..d {
                let (i, k) = lists[a][pos[a]];
                lin += i * strides[a];
                tap += k * kstride;
                kstride *= kernel;
            }
            f(lin, tap);
            let mut a = 0;
            loop {
                if a == d {
                    return;
                }
                pos[a] += 1;
                if pos[a] < lists[a].len() {
                    break;
                }
                pos[a] = 0;
                a += 1;
            }
        }
    }

    /// The per-axis (index, tap) lists of node `idx`, without allocating.
    #[inline]
    fn lists<'t>(
        table: &'t [Vec<Vec<(usize, usize)>>],
        idx: &[usize; 4],
        d: usize,
    ) -> [&'t [(usize, usize)]; 4] {
        let mut out: [&[(usize, usize)]; 4] = [&[]; 4];
        for a in 0..d {
            out[a] = &table[a][idx[a]];
        }
        out
    }

    fn strides(dims: &[usize]) -> Vec<usize> {
        let mut s = Vec::with_capacity(dims.len());
        let mut acc = 1;
        for &n in dims {
            s.push(acc);
            acc *= n;
        }
        s
    }

    fn unlinear(mut lin: usize, dims: &[usize]) -> [usize; 4] {
        let mut idx = [0usize; 4];
        for (a, &n) in dims.iter().enumerate() {
            idx[a] = lin % n;
            lin /= n;
        }
        idx
    }

    /// The forward pass: input [B, C_in, N_in], weight [C_in, C_out, K^D] → [B, C_out, N_out].
    ///
    /// Scatter form: each input node adds x·W_k to the outputs its taps reach. Along x those
    /// are consecutive nodes, so with the weight laid out [taps over axes 1..D, C_in, tap x,
    /// C_out] one (input node, taps over axes 1..D) pair updates one contiguous span of
    /// (taps x)·C_out outputs (channels last), kept in registers while the input's channels
    /// are summed — and channels that are zero (most, after a ReLU) are skipped. The input
    /// nodes are split among the workers, each with its own output buffer (summed at the
    /// end), or, for batches of at least one sample per worker, the samples. Compiled for
    /// AVX2+FMA where the CPU has them.
    pub fn forward(&self, input: &[f32], weight: &[f32], batch: usize) -> Vec<f32> {
        let (ci, co) = (self.c_in, self.c_out);
        let nin: usize = self.input.iter().product();
        let nout: usize = self.output().iter().product();
        let x = Self::channels_last(input, batch, ci, nin);
        let plan = self.prepare(weight);
        let fast = crate::simd::avx2_fma();
        let mut out = vec![0f32; batch * nout * co];
        let workers = rayon::current_num_threads().clamp(1, 8);
        if batch >= workers {
            out.par_chunks_mut(nout * co)
                .zip(x.par_chunks(nin * ci))
                .for_each(|(o, xb)| plan.run(fast, xb, 0..nin, o));
        } else {
            for (o, xb) in out.chunks_mut(nout * co).zip(x.chunks(nin * ci)) {
                plan.forward_one(xb, o);
            }
        }
        Self::channels_first(&out, batch, co, nout)
    }

    /// The forward pass's plan for `weight` ([C_in, C_out, K^D]): for running it on many
    /// inputs with [`Scatter::forward_one`] (inference), the weight re-laid once.
    pub fn prepare(&self, weight: &[f32]) -> Scatter {
        let (ci, co, k) = (self.c_in, self.c_out, self.kernel);
        assert_eq!(
            weight.len(),
            ci * co * self.taps(),
            "transposed convolution weight"
        );
        let w = self.relayout(weight, |tap, i, o| {
            ((tap / k * ci + i) * k + tap % k) * co + o
        });
        Scatter {
            conv: self.clone(),
            table: self.scatter_table(),
            out_strides: Self::strides(&self.output()),
            w,
        }
    }

    /// ∂L/∂input from ∂L/∂output.
    pub fn backward_input(&self, grad_out: &[f32], weight: &[f32], batch: usize) -> Vec<f32> {
        let (ci, co) = (self.c_in, self.c_out);
        let nin: usize = self.input.iter().product();
        let out_dims = self.output();
        let nout: usize = out_dims.iter().product();
        let g = Self::channels_last(grad_out, batch, co, nout);
        let w = self.weight_by_tap(weight);
        let table = self.scatter_table();
        let out_strides = Self::strides(&out_dims);
        let mut gin = vec![0f32; batch * nin * ci];
        gin.par_chunks_mut(ci).enumerate().for_each(|(j, o)| {
            let (b, xi) = (j / nin, j % nin);
            let idx = Self::unlinear(xi, &self.input);
            let lists = Self::lists(&table, &idx, self.dim());
            Self::for_each_combo(&lists[..self.dim()], &out_strides, self.kernel, |y, k| {
                let gs = &g[(b * nout + y) * co..(b * nout + y + 1) * co];
                for (i, ov) in o.iter_mut().enumerate() {
                    let wr = &w[(k * ci + i) * co..(k * ci + i + 1) * co];
                    *ov += gs.iter().zip(wr).map(|(a, b)| a * b).sum::<f32>();
                }
            });
        });
        Self::channels_first(&gin, batch, ci, nin)
    }

    /// ∂L/∂weight from the input and ∂L/∂output.
    pub fn backward_weight(&self, input: &[f32], grad_out: &[f32], batch: usize) -> Vec<f32> {
        let (ci, co, kk) = (self.c_in, self.c_out, self.taps());
        let nin: usize = self.input.iter().product();
        let out_dims = self.output();
        let nout: usize = out_dims.iter().product();
        let x = Self::channels_last(input, batch, ci, nin);
        let g = Self::channels_last(grad_out, batch, co, nout);
        let table = self.scatter_table();
        let out_strides = Self::strides(&out_dims);
        // Σ_b Σ_x x[b, x, :] ⊗ g[b, y(x, k), :] per tap k, accumulated per worker over input
        // voxels (their (output, tap) combinations come from the scatter tables)
        let acc = crate::par::fold_vectors(
            (0..batch * nin).into_par_iter(),
            || vec![0f32; kk * ci * co],
            |mut acc, j| {
                let (b, xi) = (j / nin, j % nin);
                let idx = Self::unlinear(xi, &self.input);
                let lists = Self::lists(&table, &idx, self.dim());
                let xs = &x[(b * nin + xi) * ci..(b * nin + xi + 1) * ci];
                Self::for_each_combo(&lists[..self.dim()], &out_strides, self.kernel, |y, k| {
                    let gs = &g[(b * nout + y) * co..(b * nout + y + 1) * co];
                    let dst = &mut acc[k * ci * co..(k + 1) * ci * co];
                    for (i, &xv) in xs.iter().enumerate() {
                        if xv == 0.0 {
                            continue;
                        }
                        for (a, &gv) in dst[i * co..(i + 1) * co].iter_mut().zip(gs) {
                            *a += xv * gv;
                        }
                    }
                });
                acc
            },
        );
        let per_tap: Vec<&[f32]> = acc.chunks(ci * co).collect();
        let mut gw = vec![0f32; ci * co * kk];
        for (k, acc) in per_tap.iter().enumerate() {
            for i in 0..ci {
                for o in 0..co {
                    gw[(i * co + o) * kk + k] = acc[i * co + o];
                }
            }
        }
        gw
    }

    /// Applies the op to candle tensors (input [B, C_in, …], weight [C_in, C_out, K^D]), with
    /// gradients for both.
    pub fn apply(&self, input: &Tensor, weight: &Tensor) -> candle_core::Result<Tensor> {
        input.apply_op2(weight, self.clone())
    }
}

/// The forward pass's plan ([`ConvTranspose::forward`], [`ConvTranspose::prepare`]).
#[derive(Debug, Clone)]
pub struct Scatter {
    conv: ConvTranspose,
    /// Per axis, per input index: the (output index, tap) pairs it reaches.
    table: Vec<Vec<Vec<(usize, usize)>>>,
    out_strides: Vec<usize>,
    /// The weight as [taps over axes 1..D, C_in, tap x, C_out].
    w: Vec<f32>,
}

impl Scatter {
    /// The geometry it runs.
    pub fn conv(&self) -> &ConvTranspose {
        &self.conv
    }

    /// One sample, channels last: `x` [N_in, C_in] → `out` [N_out, C_out] (overwritten). The
    /// input nodes are split among the workers, each with its own output buffer, summed at the
    /// end.
    pub fn forward_one(&self, x: &[f32], out: &mut [f32]) {
        let c = &self.conv;
        let nin: usize = c.input.iter().product();
        let nout: usize = c.output().iter().product();
        assert_eq!(x.len(), nin * c.c_in, "transposed convolution input");
        assert_eq!(out.len(), nout * c.c_out, "transposed convolution output");
        let fast = crate::simd::avx2_fma();
        let workers = rayon::current_num_threads().clamp(1, 8);
        let chunk = nin.div_ceil(workers);
        let parts: Vec<Vec<f32>> = (0..workers)
            .into_par_iter()
            .map(|t| {
                let mut buf = vec![0f32; out.len()];
                let nodes = (t * chunk).min(nin)..((t + 1) * chunk).min(nin);
                self.run(fast, x, nodes, &mut buf);
                buf
            })
            .collect();
        out.par_chunks_mut(4096).enumerate().for_each(|(j, o)| {
            o.fill(0.0);
            for p in &parts {
                for (y, &v) in o.iter_mut().zip(&p[j * 4096..]) {
                    *y += v;
                }
            }
        });
    }

    /// Adds the contributions of the input nodes `nodes` of one sample `x` (channels last)
    /// into `out` (channels last), compiled for AVX2 and FMA where `fast` (a function of its
    /// own, so that the loops are, whatever the inliner decides).
    fn run(&self, fast: bool, x: &[f32], nodes: std::ops::Range<usize>, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(s: &Scatter, x: &[f32], nodes: std::ops::Range<usize>, out: &mut [f32]) {
                s.body(x, nodes, out)
            }
            if fast {
                // SAFETY: `fast` comes from `avx2_fma`: the CPU has AVX2 and FMA.
                return unsafe { avx2(self, x, nodes, out) };
            }
        }
        let _ = fast;
        self.body(x, nodes, out)
    }

    #[inline(always)]
    fn body(&self, x: &[f32], nodes: std::ops::Range<usize>, out: &mut [f32]) {
        let c = &self.conv;
        let (ci, co, k, d) = (c.c_in, c.c_out, c.kernel, c.dim());
        let mut nz: Vec<(usize, f32)> = Vec::with_capacity(ci);
        for n in nodes {
            nz.clear();
            nz.extend(
                x[n * ci..(n + 1) * ci]
                    .iter()
                    .enumerate()
                    .filter(|(_, &v)| v != 0.0)
                    .map(|(i, &v)| (i, v)),
            );
            let idx = ConvTranspose::unlinear(n, &c.input);
            let lists = ConvTranspose::lists(&self.table, &idx, d);
            // along x: consecutive outputs from the first reached, consecutive taps
            let Some(&(y0, k0)) = lists[0].first() else {
                continue;
            };
            if nz.is_empty() || lists[1..d].iter().any(|l| l.is_empty()) {
                continue;
            }
            let span = lists[0].len() * co;
            // the taps over axes 1..D: output offset y, tap index over those axes
            ConvTranspose::for_each_combo(
                &lists[1..d],
                &self.out_strides[1..],
                k,
                #[inline(always)]
                |y, tap| {
                    let y = y0 + y;
                    let w = &self.w[(tap * ci * k + k0) * co..];
                    let o = &mut out[y * co..y * co + span];
                    match span {
                        4 => accumulate::<4>(&nz, w, k * co, o),
                        8 => accumulate::<8>(&nz, w, k * co, o),
                        12 => accumulate::<12>(&nz, w, k * co, o),
                        16 => accumulate::<16>(&nz, w, k * co, o),
                        32 => accumulate::<32>(&nz, w, k * co, o),
                        64 => accumulate::<64>(&nz, w, k * co, o),
                        _ => {
                            for &(i, v) in &nz {
                                let wr = &w[i * k * co..i * k * co + span];
                                for (y, &wv) in o.iter_mut().zip(wr) {
                                    *y += v * wv;
                                }
                            }
                        }
                    }
                },
            );
        }
    }
}

/// `out[..L] += Σ_(i, v) v · w[i·stride..][..L]`, the sum kept in registers.
#[inline(always)]
fn accumulate<const L: usize>(nz: &[(usize, f32)], w: &[f32], stride: usize, out: &mut [f32]) {
    let mut acc = [0f32; L];
    for &(i, v) in nz {
        let wr: &[f32; L] = w[i * stride..i * stride + L].try_into().unwrap();
        for j in 0..L {
            acc[j] += v * wr[j];
        }
    }
    for (o, a) in out[..L].iter_mut().zip(&acc) {
        *o += a;
    }
}

impl CustomOp2 for ConvTranspose {
    fn name(&self) -> &'static str {
        "conv-transpose-nd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l1.shape().dims();
        if dims.len() != self.dim() + 2 || dims[1] != self.c_in {
            candle_core::bail!(
                "conv_transpose: input shape {:?} does not match [B, {}, {:?} (reversed)]",
                dims,
                self.c_in,
                self.input
            );
        }
        let batch = dims[0];
        let out = self.forward(
            super::pointops::contiguous(s1, l1, "conv_transpose")?,
            super::pointops::contiguous(s2, l2, "conv_transpose")?,
            batch,
        );
        let mut shape = vec![batch, self.c_out];
        shape.extend(self.output().iter().rev());
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }

    fn bwd(
        &self,
        arg1: &Tensor,
        arg2: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let batch = arg1.dims()[0];
        let x = arg1.flatten_all()?.to_vec1::<f32>()?;
        let w = arg2.flatten_all()?.to_vec1::<f32>()?;
        let g = grad_res.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let gi = self.backward_input(&g, &w, batch);
        let gw = self.backward_weight(&x, &g, batch);
        Ok((
            Some(Tensor::from_vec(gi, arg1.shape(), arg1.device())?),
            Some(Tensor::from_vec(gw, arg2.shape(), arg2.device())?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Lcg;
    use candle_core::{Device, Var};

    /// The definition, as a scatter loop.
    fn direct(c: &ConvTranspose, x: &[f32], w: &[f32], batch: usize) -> Vec<f32> {
        let out = c.output();
        let (nin, nout): (usize, usize) = (c.input.iter().product(), out.iter().product());
        let kk = c.kernel.pow(c.dim() as u32);
        let mut y = vec![0f32; batch * c.c_out * nout];
        for b in 0..batch {
            for i in 0..c.c_in {
                for xi in 0..nin {
                    let xidx = ConvTranspose::unlinear(xi, &c.input);
                    for k in 0..kk {
                        let kidx = ConvTranspose::unlinear(k, &vec![c.kernel; c.dim()]);
                        let mut lin = 0usize;
                        let mut stride = 1usize;
                        let mut ok = true;
                        for a in 0..c.dim() {
                            let ya = (xidx[a] * c.stride + kidx[a]) as isize - c.padding as isize;
                            if ya < 0 || ya as usize >= out[a] {
                                ok = false;
                                break;
                            }
                            lin += ya as usize * stride;
                            stride *= out[a];
                        }
                        if !ok {
                            continue;
                        }
                        for o in 0..c.c_out {
                            y[(b * c.c_out + o) * nout + lin] +=
                                x[(b * c.c_in + i) * nin + xi] * w[(i * c.c_out + o) * kk + k];
                        }
                    }
                }
            }
        }
        y
    }

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut r = Lcg(seed);
        (0..n).map(|_| 2.0 * r.next_f32() - 1.0).collect()
    }

    #[test]
    fn forward_matches_the_direct_loop_in_1d_to_4d() {
        // three workers: batches of 1 and 2 split the input nodes among them, 3 the samples;
        // x-spans of 1 to 4 taps times 1 to 16 channels (the unrolled lengths and others); half
        // the inputs zero (skipped), as after a ReLU
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        for c_out in [1, 2, 3, 4, 9, 16] {
            for (input, k, s, p) in [
                (vec![5], 3, 2, 1),
                (vec![3, 4], 4, 2, 1),
                (vec![2, 3, 2], 2, 2, 0),
                (vec![2, 3, 2, 3], 4, 2, 1),
                (vec![4, 2, 3, 2], 4, 2, 1),
            ] {
                let c = ConvTranspose {
                    input,
                    c_in: 3,
                    c_out,
                    kernel: k,
                    stride: s,
                    padding: p,
                };
                let nin: usize = c.input.iter().product();
                for batch in [1, 2, 3] {
                    let x: Vec<f32> = random(batch * 3 * nin, 1)
                        .into_iter()
                        .map(|v| v.max(0.0))
                        .collect();
                    let w = random(3 * c_out * k.pow(c.dim() as u32), 2);
                    let a = pool.install(|| c.forward(&x, &w, batch));
                    let b = direct(&c, &x, &w, batch);
                    assert_eq!(a.len(), b.len());
                    for (u, v) in a.iter().zip(&b) {
                        assert!((u - v).abs() < 1e-5, "{:?}, {c_out}: {u} vs {v}", c.input);
                    }
                }
            }
        }
    }

    #[test]
    fn gradients_through_candle_match_finite_differences() {
        let c = ConvTranspose {
            input: vec![2, 3, 2, 2],
            c_in: 2,
            c_out: 2,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        let dev = Device::Cpu;
        let nin: usize = c.input.iter().product();
        let kk = 4usize.pow(4);
        let xv = random(nin * 2, 3);
        let wv = random(2 * 2 * kk, 4);
        let x = Var::from_vec(xv.clone(), (1, 2, 2, 2, 3, 2), &dev).unwrap();
        let w = Var::from_vec(wv.clone(), (2, 2, kk), &dev).unwrap();
        // L = Σ y ⊙ m for a fixed random m
        let out_dims = c.output();
        let nout: usize = out_dims.iter().product();
        let m = random(2 * nout, 5);
        let mt = Tensor::from_vec(
            m.clone(),
            (1, 2, out_dims[3], out_dims[2], out_dims[1], out_dims[0]),
            &dev,
        )
        .unwrap();
        let y = c.apply(x.as_tensor(), w.as_tensor()).unwrap();
        let loss = (y * &mt).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let gx = grads
            .get(x.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let gw = grads
            .get(w.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let l = |x: &[f32], w: &[f32]| -> f64 {
            c.forward(x, w, 1)
                .iter()
                .zip(&m)
                .map(|(a, b)| (a * b) as f64)
                .sum()
        };
        let eps = 1e-2;
        for i in [0, 5, 17, nin * 2 - 1] {
            let (mut a, mut b) = (xv.clone(), xv.clone());
            a[i] += eps;
            b[i] -= eps;
            let fd = (l(&a, &wv) - l(&b, &wv)) / (2.0 * eps as f64);
            assert!(
                (fd - gx[i] as f64).abs() < 1e-3,
                "input {i}: {fd} vs {}",
                gx[i]
            );
        }
        for i in [0, 100, 513, 2 * 2 * kk - 1] {
            let (mut a, mut b) = (wv.clone(), wv.clone());
            a[i] += eps;
            b[i] -= eps;
            let fd = (l(&xv, &a) - l(&xv, &b)) / (2.0 * eps as f64);
            assert!(
                (fd - gw[i] as f64).abs() < 1e-3,
                "weight {i}: {fd} vs {}",
                gw[i]
            );
        }
    }
}
