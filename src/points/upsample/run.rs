//! pc-upsample over files: `fit` (training on patch batches), `eval` (Table 1 on held-out
//! patches) and `run` (whole sequences through the temporally coherent decomposition).

use super::blend::{spatial_weight, temporal_weight, Blend, Lifetimes, Steady, Transitions};
use super::loss::{patch_loss, LossTerms, LossWeights, Matching};
use super::{Batch, NetConfig, UpsampleNet, Variant};
use crate::io::outputs::StagedDir;
use crate::io::patches::{read_decomposition, read_patch_ids};
use crate::io::patches::{read_patch_batch, write_patch_batch, PatchBatch};
use crate::io::sequence::{is_sequence_file, Meta, Sequence, SequenceWriter};
use crate::io::{self, IoError};
use crate::particles::Particles;
use crate::points::confine::{relax, Confinement};
use crate::points::patch::run::{
    frame_range, read_tracked, DecomposeOptions, PatchesMeta, RunError as PatchRunError,
    PATCHES_META,
};
use crate::points::patch::{Decomposer, Decomposition, Tracked, PAD};
use crate::spatial::shuffled;
use crate::vecn;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const MODEL_JSON: &str = "model.json";
pub const MODEL_WEIGHTS: &str = "model.safetensors";

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Patch(#[from] PatchRunError),
    #[error("{0}")]
    Usage(String),
    #[error("{0}: {1}")]
    Network(String, candle_core::Error),
    /// The work itself failed (e.g. a training whose loss went non-finite).
    #[error("{0}")]
    Failed(String),
}

fn nn_err(what: &str) -> impl Fn(candle_core::Error) -> RunError + '_ {
    move |e| RunError::Network(what.to_string(), e)
}

impl ModelJson {
    /// Values a model cannot work with: non-finite or negative loss weights, a learning rate,
    /// radius or frame time that is not a positive number.
    pub fn check(&self) -> Result<(), String> {
        let w = &self.loss;
        for (name, v) in [
            ("loss.gamma", w.gamma),
            ("loss.mu", w.mu),
            ("loss.nu", w.nu),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("'{name}' is {v}, expected a finite number >= 0"));
            }
        }
        for (name, v) in [
            ("radius", self.radius as f64),
            ("dt", self.dt as f64),
            ("lr", self.lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("'{name}' is {v}, expected a positive number"));
            }
        }
        if !(self.decay.is_finite() && self.decay >= 0.0) {
            return Err(format!(
                "'decay' is {}, expected a finite number >= 0",
                self.decay
            ));
        }
        Ok(())
    }
}

/// One epoch's record in `model.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Epoch {
    pub epoch: usize,
    pub step: usize,
    /// Mean training terms over the epoch's batches.
    pub train: LossTerms,
    pub val: Option<LossTerms>,
    pub seconds: f64,
}

/// `model.json`: everything inference needs besides the weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelJson {
    pub format: String,
    pub version: String,
    pub net: NetConfig,
    pub loss: LossWeights,
    /// Patch radius R (world units) of the training data.
    pub radius: f32,
    /// The input particle spacing s of the training data (None: not recorded). `run` scales
    /// R (and the velocity features) to a sequence of another spacing, keeping R/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<f32>,
    /// Where a shipped model came from: data, settings, held-out figures (free-form).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<serde_json::Value>,
    /// Frame interval of the training data's velocity normalisation.
    pub dt: f32,
    pub n_max: usize,
    pub seed: u64,
    pub lr: f64,
    pub decay: f64,
    pub batch: usize,
    pub steps: usize,
    pub history: Vec<Epoch>,
}

/// A network with its variables and description.
pub struct Model {
    pub json: ModelJson,
    pub varmap: VarMap,
    pub net: UpsampleNet,
}

impl Model {
    pub fn new(json: ModelJson) -> Result<Self, RunError> {
        let varmap = VarMap::new();
        let net = UpsampleNet::new(&varmap, &json.net, json.seed).map_err(nn_err("network"))?;
        Ok(Model { json, varmap, net })
    }

    pub fn load(dir: &Path) -> Result<Self, RunError> {
        let mj = dir.join(MODEL_JSON);
        // another tool's or kind's model is refused there, naming it
        let json: ModelJson = io::read_model_json(&mj, "pc-upsample")?;
        json.net.validate().map_err(|e| IoError::format(&mj, e))?;
        json.check().map_err(|e| IoError::format(&mj, e))?;
        let wpath = dir.join(MODEL_WEIGHTS);
        io::check_weights_size(&wpath, json.net.weights(), &mj)?;
        let mut m = Model::new(json)?;
        io::load_weights(&mut m.varmap, &wpath)?;
        // a non-finite weight would make every later number NaN (and the EMD loop on NaN points)
        let vars = m.varmap.data().lock().expect("varmap lock").clone();
        let mut names: Vec<&String> = vars.keys().collect();
        names.sort();
        for name in names {
            let v: Vec<f32> = vars[name]
                .as_tensor()
                .flatten_all()
                .and_then(|t| t.to_vec1())
                .map_err(nn_err("reading the weights"))?;
            if v.iter().any(|x| !x.is_finite()) {
                return Err(IoError::format(
                    &wpath,
                    format!("weight '{name}' holds NaN or infinity: the model is unusable"),
                )
                .into());
            }
        }
        Ok(m)
    }

    /// Writes the model directory (weights through a temporary name).
    pub fn save(&self, dir: &Path) -> Result<(), RunError> {
        io::create_dir_all(dir)?;
        io::save_weights(&self.varmap, &dir.join(MODEL_WEIGHTS))?;
        io::write_json(&dir.join(MODEL_JSON), &self.json).map_err(RunError::from)
    }

    /// The network on P patches `x` [P, k_max, F]: the batch (with its grouping) and the
    /// generated points [Σ r·k_p, D].
    pub fn forward(&self, x: Vec<f32>) -> Result<(Batch, Tensor), RunError> {
        let n = &self.json.net;
        n.check_memory(x.len() / (n.k_max * n.features).max(1), false)
            .map_err(RunError::Usage)?;
        let b = Batch::new(n, x);
        let y = self.net.forward(&b).map_err(nn_err("forward pass"))?;
        Ok((b, y))
    }
}

/// Settings of `fit`.
#[derive(Debug, Clone)]
pub struct FitOptions {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// lr_t = lr / (1 + decay·t) (the original's Keras decay).
    pub decay: f64,
    pub factor: Option<usize>,
    pub variant: Variant,
    /// γ, μ (default by dimension: 10 in 2D, 5 in 3D) and ν (0.001).
    pub gamma: Option<f32>,
    pub mu: Option<f32>,
    pub nu: f32,
    pub matching: Matching,
    /// Multiplies every layer width (1: appendix B).
    /// Layer widths × this (None: 1, appendix B's; on --resume, the model's).
    pub width_scale: Option<f32>,
    pub max_steps: Option<usize>,
    pub seed: u64,
    pub resume: bool,
    pub val: Option<PathBuf>,
}

/// What `fit` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitSummary {
    pub patches: usize,
    pub validation: usize,
    pub epochs: usize,
    pub steps: usize,
    pub parameters: usize,
    pub train: Option<LossTerms>,
    pub val: Option<LossTerms>,
    pub seconds: f64,
    pub seconds_per_step: f64,
}

fn check_batch(path: &Path, b: &PatchBatch, net: Option<&NetConfig>) -> Result<(), RunError> {
    if b.is_empty() {
        return Err(IoError::format(path, "no patches").into());
    }
    if b.frames != 3 {
        return Err(IoError::format(
            path,
            format!(
                "{} frames per patch; training and evaluation need t − 1, t, t + 1",
                b.frames
            ),
        )
        .into());
    }
    if let Some(c) = net {
        if (b.dim, b.features, b.k_max) != (c.dim, c.features, c.k_max) {
            return Err(IoError::format(
                path,
                format!(
                    "patches of {}D with {} features and k_max {}, the model has {}D, {}, {}",
                    b.dim, b.features, b.k_max, c.dim, c.features, c.k_max
                ),
            )
            .into());
        }
    }
    Ok(())
}

/// The loss terms of patches `idx` of `pb` (frames t − 1, t, t + 1 each) and, with `grad`,
/// dL/dỹ of their mean as a tensor shaped like the output.
fn batch_losses(
    m: &Model,
    pb: &PatchBatch,
    idx: &[usize],
    w: &LossWeights,
    grad: bool,
) -> Result<(Vec<LossTerms>, Tensor, Option<Tensor>), RunError> {
    let stride = 3 * pb.k_max * pb.features;
    let mut x = Vec::with_capacity(idx.len() * stride);
    for &b in idx {
        x.extend_from_slice(&pb.x[b * stride..(b + 1) * stride]);
    }
    let (batch, y) = m.forward(x)?;
    let yv: Vec<f32> = y
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .map_err(nn_err("forward pass"))?;
    let (terms, g) = match pb.dim {
        2 => losses_dim::<2>(m, pb, idx, &batch, &yv, w, grad),
        _ => losses_dim::<3>(m, pb, idx, &batch, &yv, w, grad),
    };
    let g = g
        .map(|g| Tensor::from_vec(g, y.shape(), &Device::Cpu))
        .transpose()
        .map_err(nn_err("loss gradient"))?;
    Ok((terms, y, g))
}

#[allow(clippy::type_complexity)]
fn losses_dim<const D: usize>(
    m: &Model,
    pb: &PatchBatch,
    idx: &[usize],
    batch: &Batch,
    y: &[f32],
    w: &LossWeights,
    grad: bool,
) -> (Vec<LossTerms>, Option<Vec<f32>>) {
    let r = m.json.net.r;
    let pts: &[[f32; D]] = bytemuck::cast_slice(y);
    let plan = &batch.plan;
    let per: Vec<(LossTerms, [Vec<[f32; D]>; 3])> = idx
        .par_iter()
        .enumerate()
        .map(|(bi, &b)| {
            let range = |f: usize| {
                let p = 3 * bi + f;
                plan.points[p] * r..plan.points[p + 1] * r
            };
            let gen: [&[[f32; D]]; 3] = std::array::from_fn(|f| &pts[range(f)]);
            let tgt_rows: [&[[f32; D]]; 3] = std::array::from_fn(|f| {
                let o = (b * 3 + f) * pb.n_max * D;
                let n = pb.n[b * 3 + f] as usize;
                bytemuck::cast_slice(&pb.y[o..o + n * D])
            });
            let mut g: [Vec<[f32; D]>; 3] = std::array::from_fn(|f| vec![[0f32; D]; gen[f].len()]);
            let t = if grad {
                let [g0, g1, g2] = &mut g;
                patch_loss(gen, tgt_rows, r, w, Some([g0, g1, g2]))
            } else {
                patch_loss(gen, tgt_rows, r, w, None)
            };
            (t, g)
        })
        .collect();
    // Table 1's L_N values match ((ñ − n)/n_max)² (0.33 for a fixed n_max output, 1e-3 for ñ = r·k)
    let norm = 1.0 / (pb.n_max as f64).powi(2);
    let terms = per
        .iter()
        .map(|p| LossTerms {
            l_n: p.0.l_n * norm,
            ..p.0
        })
        .collect();
    let g = grad.then(|| {
        let scale = 1.0 / idx.len() as f32;
        let mut out = vec![0f32; y.len()];
        for (bi, (_, g)) in per.iter().enumerate() {
            for (f, gf) in g.iter().enumerate() {
                let p = 3 * bi + f;
                let start = plan.points[p] * r * D;
                for (i, v) in gf.iter().enumerate() {
                    for a in 0..D {
                        out[start + i * D + a] = scale * v[a];
                    }
                }
            }
        }
        out
    });
    (terms, g)
}

/// Mean loss terms over all patches of `pb`, in batches of `batch`; L_S always by a bijective
/// EMD ([`Matching::Eval`], so that variants trained with approxmatch compare fairly).
pub fn evaluate(m: &Model, pb: &PatchBatch, batch: usize) -> Result<LossTerms, RunError> {
    let mut w = m.json.loss;
    w.matching = Matching::Eval;
    let all: Vec<usize> = (0..pb.len()).collect();
    let mut terms = Vec::new();
    for chunk in all.chunks(batch.max(1)) {
        terms.extend(batch_losses(m, pb, chunk, &w, false)?.0);
    }
    Ok(LossTerms::mean(&terms))
}

/// The network's outputs on every patch of `pb` as a generated patch batch: `y` [B, T, r·k_max, D]
/// (−2 beyond each ñ), `n` = ñ, `source` the input row each output came from (eval-metrics
/// `temporal` reads it).
pub fn generate_batch(m: &Model, pb: &PatchBatch, batch: usize) -> Result<PatchBatch, RunError> {
    let (r, d, t) = (m.json.net.r, pb.dim, pb.frames);
    let n_max = r * pb.k_max;
    let stride = t * pb.k_max * pb.features;
    let mut out = PatchBatch {
        n_max,
        y: vec![PAD; pb.len() * t * n_max * d],
        n: vec![0; pb.len() * t],
        source: Some(vec![-1; pb.len() * t * n_max]),
        ..pb.clone()
    };
    let all: Vec<usize> = (0..pb.len()).collect();
    for chunk in all.chunks(batch.max(1)) {
        let x = pb.x[chunk[0] * stride..(chunk[chunk.len() - 1] + 1) * stride].to_vec();
        let (b, y) = m.forward(x)?;
        let y: Vec<f32> = y
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(nn_err("forward pass"))?;
        let src = out.source.as_mut().expect("source");
        for p in 0..b.plan.patches {
            let pf = chunk[0] * t + p; // patch-frame index in the whole batch
            let rows = &b.plan.rows[b.plan.points[p]..b.plan.points[p + 1]];
            out.n[pf] = (rows.len() * r) as i32;
            for (q, &row) in rows.iter().enumerate() {
                let local = row as usize - p * pb.k_max;
                for g in 0..r {
                    let o = q * r + g;
                    let from = ((b.plan.points[p] + q) * r + g) * d;
                    let to = (pf * n_max + o) * d;
                    out.y[to..to + d].copy_from_slice(&y[from..from + d]);
                    src[pf * n_max + o] = local as i64;
                }
            }
        }
    }
    Ok(out)
}

fn loss_weights(dim: usize, o: &FitOptions) -> LossWeights {
    let def = if dim == 2 { 10.0 } else { 5.0 };
    let full = o.variant == Variant::Full;
    LossWeights {
        gamma: o.gamma.unwrap_or(def),
        mu: o.mu.unwrap_or(def),
        nu: o.nu,
        temporal: full,
        mingling: full,
        matching: o.matching,
    }
}

/// Adam with the learning-rate decay lr_t = lr / (1 + decay·t).
pub struct Trainer {
    opt: AdamW,
    lr: f64,
    decay: f64,
}

impl Trainer {
    pub fn new(m: &Model, lr: f64, decay: f64) -> Result<Self, RunError> {
        let opt = AdamW::new(
            m.varmap.all_vars(),
            ParamsAdamW {
                lr,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .map_err(nn_err("optimiser"))?;
        Ok(Trainer { opt, lr, decay })
    }

    /// One step on patches `idx` of `pb`: forward on frames t − 1, t, t + 1 (Siamese, one batch),
    /// the losses and dL/dỹ in Rust, backward through the surrogate Σ ỹ·dL/dỹ, Adam. Returns the
    /// patches' loss terms.
    pub fn step(
        &mut self,
        m: &mut Model,
        pb: &PatchBatch,
        idx: &[usize],
    ) -> Result<Vec<LossTerms>, RunError> {
        self.opt
            .set_learning_rate(self.lr / (1.0 + self.decay * m.json.steps as f64));
        let w = m.json.loss;
        let (t, y, g) = batch_losses(m, pb, idx, &w, true)?;
        let g = g.expect("gradient requested");
        let grads = (y * g)
            .and_then(|s| s.sum_all())
            .and_then(|s| s.backward())
            .map_err(nn_err("backward pass"))?;
        self.opt.step(&grads).map_err(nn_err("optimiser step"))?;
        m.json.steps += 1;
        Ok(t)
    }
}

/// `steps` training steps over shuffled batches of `batch` patches (for tests and benchmarks).
pub fn train_steps(
    m: &mut Model,
    pb: &PatchBatch,
    steps: usize,
    batch: usize,
    lr: f64,
) -> Result<Vec<LossTerms>, RunError> {
    let mut tr = Trainer::new(m, lr, 0.0)?;
    let mut out = Vec::new();
    let mut epoch = 0u64;
    while out.len() < steps {
        let order = shuffled(pb.len(), m.json.seed ^ epoch);
        for chunk in order.chunks(batch.max(1)) {
            if out.len() >= steps {
                break;
            }
            out.push(LossTerms::mean(&tr.step(m, pb, chunk)?));
        }
        epoch += 1;
    }
    Ok(out)
}

/// `fit PAIRS [--val VAL] -o MODEL`.
/// Trains on the patches of `pairs` (one or more batches, concatenated in order).
pub fn fit(pairs: &[PathBuf], out: &Path, o: &FitOptions) -> Result<FitSummary, RunError> {
    let clock = Instant::now();
    if o.epochs == 0 || o.batch == 0 {
        return Err(RunError::Usage(
            "--epochs and --batch must be positive".into(),
        ));
    }
    let finite_nonneg = |v: Option<f32>| v.is_none_or(|x| x.is_finite() && x >= 0.0);
    let positive = |v: f64| v > 0.0 && v.is_finite();
    let settings_ok = positive(o.lr)
        && o.decay >= 0.0
        && o.decay.is_finite()
        && o.width_scale.is_none_or(|w| positive(w as f64))
        && o.factor != Some(0);
    if !settings_ok {
        return Err(RunError::Usage(
            "--lr and --width-scale must be positive numbers, --decay a non-negative one, \
             --factor at least 1"
                .into(),
        ));
    }
    if !(finite_nonneg(o.gamma) && finite_nonneg(o.mu) && finite_nonneg(Some(o.nu))) {
        return Err(RunError::Usage(
            "--gamma, --mu and --nu must be finite numbers >= 0".into(),
        ));
    }
    let pb = crate::io::patches::read_patch_batches(pairs)?;
    let pairs = pairs.first().expect("a batch was read").as_path();
    check_batch(pairs, &pb, None)?;
    let resume = o.resume && out.join(MODEL_JSON).is_file();
    let mut model = if resume {
        let m = Model::load(out)?;
        check_batch(pairs, &pb, Some(&m.json.net))?;
        // the architecture is the model's: a flag that asks for another one is an error
        let n = &m.json.net;
        if let Some(s) = o.width_scale {
            let asked = NetConfig::paper(n.dim, n.features, n.k_max, n.r, n.variant).scaled(s);
            if asked != *n {
                return Err(RunError::Usage(format!(
                    "{}: the model to resume was not made with --width-scale {s}; leave the \
                     flag out to continue it, or start a new model",
                    out.display()
                )));
            }
        }
        if o.factor.is_some_and(|r| r != n.r) {
            return Err(RunError::Usage(format!(
                "{}: the model to resume has r = {}; --factor cannot change it",
                out.display(),
                n.r
            )));
        }
        m
    } else {
        let r = o
            .factor
            .unwrap_or(((pb.n_max as f64 / pb.k_max as f64).round() as usize).max(1));
        let net = NetConfig::paper(pb.dim, pb.features, pb.k_max, r, o.variant)
            .scaled(o.width_scale.unwrap_or(1.0));
        net.validate().map_err(RunError::Usage)?;
        // a step runs frames t − 1, t, t + 1 of every patch of the batch through the network
        net.check_memory(3 * o.batch, true)
            .map_err(RunError::Usage)?;
        Model::new(ModelJson {
            format: "pc-upsample".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            net,
            loss: loss_weights(pb.dim, o),
            radius: pb.radius.first().copied().unwrap_or(1.0),
            spacing: pb.spacing,
            provenance: None,
            dt: pb.dt,
            n_max: pb.n_max,
            seed: o.seed,
            lr: o.lr,
            decay: o.decay,
            batch: o.batch,
            steps: 0,
            history: Vec::new(),
        })?
    };
    let val = match &o.val {
        Some(p) => {
            let v = read_patch_batch(p)?;
            check_batch(p, &v, Some(&model.json.net))?;
            Some(v)
        }
        None => None,
    };
    let vars = model.varmap.all_vars();
    let parameters: usize = vars.iter().map(|v| v.elem_count()).sum();
    let mut trainer = Trainer::new(&model, o.lr, o.decay)?;
    let first = model.json.history.last().map_or(0, |e| e.epoch + 1);
    let per_epoch = pb.len().div_ceil(o.batch);
    let total = (o.epochs.saturating_sub(first) * per_epoch).min(o.max_steps.unwrap_or(usize::MAX));
    let bar = crate::cli::progress(total as u64, "steps");
    let mut done = 0usize;
    let step_clock = Instant::now();
    for epoch in first..o.epochs {
        let t0 = Instant::now();
        let order = shuffled(pb.len(), o.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9));
        let mut terms = Vec::new();
        for chunk in order.chunks(o.batch) {
            if done >= total {
                break;
            }
            let t = trainer.step(&mut model, &pb, chunk)?;
            let mean = LossTerms::mean(&t);
            if !mean.total.is_finite() {
                bar.finish_and_clear();
                let kept = match model.json.history.last() {
                    Some(e) => format!(
                        "{} keeps the checkpoint of epoch {}",
                        out.display(),
                        e.epoch
                    ),
                    None => "no checkpoint was written".to_string(),
                };
                return Err(RunError::Failed(format!(
                    "training diverged at epoch {epoch}, step {}: the loss is {} ({kept}); \
                     lower --lr",
                    model.json.steps, mean.total
                )));
            }
            bar.set_message(format!(
                "epoch {epoch} L {:.4} (L_S {:.4} L_EV {:.2e} L_EA {:.2e} L_M {:.2})",
                mean.total, mean.l_s, mean.l_ev, mean.l_ea, mean.l_m
            ));
            bar.inc(1);
            terms.extend(t);
            done += 1;
        }
        if terms.is_empty() {
            break;
        }
        let v = val
            .as_ref()
            .map(|v| evaluate(&model, v, o.batch.max(8)))
            .transpose()?;
        model.json.history.push(Epoch {
            epoch,
            step: model.json.steps,
            train: LossTerms::mean(&terms),
            val: v,
            seconds: t0.elapsed().as_secs_f64(),
        });
        model.save(out)?;
        if done >= total {
            break;
        }
    }
    bar.finish_and_clear();
    if model.json.history.is_empty() {
        model.save(out)?;
    }
    let last = model.json.history.last();
    Ok(FitSummary {
        patches: pb.len(),
        validation: val.as_ref().map_or(0, |v| v.len()),
        epochs: last.map_or(0, |e| e.epoch + 1),
        steps: model.json.steps,
        parameters,
        train: last.map(|e| e.train),
        val: last.and_then(|e| e.val),
        seconds: clock.elapsed().as_secs_f64(),
        seconds_per_step: step_clock.elapsed().as_secs_f64() / done.max(1) as f64,
    })
}

/// The training history of a model as per-epoch curves for [`crate::metrics::plot::curves`]:
/// epochs, then the training loss and the validation L_S, L_EV, L_EA and L_M (NaN where an epoch
/// had no validation).
pub fn history_curves(json: &ModelJson) -> (Vec<f64>, Vec<(String, Vec<f64>)>) {
    let h = &json.history;
    let x = h.iter().map(|e| (e.epoch + 1) as f64).collect();
    let val = |f: fn(&LossTerms) -> f64| -> Vec<f64> {
        h.iter()
            .map(|e| e.val.as_ref().map_or(f64::NAN, f))
            .collect()
    };
    let series = vec![
        (
            "training L".to_string(),
            h.iter().map(|e| e.train.total).collect(),
        ),
        ("validation L_S".to_string(), val(|t| t.l_s)),
        ("validation L_EV".to_string(), val(|t| t.l_ev)),
        ("validation L_EA".to_string(), val(|t| t.l_ea)),
        ("validation L_M".to_string(), val(|t| t.l_m)),
    ];
    (x, series)
}

/// What `eval` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub patches: usize,
    pub variant: Variant,
    pub terms: LossTerms,
}

/// `eval --model M PAIRS [--save GEN] [--plot PNG]`: Table 1's terms on held-out patches; with
/// `save`, the generated patches too ([`generate_batch`]); with `plot`, the model's training
/// curves ([`history_curves`]).
pub fn eval(
    model: &Path,
    pairs: &Path,
    batch: usize,
    save: Option<&Path>,
    plot: Option<&Path>,
) -> Result<EvalReport, RunError> {
    let m = Model::load(model)?;
    let pb = read_patch_batch(pairs)?;
    check_batch(pairs, &pb, Some(&m.json.net))?;
    if let Some(path) = save {
        write_patch_batch(path, &generate_batch(&m, &pb, batch)?)?;
    }
    if let Some(path) = plot {
        let (x, series) = history_curves(&m.json);
        if x.is_empty() {
            return Err(RunError::Usage(format!(
                "{}: the model has no training history to plot",
                model.display()
            )));
        }
        let variant = match m.json.net.variant {
            Variant::Full => "full",
            Variant::PreviousWork => "previous work",
        };
        let title = format!("pc-upsample training ({variant}, {})", model.display());
        let img = crate::metrics::plot::curves(&title, "epoch", &x, &series)
            .map_err(|e| IoError::format(path, format!("cannot draw the plot: {e}")))?;
        io::write_png(path, img.width, img.height, &img.rgb)?;
    }
    Ok(EvalReport {
        patches: pb.len(),
        variant: m.json.net.variant,
        terms: evaluate(&m, &pb, batch)?,
    })
}

/// Settings of `run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub decompose: DecomposeOptions,
    /// The decomposition of the whole sequence, written by `pc-patch decompose`, instead of one
    /// computed over the frames this run reads (`decompose`'s patch settings are then unused).
    pub patches: Option<PathBuf>,
    /// One part of a run split by frames (needs `patches`): the frames are written into the
    /// output beside other parts' under the decomposition's frame numbers, each as it is done;
    /// meta.json and frames.pvd describe the whole sequence, as one process would write them.
    pub part: bool,
    /// Patches per network call.
    pub batch: usize,
    /// Sweeps of [`crate::points::confine::relax`] per output frame (0: none).
    pub relax_iters: usize,
    /// Its distance in output spacings.
    pub relax_dist: f32,
    pub vtk: bool,
    pub ply: Option<crate::io::ply::PlyEncoding>,
    /// How points are handed between patches ([`super::blend`]).
    pub transitions: Transitions,
    /// Frames over which a patch fades in after its birth and out before its death (seamless
    /// transitions; 0: at once).
    pub fade: usize,
    /// Steady outputs ([`super::blend::Steady`]): the distance, in output spacings, within
    /// which an output point follows the liquid instead of the network's answer (0: off).
    pub steady: f32,
    /// The fraction of the excess beyond `steady` followed per frame.
    pub steady_rate: f32,
    /// The longest correction toward the network's answer per frame, in output spacings.
    pub steady_step: f32,
}

/// What `run` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    pub frames: usize,
    pub input_points: usize,
    pub output_points: usize,
    pub mean_patches: f64,
    /// Input points no patch generated from (surface-only interior, or cut from a full patch):
    /// replaced by a regular sub-cell pattern of r points (r = m^D) or passed through.
    pub passed_through: usize,
    /// Output points of the network's answer that left the tank or entered an obstacle
    /// (meta.json's domain and `scene.obstacles`) and were projected back, half an output
    /// spacing inside, before the steady filter (points it carries out are projected too).
    pub projected: usize,
    /// Output points the relaxation moved apart from a neighbour closer than `relax_dist`
    /// output spacings (summed over frames).
    pub relaxed: usize,
    pub truncated_patches: usize,
    /// The patch radius used (world units) and the model's scale to the sequence (its spacing
    /// over the training data's; 1 for a model that does not record it).
    pub radius: f32,
    pub model_scale: f64,
    /// Output points (summed over frames) that stayed where the liquid carried them, within
    /// `steady` output spacings of the network's answer.
    pub held: usize,
    pub seconds: f64,
    /// Of which: the network.
    pub network_seconds: f64,
    /// Generated points per second of network time.
    pub points_per_second: f64,
}

/// The spacings a model that records its training spacing s_m is applied at: a sequence of
/// spacing s gets patches of radius R·s/s_m (the same number of particles as in training) when
/// s/s_m lies in this range (where the shipped model was measured), and is refused outside it
/// unless the radius is given (docs/pc-upsample.md, "The shipped model").
pub const SCALE_RANGE: (f64, f64) = (0.25, 8.0);

/// How far (relative) an explicit patch radius, in input spacings, may differ from the one the
/// model was trained with.
const RADIUS_TOLERANCE: f64 = 0.25;

/// How a model's patches fit a sequence of input spacing `spacing`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchScale {
    /// λ = s / s_m (1 for a model that does not record s_m).
    pub scale: f64,
    /// Patch radius R (world units): `radius` when given, else the model's R·λ.
    pub radius: f32,
    /// Frame interval of the velocity features (v − v_c)·Δt/R: the model's Δt·√λ, so that a
    /// Froude-similar flow (velocities ∝ √λ) gives the features of training.
    pub dt: f32,
}

/// The patch radius and velocity normalisation of model `m` on a sequence of input spacing
/// `spacing` (`seq` names it in errors), with an explicit radius `radius` (--radius, or that of
/// a decomposition read from a file) checked against the model's radius in input spacings.
pub fn patch_scale(
    m: &ModelJson,
    seq: &Path,
    spacing: f64,
    radius: Option<f32>,
) -> Result<PatchScale, RunError> {
    let Some(sm) = m.spacing else {
        return Ok(PatchScale {
            scale: 1.0,
            radius: radius.unwrap_or(m.radius),
            dt: m.dt,
        });
    };
    // the f32s as the decimals model.json holds (0.005715, not 0.0057149999...)
    let wide = |x: f32| -> f64 { x.to_string().parse().unwrap_or(f64::from(x)) };
    let lambda = spacing / wide(sm);
    let cells = wide(m.radius) / wide(sm);
    if radius.is_none() && !(SCALE_RANGE.0..=SCALE_RANGE.1).contains(&lambda) {
        return Err(RunError::Usage(format!(
            "{}: particle spacing {} is {lambda:.3} times the model's training spacing {sm}, \
             outside the range it was checked in ({}-{}x); train a model at this spacing, or \
             give --radius {:.4} ({cells:.2} input spacings) to apply it anyway",
            seq.display(),
            spacing as f32,
            SCALE_RANGE.0,
            SCALE_RANGE.1,
            cells * spacing
        )));
    }
    if let Some(r) = radius {
        let got = f64::from(r) / spacing;
        if (got / cells - 1.0).abs() > RADIUS_TOLERANCE {
            return Err(RunError::Usage(format!(
                "{}: a patch radius of {r} is {got:.2} input spacings of this sequence; the \
                 network was trained on patches of {cells:.2} (give about {:.4}, or leave the \
                 radius to the model)",
                seq.display(),
                cells * spacing
            )));
        }
    }
    Ok(PatchScale {
        scale: lambda,
        radius: radius.unwrap_or((wide(m.radius) * lambda) as f32),
        dt: (f64::from(m.dt) * lambda.sqrt()) as f32,
    })
}

/// The model and the low-res sequence it is applied to, of the same dimension.
fn open_model_and_sequence(model: &Path, lo: &Path) -> Result<(Model, Sequence), RunError> {
    let m = Model::load(model)?;
    let seq = Sequence::open(lo)?;
    if seq.meta().dim != m.json.net.dim {
        return Err(RunError::Usage(format!(
            "{}: a {}D sequence, the model is {}D",
            lo.display(),
            seq.meta().dim,
            m.json.net.dim
        )));
    }
    Ok((m, seq))
}

/// Writes the members `rows` of a patch centred on (c, vc) into its k_max input rows `x` as
/// training normalised them: position (p − c)/R, velocity (v − vc)·dt/R when the model has
/// velocity features, other features zero.
fn fill_patch_rows<const D: usize>(
    x: &mut [f32],
    f: usize,
    fr: &crate::points::patch::Tracked<D>,
    rows: impl Iterator<Item = usize>,
    (c, vc): ([f32; D], [f32; D]),
    radius: f32,
    dt: f32,
) {
    let inv_r = 1.0 / radius;
    for (row, j) in rows.enumerate() {
        let o = row * f;
        x[o..o + D].copy_from_slice(&vecn::scale(vecn::sub(fr.pos[j], c), inv_r));
        x[o + D..o + f].fill(0.0);
        if f >= 2 * D {
            x[o + D..o + 2 * D].copy_from_slice(&vecn::scale(vecn::sub(fr.vel[j], vc), dt * inv_r));
        }
    }
}

/// `run --model M LOWRES -o OUT`.
pub fn run(model: &Path, lo: &Path, out: &Path, o: &RunOptions) -> Result<RunSummary, RunError> {
    let (m, seq) = open_model_and_sequence(model, lo)?;
    // the frame selection is checked before anything is written: an empty one is a usage error
    match o.patches.as_deref() {
        Some(p) => ReadPatches::open(p, &seq, m.json.net.dim)?.select(o.decompose.frames)?,
        None => frame_range(&seq, o.decompose.frames)?,
    };
    if o.part {
        if o.patches.is_none() {
            return Err(RunError::Usage(
                "--part needs --patches: every part must use the decomposition of the whole \
                 sequence (pc-patch decompose), or the parts' patches would not join up"
                    .into(),
            ));
        }
        // each frame lands atomically beside the other parts' frames; a failed part leaves the
        // frames it finished, to be rerun
        io::create_dir_all(out)?;
        return match m.json.net.dim {
            2 => run_dim::<2>(&m, model, &seq, out, o),
            _ => run_dim::<3>(&m, model, &seq, out, o),
        };
    }
    // built beside `out` and moved into it once complete: a run that fails part-way leaves an
    // earlier run's frames as they were (and no frames.pvd a Makefile would take for a finished
    // stage); on success the earlier run's extra frames go
    let staged = StagedDir::create(out)?;
    let s = match m.json.net.dim {
        2 => run_dim::<2>(&m, model, &seq, staged.path(), o),
        _ => run_dim::<3>(&m, model, &seq, staged.path(), o),
    }?;
    staged.commit(is_sequence_file)?;
    Ok(s)
}

/// Input spacings from every input point beyond which a carried output point has left the
/// liquid (the network's answers lie within about 1.5 of an input point; docs/pc-upsample.md).
const STEADY_LEASH: f32 = 1.25;

/// Frames a `--part` runs before its own to warm the steady filter up.
pub const STEADY_WARMUP: usize = 12;

/// The r points standing for an input point no patch covered: a regular m^D sub-cell pattern
/// around it (spacing s/m) when r = m^D, else the point itself.
fn sub_cells<const D: usize>(p: [f32; D], s: f32, r: usize) -> Vec<[f32; D]> {
    let m = (r as f64).powf(1.0 / D as f64).round() as usize;
    if m.pow(D as u32) != r || m < 2 {
        return vec![p];
    }
    (0..r)
        .map(|mut c| {
            std::array::from_fn(|a| {
                let j = c % m;
                c /= m;
                p[a] + s * ((j as f32 + 0.5) / m as f32 - 0.5)
            })
        })
        .collect()
}

/// The frames a decomposition directory holds, checked against the sequence it is used with.
struct ReadPatches {
    dir: PathBuf,
    meta: PatchesMeta,
}

impl ReadPatches {
    fn open(dir: &Path, seq: &Sequence, dim: usize) -> Result<Self, RunError> {
        let path = dir.join(PATCHES_META);
        let meta: PatchesMeta = io::read_json(&path)?;
        let bad = |m: String| -> Result<Self, RunError> { Err(IoError::format(&path, m).into()) };
        if meta.dim != dim {
            return bad(format!(
                "a {}D decomposition, the sequence {} is {dim}D",
                meta.dim,
                seq.dir().display()
            ));
        }
        if !(meta.radius.is_finite() && meta.radius > 0.0) {
            return bad(format!("radius {} is not a positive number", meta.radius));
        }
        if meta.frames.is_empty() || !meta.frames.windows(2).all(|w| w[0] < w[1]) {
            return bad("'frames' must list increasing frame numbers".into());
        }
        if let Some(&last) = meta.frames.last().filter(|&&l| l >= seq.len()) {
            return bad(format!(
                "covers frame {last}, but {} has {} frames: a decomposition of another sequence?",
                seq.dir().display(),
                seq.len()
            ));
        }
        Ok(ReadPatches {
            dir: dir.to_path_buf(),
            meta,
        })
    }

    /// The decomposition's files (0-based) whose frames lie in `--frames A:B` (with a
    /// decomposition the step is its own); none is a usage error.
    fn select(&self, (a, b, s): (usize, Option<usize>, usize)) -> Result<Vec<usize>, RunError> {
        if s != 1 {
            return Err(RunError::Usage(format!(
                "--frames {a}:…:{s}: with --patches the frame step is the decomposition's \
                 (pc-patch decompose --frames); choose a range A:B"
            )));
        }
        let b = b.unwrap_or(usize::MAX);
        let files: Vec<usize> = (0..self.meta.frames.len())
            .filter(|&k| (a..b).contains(&self.meta.frames[k]))
            .collect();
        if files.is_empty() {
            return Err(RunError::Usage(format!(
                "--frames: no frame of the range is in the decomposition {} (frames {}..={})",
                self.dir.display(),
                self.meta.frames[0],
                self.meta.frames[self.meta.frames.len() - 1]
            )));
        }
        Ok(files)
    }

    /// The frame step of the decomposition (1 when it has one frame).
    fn step(&self) -> usize {
        self.meta
            .frames
            .get(1)
            .map_or(1, |&b| b - self.meta.frames[0])
    }

    /// The patch ids of every frame of the decomposition (for the temporal fade).
    fn lifetimes(&self) -> Result<Lifetimes, RunError> {
        let ids = (0..self.meta.frames.len())
            .map(|k| read_patch_ids(&self.dir.join(format!("patches_{k:05}.npz"))))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Lifetimes::new(ids))
    }

    fn read<const D: usize>(&self, k: usize, points: usize) -> Result<Decomposition<D>, RunError> {
        let path = self.dir.join(format!("patches_{k:05}.npz"));
        Ok(read_decomposition::<D>(&path, points)?.0)
    }
}

/// What a run does, resolved (paths absolute, through links), for meta.json's `settings`: the
/// parts of a split run are compared by these, not by their command lines.
fn run_settings(
    model: &Path,
    seq: &Sequence,
    o: &RunOptions,
) -> serde_json::Map<String, serde_json::Value> {
    let abs = |p: &Path| {
        std::fs::canonicalize(p)
            .unwrap_or_else(|_| p.to_path_buf())
            .display()
            .to_string()
    };
    let d = &o.decompose;
    let mut s = serde_json::Map::new();
    let mut put = |k: &str, v: serde_json::Value| {
        s.insert(k.to_string(), v);
    };
    put("model", abs(model).into());
    put("input", abs(seq.dir()).into());
    match &o.patches {
        Some(p) => put("patches", abs(p).into()),
        None => {
            put("radius", serde_json::json!(d.radius));
            put("stride", serde_json::json!(d.stride));
            put("band", serde_json::json!(d.band_cells));
            put("surface_only", d.surface_only.into());
            put("seed", d.seed.into());
        }
    }
    put("batch", o.batch.into());
    put("relax_iters", o.relax_iters.into());
    put("relax_dist", serde_json::json!(o.relax_dist));
    put("transitions", serde_json::json!(o.transitions));
    put("fade", o.fade.into());
    put("steady", serde_json::json!(o.steady));
    put("steady_rate", serde_json::json!(o.steady_rate));
    put("steady_step", serde_json::json!(o.steady_step));
    put("vtk", o.vtk.into());
    put("ply", serde_json::json!(o.ply.map(|p| format!("{p:?}"))));
    s
}

/// The command line of the one-process run a part belongs to (`--part` and `--frames` dropped),
/// so that every part writes the same meta.json.
fn whole_run_args(args: &[String]) -> Vec<String> {
    let mut out = Vec::with_capacity(args.len());
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--frames" {
            it.next();
        } else if a != "--part" && !a.starts_with("--frames=") {
            out.push(a.clone());
        }
    }
    out
}

fn run_dim<const D: usize>(
    m: &Model,
    model: &Path,
    seq: &Sequence,
    out: &Path,
    o: &RunOptions,
) -> Result<RunSummary, RunError> {
    let clock = Instant::now();
    let meta = seq.meta();
    let cfg = &m.json.net;
    let (r, k_max, f) = (cfg.r, cfg.k_max, cfg.features);
    let mut dopt = o.decompose.clone();
    let read = o
        .patches
        .as_deref()
        .map(|p| ReadPatches::open(p, seq, D))
        .transpose()?;
    // the model's patches scaled to the sequence's spacing (a decomposition read from a file
    // has its own radius, checked against the model's)
    let given = read.as_ref().map(|rp| rp.meta.radius).or(dopt.radius);
    let ps = patch_scale(&m.json, seq.dir(), meta.spacing, given)?;
    dopt.radius = Some(ps.radius);
    // the input frames, the decomposition's file for each (when read), and the output numbers
    let (frames, files, numbers, frame_step, radius, mut dec) = match &read {
        None => {
            let params = dopt.params(meta.spacing as f32);
            let dec = Decomposer::<D>::new(params)
                .map_err(|e| PatchRunError::Patch(seq.dir().display().to_string(), e))?;
            let frames = frame_range(seq, dopt.frames)?;
            let numbers: Vec<usize> = (0..frames.len()).collect();
            let step = dopt.frames.2.max(1);
            (frames, vec![], numbers, step, params.radius, Some(dec))
        }
        Some(rp) => {
            let mut files = rp.select(dopt.frames)?;
            // a part with steady outputs first runs up to STEADY_WARMUP frames before its own
            // (not written), so that its first frames are carried as the whole run's are
            if o.part && o.steady > 0.0 {
                let w = files[0].min(STEADY_WARMUP);
                files.splice(0..0, files[0] - w..files[0]);
            }
            let frames = files.iter().map(|&k| rp.meta.frames[k]).collect();
            let numbers = if o.part {
                files.clone()
            } else {
                (0..files.len()).collect()
            };
            (frames, files, numbers, rp.step(), rp.meta.radius, None)
        }
    };
    // the frames run only to warm the steady filter up
    let warm = match &read {
        Some(_) if o.part && o.steady > 0.0 => {
            let first = read.as_ref().expect("patches").select(dopt.frames)?[0];
            files.iter().take_while(|&&f| f < first).count()
        }
        _ => 0,
    };
    let mut up = Meta::new(
        "pc-upsample",
        D,
        meta.dt_frame * frame_step as f64,
        meta.spacing / (r as f64).powf(1.0 / D as f64),
        meta.domain_min.clone(),
        meta.domain_max.clone(),
    );
    if o.part {
        up.args = whole_run_args(&up.args);
    }
    let up_spacing = up.spacing;
    up.settings = run_settings(model, seq, o);
    // the radius used and the model's scale to this sequence (its spacing over the training's),
    // to 10 digits: serde_json reads those back exactly (a part's meta.json is compared with
    // the one the first part wrote; 17-digit numbers can come back a bit off)
    let short = |x: f64| -> f64 { format!("{x:.9e}").parse().unwrap_or(x) };
    up.settings.insert(
        "radius".into(),
        serde_json::json!(short(f64::from(ps.radius))),
    );
    up.settings
        .insert("model_scale".into(), serde_json::json!(short(ps.scale)));
    // which input frame each output frame was made from (the whole run's, for every part)
    let input_frames: Vec<usize> = match &read {
        Some(rp) => rp.meta.frames.clone(),
        None => frames.clone(),
    };
    up.settings
        .insert("input_frames".into(), serde_json::json!(input_frames));
    up.alpha = meta.alpha.clone();
    // the scene (tank, obstacles) carries over, so that the output can be checked against it
    up.scene = meta.scene.clone();
    // generated points stay where liquid can be: inside the tank, outside its obstacles, half an
    // output spacing from every wall
    let confine = Confinement::<D>::new(
        &meta.domain_min,
        &meta.domain_max,
        &meta.obstacles(),
        0.5 * up.spacing as f32,
    )
    .map_err(|e| IoError::format(&seq.dir().join("meta.json"), e))?;
    let relax_dist = o.relax_dist * up.spacing as f32;
    let mut writer = if o.part {
        let total = read
            .as_ref()
            .map_or(frames.len(), |rp| rp.meta.frames.len());
        SequenceWriter::join(out, up, o.vtk, total)?
    } else {
        SequenceWriter::create(out, up, o.vtk)?
    }
    .with_ply(o.ply);
    // velocities as the network saw them in training: displacement per training frame interval
    let vscale_dt = ps.dt;
    // the patch ids around every frame, for the temporal fade (a first pass of the decomposer
    // over the frames, or the decomposition's files): index space of `dis`
    let seamless = o.transitions == Transitions::Seamless;
    let fade = if seamless { o.fade } else { 0 };
    let (lifetimes, dis): (Lifetimes, Vec<usize>) = match (&read, &dec) {
        _ if fade == 0 => (Lifetimes::default(), (0..frames.len()).collect()),
        (Some(rp), _) => (rp.lifetimes()?, files.clone()),
        (None, Some(d0)) => {
            let mut d1 = d0.clone();
            let ids = frames
                .iter()
                .map(|&fi| Ok(d1.step(&read_tracked::<D>(seq, fi)?).patch_ids))
                .collect::<Result<Vec<_>, RunError>>()?;
            (Lifetimes::new(ids), (0..frames.len()).collect())
        }
        (None, None) => unreachable!("a decomposition is read or made"),
    };
    // steady outputs: carried by the liquid, corrected beyond `steady` output spacings
    let mut steady = Steady::<D>::new(
        o.steady * up_spacing as f32,
        o.steady_rate,
        o.steady_step * up_spacing as f32,
        STEADY_LEASH * meta.spacing as f32,
        crate::metrics::jitter::MOTION_RADIUS * meta.spacing as f32,
    );
    let mut held = 0usize;
    let bar = crate::cli::progress(frames.len() as u64, "frames");
    let (mut n_in, mut n_out, mut patches, mut passed, mut truncated) = (0, 0, 0usize, 0, 0);
    let mut generated = 0usize;
    let mut projected = 0usize;
    let mut relaxed = 0usize;
    let mut net_time = 0.0;
    for (k, &fi) in frames.iter().enumerate() {
        let fr = read_tracked::<D>(seq, fi)?;
        let d = match dec.as_mut() {
            Some(dec) => dec.step(&fr),
            None => read
                .as_ref()
                .expect("patches")
                .read::<D>(files[k], fr.pos.len())?,
        };
        let np = d.centers.len();
        patches += np;
        // the rows of every patch: its members (the k_max nearest if more)
        let kept: Vec<Vec<usize>> = (0..np)
            .into_par_iter()
            .map(|p| {
                let mut mem: Vec<usize> = d.members
                    [d.offsets[p] as usize..d.offsets[p + 1] as usize]
                    .iter()
                    .map(|&j| j as usize)
                    .collect();
                if mem.len() > k_max {
                    let c = d.centers[p];
                    mem.sort_by(|&a, &b| {
                        vecn::norm2(vecn::sub(fr.pos[a], c))
                            .total_cmp(&vecn::norm2(vecn::sub(fr.pos[b], c)))
                    });
                    mem.truncate(k_max);
                }
                mem
            })
            .collect();
        truncated += (0..np)
            .filter(|&p| (d.offsets[p + 1] - d.offsets[p]) as usize > k_max)
            .count();
        let n = fr.pos.len();
        // seamless: every patch's rows contribute, weighted; switch: the owner's alone
        let mut blend = Blend::<D>::new(n, r);
        let tw: Vec<f32> = (0..np)
            .map(|p| {
                let (before, after) = lifetimes.around(dis[k], d.patch_ids[p], fade);
                temporal_weight(before, after, fade)
            })
            .collect();
        let order: Vec<usize> = (0..np).collect();
        for (ci, chunk) in order.chunks(o.batch.max(1)).enumerate() {
            // a frame of a million points takes a minute: say how far into it the run is
            if ci % 16 == 0 {
                bar.set_message(format!("frame {fi}: {}/{np} patches", ci * o.batch.max(1)));
            }
            let mut x = vec![PAD; chunk.len() * k_max * f];
            for (bi, &p) in chunk.iter().enumerate() {
                let vc = fr.find(d.anchors[p]).map_or([0f32; D], |i| fr.vel[i]);
                let xp = &mut x[bi * k_max * f..(bi + 1) * k_max * f];
                let rows = kept[p].iter().copied();
                fill_patch_rows(xp, f, &fr, rows, (d.centers[p], vc), radius, vscale_dt);
            }
            let t = Instant::now();
            let (batch, y) = m.forward(x)?;
            let y: Vec<f32> = y
                .flatten_all()
                .and_then(|t| t.to_vec1())
                .map_err(nn_err("forward pass"))?;
            net_time += t.elapsed().as_secs_f64();
            let pts: &[[f32; D]] = bytemuck::cast_slice(&y);
            for (bi, &p) in chunk.iter().enumerate() {
                let c = d.centers[p];
                let rows = &batch.plan.rows[batch.plan.points[bi]..batch.plan.points[bi + 1]];
                let mut world = vec![[0f32; D]; r];
                for (q, &row) in rows.iter().enumerate() {
                    let row = row as usize - bi * k_max;
                    let Some(&j) = kept[p].get(row) else { continue };
                    let w = if seamless {
                        let u = vecn::norm2(vecn::sub(fr.pos[j], c)).sqrt() / radius;
                        spatial_weight(u) * tw[p]
                    } else if d.owner[j] == p as i64 && !blend.covered(j) {
                        1.0
                    } else {
                        0.0
                    };
                    if !(w > 0.0) {
                        continue;
                    }
                    let base = (batch.plan.points[bi] + q) * r;
                    for (wp, g) in world.iter_mut().zip(&pts[base..base + r]) {
                        *wp = std::array::from_fn(|a| c[a] + radius * g[a]);
                    }
                    blend.add(j, w, d.patch_ids[p], &world);
                }
            }
        }
        let mut pos = Vec::with_capacity(n * r);
        let mut source = Vec::with_capacity(n * r);
        let mut branch = Vec::with_capacity(n * r);
        let mut patch = Vec::with_capacity(n * r);
        let mut start = Vec::with_capacity(n + 1);
        for j in 0..n {
            let before = pos.len();
            start.push(before);
            if blend.covered(j) {
                generated += r;
                let (ys, pid) = blend.outputs(j);
                pos.extend(ys);
                patch.extend(std::iter::repeat_n(pid, r));
            } else {
                passed += 1;
                let cells = sub_cells(fr.pos[j], meta.spacing as f32, r);
                patch.extend(std::iter::repeat_n(-1, cells.len()));
                pos.extend(cells);
            }
            let added = pos.len() - before;
            source.extend(std::iter::repeat_n(j as i64, added));
            branch.extend(0..added as i64);
        }
        start.push(pos.len());
        // the network's answer where liquid can be, then carried points compared with it (a
        // filter pulling toward an answer beyond a wall would drag carried points onto the wall
        // the projection then mirrors away from: 0.6 output spacings a frame), and what the
        // liquid carried out of the region brought back
        let project = |pos: &mut [[f32; D]]| {
            pos.par_iter_mut()
                .map(|p| confine.project(p) as usize)
                .sum::<usize>()
        };
        projected += project(&mut pos);
        held += steady.apply(&fr.pos, &fr.ids, &start, &mut pos);
        project(&mut pos);
        relaxed += relax(&mut pos, relax_dist, o.relax_iters, &confine);
        steady.remember(&fr.pos, &fr.ids, &start, &pos);
        if k < warm {
            bar.inc(1);
            continue;
        }
        n_in += fr.pos.len();
        n_out += pos.len();
        let (vel, rho, p) = input_fields(&fr, &source, &pos, (FIELD_RADIUS * meta.spacing) as f32);
        let parts = Particles {
            pos,
            vel,
            rho,
            p,
            id: None,
            source: Some(source),
            branch: Some(branch),
            patch: Some(patch),
        };
        writer.write(numbers[k], &parts)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(RunSummary {
        frames: frames.len() - warm,
        input_points: n_in,
        output_points: n_out,
        mean_patches: patches as f64 / frames.len().max(1) as f64, // warm-up frames included
        passed_through: passed,
        projected,
        relaxed,
        truncated_patches: truncated,
        radius: ps.radius,
        model_scale: ps.scale,
        held,
        seconds: clock.elapsed().as_secs_f64(),
        network_seconds: net_time,
        points_per_second: generated as f64 / net_time.max(1e-9),
    })
}

/// The radius (input spacings) over which the input's fields are averaged at a generated point.
pub const FIELD_RADIUS: f64 = 2.0;

/// The input frame's velocity, density and pressure (the last two where it has them) at the
/// generated points `pos` ([`crate::points::sample::kernel_average`] over `h`; `source` the
/// input row each point came from, its value where no input point is near).
#[allow(clippy::type_complexity)]
pub(crate) fn input_fields<const D: usize>(
    fr: &Tracked<D>,
    source: &[i64],
    pos: &[[f32; D]],
    h: f32,
) -> (Vec<[f32; D]>, Option<Vec<f32>>, Option<Vec<f32>>) {
    let scalars: Vec<&Vec<f32>> = [&fr.rho, &fr.p].into_iter().flatten().collect();
    let c = D + scalars.len();
    let mut vals = Vec::with_capacity(fr.pos.len() * c);
    for (j, v) in fr.vel.iter().enumerate() {
        vals.extend_from_slice(v);
        vals.extend(scalars.iter().map(|s| s[j]));
    }
    let fallback: Vec<usize> = source.iter().map(|&j| j as usize).collect();
    let out = crate::points::sample::kernel_average(&fr.pos, &vals, c, h, pos, &fallback);
    let vel = out
        .chunks(c)
        .map(|o| std::array::from_fn(|a| o[a]))
        .collect();
    // the scalars follow the velocity in the order rho, p (those present)
    let column = |k: usize| -> Vec<f32> { out.chunks(c).map(|o| o[k]).collect() };
    let rho = fr.rho.as_ref().map(|_| column(D));
    let p =
        fr.p.as_ref()
            .map(|_| column(D + usize::from(fr.rho.is_some())));
    (vel, rho, p)
}

/// Settings of `latent`.
#[derive(Debug, Clone)]
pub struct LatentOptions {
    /// Patch-centre trajectories (S).
    pub sequences: usize,
    /// Input frames A:B:S; T is their count.
    pub frames: (usize, Option<usize>, usize),
    /// Shuffle the T frames of every trajectory (one permutation): appendix C's control.
    pub shuffle: bool,
    pub seed: u64,
    pub batch: usize,
}

/// What `latent` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LatentSummary {
    pub sequences: usize,
    pub frames: usize,
    pub features: usize,
    /// Of the trajectories: those whose centre particle lies in the surface band at the first
    /// frame (chosen first, as the decomposition's centres are).
    pub surface_centres: usize,
    pub seconds: f64,
}

/// `latent --model M SEQ -o DUMP.npy`: the network's latent code (the concatenated,
/// interpolated level features, appendix C) at the centre of a patch that follows one particle,
/// for S particles over T frames: a float32 array [S, T, L] for `eval-metrics latent`.
pub fn latent(
    model: &Path,
    seq: &Path,
    out: &Path,
    o: &LatentOptions,
) -> Result<LatentSummary, RunError> {
    let (m, seq) = open_model_and_sequence(model, seq)?;
    match m.json.net.dim {
        2 => latent_dim::<2>(&m, &seq, out, o),
        _ => latent_dim::<3>(&m, &seq, out, o),
    }
}

fn latent_dim<const D: usize>(
    m: &Model,
    seq: &Sequence,
    out: &Path,
    o: &LatentOptions,
) -> Result<LatentSummary, RunError> {
    let clock = Instant::now();
    let frames = frame_range(seq, o.frames)?;
    if frames.len() < 2 || o.sequences == 0 {
        return Err(RunError::Usage(format!(
            "--frames selects {} frames of {} and --sequences is {}: need at least 2 frames and \
             1 sequence",
            frames.len(),
            seq.dir().display(),
            o.sequences
        )));
    }
    let tracked: Vec<_> = frames
        .iter()
        .map(|&fi| read_tracked::<D>(seq, fi))
        .collect::<Result<_, _>>()?;
    // particles present in every frame, surface-band ones first, each group in seeded order
    let first = &tracked[0];
    let spacing = seq.meta().spacing as f32;
    let flags = crate::points::surface::surface_flags(&first.pos, spacing);
    let order = shuffled(first.len(), o.seed);
    let present = |i: &usize| tracked.iter().all(|t| t.find(first.ids[*i]).is_some());
    let surface: Vec<usize> = order
        .iter()
        .copied()
        .filter(|&i| flags[i])
        .filter(present)
        .collect();
    let interior = order.iter().copied().filter(|&i| !flags[i]).filter(present);
    let anchors: Vec<i64> = surface
        .iter()
        .copied()
        .chain(interior)
        .take(o.sequences)
        .map(|i| first.ids[i])
        .collect();
    if anchors.len() < o.sequences {
        return Err(RunError::Usage(format!(
            "{}: only {} particles are present in all {} frames, --sequences is {}",
            seq.dir().display(),
            anchors.len(),
            frames.len(),
            o.sequences
        )));
    }
    let surface_centres = anchors.len().min(surface.len());
    let cfg = &m.json.net;
    let ps = patch_scale(&m.json, seq.dir(), seq.meta().spacing, None)?;
    let (k_max, f, radius) = (cfg.k_max, cfg.features, ps.radius);
    let (s_n, t_n) = (anchors.len(), frames.len());
    let mut dump: Vec<Vec<f32>> = vec![Vec::new(); s_n * t_n];
    let mut width = 0;
    let bar = crate::cli::progress(t_n as u64, "frames");
    for (t, fr) in tracked.iter().enumerate() {
        let grid = crate::spatial::CellGrid::build(0.5 * radius, &fr.pos);
        for (c0, chunk) in anchors.chunks(o.batch.max(1)).enumerate() {
            let mut x = vec![PAD; chunk.len() * k_max * f];
            for (bi, &id) in chunk.iter().enumerate() {
                let a = fr.find(id).expect("present in every frame");
                let (c, vc) = (fr.pos[a], fr.vel[a]);
                // the patch around the particle, nearest first (the particle itself is row 0)
                let mut mem: Vec<(f32, u32)> = Vec::new();
                grid.for_each_neighbor(&fr.pos, c, radius, |j, _, d2| mem.push((d2, j)));
                mem.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
                if let Some(pos) = mem.iter().position(|&(_, j)| j as usize == a) {
                    mem.swap(0, pos);
                }
                mem.truncate(k_max);
                let xp = &mut x[bi * k_max * f..(bi + 1) * k_max * f];
                let rows = mem.iter().map(|&(_, j)| j as usize);
                fill_patch_rows(xp, f, fr, rows, (c, vc), radius, ps.dt);
            }
            let batch = Batch::new(cfg, x);
            let z = m.net.latent(&batch).map_err(nn_err("latent code"))?;
            width = z.dims().get(1).copied().unwrap_or(0);
            let z: Vec<f32> = z
                .flatten_all()
                .and_then(|t| t.to_vec1())
                .map_err(nn_err("latent code"))?;
            for bi in 0..chunk.len() {
                // the patch's first real row is the centre particle
                let q = batch.plan.points[bi];
                let s = c0 * o.batch.max(1) + bi;
                dump[s * t_n + t] = z[q * width..(q + 1) * width].to_vec();
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let perm: Vec<usize> = if o.shuffle {
        shuffled(t_n, o.seed ^ 0x5DEE_CE66)
    } else {
        (0..t_n).collect()
    };
    let mut flat = Vec::with_capacity(s_n * t_n * width);
    for s in 0..s_n {
        for &t in &perm {
            flat.extend_from_slice(&dump[s * t_n + t]);
        }
    }
    let arr = ndarray::Array::from_shape_vec(ndarray::IxDyn(&[s_n, t_n, width]), flat)
        .map_err(|e| IoError::format(out, e.to_string()))?;
    io::npy::write_npy(out, &io::npy::AnyArray::F32(arr))?;
    Ok(LatentSummary {
        sequences: s_n,
        frames: t_n,
        features: width,
        surface_centres,
        seconds: clock.elapsed().as_secs_f64(),
    })
}
