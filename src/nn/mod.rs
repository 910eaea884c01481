//! Neural-network pieces on top of candle that the two methods share: the N-dimensional
//! transposed convolution (a custom op with rayon forward and backward), small dense networks,
//! Adam, and model files (`model.safetensors` + `model.json`).

pub mod convt;
pub mod pointops;

/// For programs running the networks with mimalloc as their global allocator: never purge freed
/// memory (mimalloc's `purge_delay` = −1, `purge_decommits` = 0), so that more of the large
/// activation buffers each op allocates come back from the allocator instead of as fresh pages
/// the kernel must zero (in `cargo bench --bench upsample` the kernel's page clearing fell from
/// 33% to 19% of the samples; in inference alone it is still about a third). Option ids as
/// mimalloc numbers them (`MIMALLOC_VERBOSE=1` lists them in this order).
pub fn keep_freed_memory() {
    const PURGE_DECOMMITS: libmimalloc_sys::mi_option_t = 5;
    const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
    // SAFETY: plain setters of mimalloc's global options; no memory is touched.
    unsafe {
        libmimalloc_sys::mi_option_set(PURGE_DELAY, -1);
        libmimalloc_sys::mi_option_set(PURGE_DECOMMITS, 0);
    }
}

use crate::spatial::SplitMix64;
use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;

/// A fully connected layer y = x Wᵀ + b.
#[derive(Debug, Clone)]
pub struct Dense {
    w: Var,
    b: Var,
}

/// `n` values uniform in [−bound, bound] from a seeded generator.
pub fn uniform(rng: &mut SplitMix64, n: usize, bound: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u = (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
            bound * (2.0 * u - 1.0)
        })
        .collect()
}

/// Puts a variable into the var map under `name` (so that it is saved and loaded with it).
pub fn register(vm: &VarMap, name: &str, var: &Var) {
    vm.data()
        .lock()
        .expect("var map lock")
        .insert(name.to_string(), var.clone());
}

impl Dense {
    /// He-uniform weights (bound √(6 / fan_in)·`gain`), zero bias.
    pub fn new(
        vm: &VarMap,
        name: &str,
        n_in: usize,
        n_out: usize,
        gain: f32,
        rng: &mut SplitMix64,
    ) -> Result<Self> {
        let bound = gain * (6.0 / n_in as f32).sqrt();
        let w = Var::from_vec(
            uniform(rng, n_in * n_out, bound),
            (n_out, n_in),
            &Device::Cpu,
        )?;
        let b = Var::zeros(n_out, DType::F32, &Device::Cpu)?;
        register(vm, &format!("{name}.weight"), &w);
        register(vm, &format!("{name}.bias"), &b);
        Ok(Dense { w, b })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.w.as_tensor().t()?)?
            .broadcast_add(self.b.as_tensor())
    }

    pub fn vars(&self) -> Vec<Var> {
        vec![self.w.clone(), self.b.clone()]
    }

    /// The weight [n_out, n_in].
    pub fn weight(&self) -> &Tensor {
        self.w.as_tensor()
    }

    /// The bias [n_out].
    pub fn bias(&self) -> &Tensor {
        self.b.as_tensor()
    }
}
