//! The two networks of paper A (appendix B, fig. 12), on candle.
//!
//! - [`ParamNet`] f_p(α) = β: two fully connected layers with a ReLU between. It predicts the
//!   change of β from α (β = α + f(α)), so that an untrained network starts at the natural
//!   guess β = α; the paper does not say how it initialises.
//! - [`DefoNet`] f_d(α) = w: two fully connected layers (ReLU), reshaped to C_0 channels on a
//!   coarse grid, then transposed convolutions (kernel 4, stride 2, padding 1: each doubles every
//!   axis; ReLU between) down to D channels, the refinement field in units of its cells.
//!
//! Weights are created from a seeded generator (reproducible with `--seed`; candle's own
//! initialisers draw from an unseeded generator) and live in one `VarMap` under the prefixes
//! `param.` and `defo.`, so that one `model.safetensors` holds both.

use crate::nn::convt::{ConvTranspose, Scatter};
use crate::nn::{register, uniform, Dense};
use crate::spatial::SplitMix64;
use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;
use rayon::prelude::*;

/// Architecture and sizes, stored in `model.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    /// Parameter dimensions N (= number of aligned deformations).
    pub n: usize,
    /// Grid dimension D.
    pub dim: usize,
    pub hidden_param: usize,
    pub hidden_defo: usize,
    /// Coarse grid of the deformation network, axis 0 first.
    pub base: Vec<usize>,
    /// Channels: C_0 on the coarse grid, then after each transposed convolution (the last is D).
    pub channels: Vec<usize>,
    /// Node spacing of the refinement field per axis (its output unit).
    pub cell: Vec<f32>,
}

impl NetConfig {
    /// Checks the description against the model's dimension `d` and `aligned` deformations
    /// before anything is built from it (a model.json edited by hand or damaged).
    pub fn check(&self, d: usize, aligned: usize) -> std::result::Result<(), String> {
        if self.dim != d || self.base.len() != d || self.cell.len() != d {
            return Err(format!(
                "net: dim, base and cell must all be {d}-dimensional (dim {}, base {:?}, cell {:?})",
                self.dim, self.base, self.cell
            ));
        }
        if self.n != aligned {
            return Err(format!(
                "net.n is {}, but the model lists {aligned} aligned deformations",
                self.n
            ));
        }
        if self.channels.len() < 2 || self.channels.last() != Some(&d) {
            return Err(format!(
                "net.channels {:?}: at least two, the last the dimension {d}",
                self.channels
            ));
        }
        let layers = self.channels.len() - 1;
        let sizes = [self.hidden_param, self.hidden_defo]
            .into_iter()
            .chain(self.base.iter().copied())
            .chain(self.channels.iter().copied());
        if sizes.into_iter().any(|x| x == 0) || layers > 16 {
            return Err("net: every size must be positive, at most 16 up-sampling layers".into());
        }
        if !self.cell.iter().all(|c| c.is_finite() && *c > 0.0) {
            return Err(format!("net.cell {:?} must be positive", self.cell));
        }
        let nodes: f64 = self
            .base
            .iter()
            .map(|&b| b as f64 * 2f64.powi(layers as i32))
            .product();
        if nodes > 1e9 {
            return Err(format!(
                "net: the refinement field would have {nodes:.3e} nodes (base {:?}, {layers} layers)",
                self.base
            ));
        }
        Ok(())
    }

    /// The number of weights of both networks (what model.safetensors holds).
    pub fn weights(&self) -> f64 {
        let (n, hp, hd) = (
            self.n as f64,
            self.hidden_param as f64,
            self.hidden_defo as f64,
        );
        let cells0: f64 = self.base.iter().map(|&b| b as f64).product();
        let c0 = self.channels[0] as f64;
        let taps = 4f64.powi(self.dim as i32);
        let convs: f64 = self
            .channels
            .windows(2)
            .map(|p| p[0] as f64 * p[1] as f64 * taps + p[1] as f64)
            .sum();
        (n * hp + hp + hp * n + n) + (n * hd + hd + hd * c0 * cells0 + c0 * cells0) + convs
    }

    /// Nodes of the refinement field per axis.
    pub fn defo_dims(&self) -> Vec<usize> {
        let layers = self.channels.len() - 1;
        self.base.iter().map(|&b| b << layers).collect()
    }
}

/// f_p.
#[derive(Debug, Clone)]
pub struct ParamNet {
    l1: Dense,
    l2: Dense,
}

impl ParamNet {
    pub fn new(vm: &VarMap, c: &NetConfig, rng: &mut SplitMix64) -> Result<Self> {
        Ok(ParamNet {
            l1: Dense::new(vm, "param.l1", c.n, c.hidden_param, 1.0, rng)?,
            l2: Dense::new(vm, "param.l2", c.hidden_param, c.n, 0.1, rng)?,
        })
    }

    /// β for α [B, N].
    pub fn forward(&self, alpha: &Tensor) -> Result<Tensor> {
        let h = self.l1.forward(alpha)?.relu()?;
        alpha + self.l2.forward(&h)?
    }

    pub fn vars(&self) -> Vec<Var> {
        [self.l1.vars(), self.l2.vars()].concat()
    }
}

/// f_d.
#[derive(Debug, Clone)]
pub struct DefoNet {
    c: NetConfig,
    l1: Dense,
    l2: Dense,
    convs: Vec<(ConvTranspose, Var, Var)>,
}

impl DefoNet {
    pub fn new(vm: &VarMap, c: &NetConfig, rng: &mut SplitMix64) -> Result<Self> {
        let cells0: usize = c.base.iter().product();
        let l1 = Dense::new(vm, "defo.l1", c.n, c.hidden_defo, 1.0, rng)?;
        let l2 = Dense::new(
            vm,
            "defo.l2",
            c.hidden_defo,
            c.channels[0] * cells0,
            1.0,
            rng,
        )?;
        let mut convs = Vec::new();
        let mut dims = c.base.clone();
        for (k, pair) in c.channels.windows(2).enumerate() {
            let op = ConvTranspose {
                input: dims.clone(),
                c_in: pair[0],
                c_out: pair[1],
                kernel: 4,
                stride: 2,
                padding: 1,
            };
            let last = k + 2 == c.channels.len();
            let taps = 4usize.pow(c.dim as u32);
            // fan-in of one output: C_in · (K/S)^D taps
            let fan = pair[0] * 2usize.pow(c.dim as u32);
            let gain = if last { 0.05 } else { 1.0 };
            let bound = gain * (6.0 / fan as f32).sqrt();
            let w = Var::from_vec(
                uniform(rng, pair[0] * pair[1] * taps, bound),
                (pair[0], pair[1], taps),
                &Device::Cpu,
            )?;
            let b = Var::zeros(pair[1], DType::F32, &Device::Cpu)?;
            register(vm, &format!("defo.conv{k}.weight"), &w);
            register(vm, &format!("defo.conv{k}.bias"), &b);
            dims = op.output();
            convs.push((op, w, b));
        }
        Ok(DefoNet {
            c: c.clone(),
            l1,
            l2,
            convs,
        })
    }

    /// The refinement field for α [B, N]: [B, D, n_{D−1}, …, n_0] in world units.
    pub fn forward(&self, alpha: &Tensor) -> Result<Tensor> {
        let b = alpha.dims()[0];
        let h = self.l1.forward(alpha)?.relu()?;
        let mut x = self.l2.forward(&h)?.relu()?;
        let mut shape = vec![b, self.c.channels[0]];
        shape.extend(self.c.base.iter().rev());
        x = x.reshape(shape)?;
        let n = self.convs.len();
        for (k, (op, w, bias)) in self.convs.iter().enumerate() {
            x = op.apply(&x.contiguous()?, w.as_tensor())?;
            let mut bshape = vec![1, op.c_out];
            bshape.extend(std::iter::repeat_n(1, self.c.dim));
            x = x.broadcast_add(&bias.as_tensor().reshape(bshape)?)?;
            if k + 1 < n {
                x = x.relu()?;
            }
        }
        // cell units → world units, per component
        let mut sshape = vec![1, self.c.dim];
        sshape.extend(std::iter::repeat_n(1, self.c.dim));
        let scale = Tensor::from_vec(self.c.cell.clone(), sshape, &Device::Cpu)?;
        x.broadcast_mul(&scale)
    }

    /// The field of sample `i` of a forward result as grid data (nodes × D, x fastest).
    pub fn grid_data(out: &Tensor, i: usize) -> Result<Vec<f32>> {
        let d = out.dims()[1];
        let sample = out.get(i)?.reshape((d, ()))?.t()?.contiguous()?;
        sample.flatten_all()?.to_vec1::<f32>()
    }

    /// The network for inference in plain Rust ([`DefoInference`]), with the current weights.
    pub fn inference(&self) -> Result<DefoInference> {
        let dense = |l: &Dense| -> Result<DenseRows> {
            let w = l.weight();
            Ok(DenseRows {
                n_in: w.dims()[1],
                w: w.flatten_all()?.to_vec1()?,
                b: l.bias().to_vec1()?,
            })
        };
        let convs = self
            .convs
            .iter()
            .map(|(op, w, b)| {
                Ok((
                    op.prepare(&w.as_tensor().flatten_all()?.to_vec1()?),
                    b.as_tensor().to_vec1()?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DefoInference {
            l1: dense(&self.l1)?,
            l2: dense(&self.l2)?,
            c0: self.c.channels[0],
            convs,
            cell: self.c.cell.clone(),
        })
    }

    pub fn vars(&self) -> Vec<Var> {
        let mut v = [self.l1.vars(), self.l2.vars()].concat();
        for (_, w, b) in &self.convs {
            v.push(w.clone());
            v.push(b.clone());
        }
        v
    }
}

/// A dense layer's weight [n_out, n_in] (rows) and bias, copied out of candle.
#[derive(Debug, Clone)]
struct DenseRows {
    n_in: usize,
    w: Vec<f32>,
    b: Vec<f32>,
}

impl DenseRows {
    /// max(0, W x + b) or W x + b.
    fn apply(&self, x: &[f32], relu: bool) -> Vec<f32> {
        self.w
            .chunks_exact(self.n_in)
            .zip(&self.b)
            .map(|(row, &b)| {
                let y = b + row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>();
                if relu {
                    y.max(0.0)
                } else {
                    y
                }
            })
            .collect()
    }
}

/// [`DefoNet::forward`] for one α without candle, what `generate` runs: the weights copied
/// and the transposed convolutions' plans made once ([`ConvTranspose::prepare`]), activations
/// kept channels last between the layers, so the result comes out in the grid's layout (nodes
/// × D, x fastest) with no transposition. The same operations as the candle graph, in
/// another order of summation (differences of rounding).
#[derive(Debug, Clone)]
pub struct DefoInference {
    l1: DenseRows,
    l2: DenseRows,
    c0: usize,
    convs: Vec<(Scatter, Vec<f32>)>,
    cell: Vec<f32>,
}

impl DefoInference {
    /// w = f_d(α) as grid data (nodes × D, x fastest, world units).
    pub fn forward(&self, alpha: &[f32]) -> Vec<f32> {
        let x = self.l2.apply(&self.l1.apply(alpha, true), true);
        // [C0, nodes] → [nodes, C0]
        let n0 = x.len() / self.c0;
        let mut cur: Vec<f32> = (0..n0 * self.c0)
            .map(|j| x[(j % self.c0) * n0 + j / self.c0])
            .collect();
        let last = self.convs.len() - 1;
        for (k, (plan, bias)) in self.convs.iter().enumerate() {
            let c = plan.conv();
            let nout: usize = c.output().iter().product();
            let mut out = vec![0f32; nout * c.c_out];
            plan.forward_one(&cur, &mut out);
            // + bias, then ReLU between the layers, the cell scale after the last
            out.par_chunks_mut(4096 * c.c_out).for_each(|o| {
                for node in o.chunks_exact_mut(c.c_out) {
                    for (j, (v, &b)) in node.iter_mut().zip(bias).enumerate() {
                        let y = *v + b;
                        *v = if k == last {
                            y * self.cell[j]
                        } else {
                            y.max(0.0)
                        };
                    }
                }
            });
            cur = out;
        }
        cur
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small 4D configuration for three parameters.
    fn small_4d(base: Vec<usize>, channels: Vec<usize>, cell: Vec<f32>) -> NetConfig {
        NetConfig {
            n: 3,
            dim: 4,
            hidden_param: 16,
            hidden_defo: 8,
            base,
            channels,
            cell,
        }
    }

    /// `weights()` counts exactly what the two networks register (the check of model.json
    /// against model.safetensors relies on it), and `check` refuses inconsistent descriptions.
    #[test]
    fn the_weight_count_is_what_the_networks_hold() {
        let c = small_4d(vec![2, 3, 2, 2], vec![5, 3, 4], vec![0.1; 4]);
        let vm = VarMap::new();
        let mut rng = SplitMix64(7);
        ParamNet::new(&vm, &c, &mut rng).unwrap();
        DefoNet::new(&vm, &c, &mut rng).unwrap();
        let held: usize = vm
            .all_vars()
            .iter()
            .map(|v| v.as_tensor().elem_count())
            .sum();
        assert_eq!(c.weights(), held as f64);
        assert!(c.check(4, 3).is_ok());
        assert!(c
            .check(3, 3)
            .unwrap_err()
            .contains("must all be 3-dimensional"));
        assert!(c.check(4, 2).unwrap_err().contains("2 aligned"));
        let bad = small_4d(vec![2, 3, 2, 2], vec![5, 3, 3], vec![0.1; 4]);
        assert!(bad
            .check(4, 3)
            .unwrap_err()
            .contains("the last the dimension 4"));
        let huge = small_4d(
            vec![2, 3, 2, 2],
            vec![5; 18].into_iter().chain([4]).collect(),
            vec![0.1; 4],
        );
        assert!(huge.check(4, 3).is_err());
    }

    /// The plain-Rust inference against the candle graph, with nonzero biases everywhere (the
    /// initial ones are zero) and an α that makes some ReLUs cut.
    #[test]
    fn inference_matches_the_candle_forward() {
        let vm = VarMap::new();
        // hidden channels (6) more than the output's D (4)
        let c = small_4d(vec![2, 3, 2, 2], vec![5, 6, 4], vec![0.1, 0.2, 0.3, 0.4]);
        let mut rng = SplitMix64(7);
        let d = DefoNet::new(&vm, &c, &mut rng).unwrap();
        for v in d.vars() {
            if v.as_tensor().rank() == 1 {
                let n = v.as_tensor().dims()[0];
                let b = Tensor::from_vec(uniform(&mut rng, n, 0.5), n, &Device::Cpu).unwrap();
                v.set(&b).unwrap();
            }
        }
        let alpha = [0.3f32, 0.9, 0.1];
        let a = Tensor::from_vec(alpha.to_vec(), (1, 3), &Device::Cpu).unwrap();
        let want = DefoNet::grid_data(&d.forward(&a).unwrap(), 0).unwrap();
        let got = d.inference().unwrap().forward(&alpha);
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.0);
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((g - w).abs() <= 1e-5 * scale, "value {i}: {g} vs {w}");
        }
    }

    #[test]
    fn networks_have_the_documented_shapes_and_start_at_beta_equals_alpha() {
        let vm = VarMap::new();
        let c = small_4d(vec![2, 2, 3, 2], vec![4, 3, 4], vec![0.1; 4]);
        let mut rng = SplitMix64(1);
        let p = ParamNet::new(&vm, &c, &mut rng).unwrap();
        let d = DefoNet::new(&vm, &c, &mut rng).unwrap();
        let a =
            Tensor::from_vec(vec![0.2f32, 0.5, 0.9, 0.0, 1.0, 0.3], (2, 3), &Device::Cpu).unwrap();
        let beta = p.forward(&a).unwrap().to_vec2::<f32>().unwrap();
        for (row, al) in beta.iter().zip([[0.2, 0.5, 0.9], [0.0, 1.0, 0.3]]) {
            for (b, a) in row.iter().zip(al) {
                assert!((b - a).abs() < 0.3, "{row:?}");
            }
        }
        let w = d.forward(&a).unwrap();
        assert_eq!(w.dims(), &[2, 4, 8, 12, 8, 8]);
        assert_eq!(c.defo_dims(), vec![8, 8, 12, 8]);
        let g = DefoNet::grid_data(&w, 1).unwrap();
        assert_eq!(g.len(), 8 * 8 * 12 * 8 * 4);
        // component k of node 0 of sample 1
        let direct = w
            .get(1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let nodes = 8 * 8 * 12 * 8;
        assert_eq!(g[4 * 5 + 2], direct[2 * nodes + 5]);
        assert_eq!(vm.all_vars().len(), 4 + 4 + 4);
    }
}
