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

use crate::nn::convt::ConvTranspose;
use crate::nn::{register, uniform, Dense};
use crate::spatial::SplitMix64;
use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;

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

    pub fn vars(&self) -> Vec<Var> {
        let mut v = [self.l1.vars(), self.l2.vars()].concat();
        for (_, w, b) in &self.convs {
            v.push(w.clone());
            v.push(b.clone());
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn networks_have_the_documented_shapes_and_start_at_beta_equals_alpha() {
        let vm = VarMap::new();
        let c = NetConfig {
            n: 3,
            dim: 4,
            hidden_param: 16,
            hidden_defo: 8,
            base: vec![2, 2, 3, 2],
            channels: vec![4, 3, 4],
            cell: vec![0.1; 4],
        };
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
