//! defo-train: training the networks of paper A, generating SDFs for new α, and the ablation of
//! fig. 4 with the PCA and corner-interpolation baselines.
//!
//! A model directory holds `model.safetensors` (both networks), `model.json` ([`ModelJson`]:
//! everything inference needs), and copies of ψ0 (`psi0.npz`) and the aligned deformations
//! (`ustar_%d.npz`), so that it is self-contained.

use super::learn::{grid_loss, refine_loss_and_grad, BetaGradient};
use super::nets::{DefoInference, DefoNet, NetConfig, ParamNet};
use super::run::{read_aligned, read_dim, RunError};
use super::{fused_into, fused_loss_and_grad, fused_planes_into, refine_into};
use super::{Advection, Deformer, Refinement};
use crate::grid::{AnyGrid, Grid};
use crate::io::grid::{read_grid, write_grid, write_grid_vtk_st};
use crate::io::outputs::StagedDir;
use crate::io::{self, IoError};
use crate::spatial::{shuffled, SplitMix64};
use crate::sph::sweep::SweepInfo;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use std::path::{Path, PathBuf};

pub const MODEL_JSON: &str = "model.json";
pub const MODEL_WEIGHTS: &str = "model.safetensors";

fn nn_err(what: &str) -> impl Fn(candle_core::Error) -> RunError + '_ {
    move |e| RunError::Network(format!("{what}: {e}"))
}

/// One line of the training history.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HistoryEntry {
    pub stage: String,
    pub step: usize,
    /// Mean tanh loss of the training batches since the last entry.
    pub loss: f64,
    /// Mean tanh loss over the validation samples (None without validation samples).
    pub val_loss: Option<f64>,
}

/// The tank's box, per spatial axis.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tank {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// Keeps the liquid of an SDF inside the tank: ψ = max(ψ, d) with d the tank box's signed
/// distance (negative inside; the intersection of the two liquids), on the nodes `nodes`
/// (linear indices). The spatial axes are the first `tank.min.len()`; a further (time) axis is
/// left alone. Idempotent, so parts of a grid may be done in any order, twice.
pub fn keep_in_tank<const D: usize>(g: &mut Grid<D>, tank: &Tank, nodes: std::ops::Range<usize>) {
    use rayon::prelude::*;
    let dims = g.dims();
    let (o, h) = (g.origin(), g.spacing());
    let k = tank.min.len().min(D);
    let (lo, hi) = (&tank.min, &tank.max);
    let data = &mut g.data_mut()[nodes.clone()];
    data.par_iter_mut().enumerate().for_each(|(j, v)| {
        let mut rest = nodes.start + j;
        let (mut out2, mut inside) = (0.0f64, f64::NEG_INFINITY);
        for a in 0..D {
            let i = rest % dims[a];
            rest /= dims[a];
            if a < k {
                let x = o[a] + h[a] * i as f64;
                let q = (lo[a] - x).max(x - hi[a]);
                out2 += q.max(0.0) * q.max(0.0);
                inside = inside.max(q);
            }
        }
        let d = out2.sqrt() + inside.min(0.0);
        *v = v.max(d as f32);
    });
}

/// `model.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelJson {
    pub tool: String,
    pub version: String,
    pub dim: usize,
    pub net: NetConfig,
    /// Width w of tanh(φ/w) in the loss (world units).
    pub tanh_width: f64,
    pub gradient: BetaGradient,
    /// How the refinement field is read between its nodes (models before it: constant).
    #[serde(default)]
    pub refinement: Refinement,
    /// How the advection by v_fin and the refinement compose (models before it: two-pass).
    #[serde(default = "Advection::legacy")]
    pub advection: Advection,
    /// The tank ψ0's liquid is in (its SDF file's `domain_min`/`domain_max`): generated liquid
    /// is kept inside it. None for SDFs that do not record it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tank: Option<Tank>,
    pub lr: f64,
    pub batch: usize,
    pub gamma1: f64,
    pub gamma2: f64,
    pub steps_param: usize,
    pub steps_defo: usize,
    /// Files, relative to the model directory.
    pub psi0: String,
    pub aligned: Vec<String>,
    /// The training data: directory and the files used for training and validation.
    pub data_dir: String,
    pub train: Vec<String>,
    pub validation: Vec<String>,
    pub seed: u64,
    pub history: Vec<HistoryEntry>,
    /// The sweep's parameter names, physical ranges and tank (the data directory's
    /// `parameters.json`, when it has one with one entry per parameter).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<SweepInfo>,
    /// Where a shipped model came from: data, settings, held-out figures (free-form).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<serde_json::Value>,
}

/// Settings of `fit`.
#[derive(Debug, Clone)]
pub struct FitOptions {
    pub steps_param: usize,
    pub steps_defo: usize,
    pub batch: usize,
    pub lr: f64,
    pub gamma1: f64,
    pub gamma2: f64,
    pub tanh_width: Option<f64>,
    pub hidden_param: usize,
    pub hidden_defo: usize,
    /// Refinement-field nodes along the longest axis (default: a quarter of the SDF's).
    pub defo_res: Option<usize>,
    pub channels: Vec<usize>,
    pub gradient: BetaGradient,
    /// The refinement's interpolation (None: a resumed model's, else smooth).
    pub refinement: Option<Refinement>,
    /// The advection's form (None: a resumed model's, else two-pass).
    pub advection: Option<Advection>,
    pub val_fraction: f64,
    pub val_every: usize,
    pub checkpoint_every: usize,
    pub resume: bool,
    pub seed: u64,
}

/// A data set in memory: α and φ_α per sample.
struct Samples<const D: usize> {
    names: Vec<String>,
    alphas: Vec<Vec<f32>>,
    grids: Vec<Grid<D>>,
}

/// Reads every grid with an `alpha` in `dir` and its immediate subdirectories (sorted),
/// checking shape and α.
fn read_samples<const D: usize>(
    dir: &Path,
    like: &Grid<D>,
    n: usize,
    only: Option<&[String]>,
) -> Result<Samples<D>, RunError> {
    let files = super::run::grid_files(dir)?;
    let mut s = Samples {
        names: Vec::new(),
        alphas: Vec::new(),
        grids: Vec::new(),
    };
    for f in files {
        // relative to DATA_DIR: a sweep's run_%05d/sdf_%05d.npz stay distinct
        let name = f
            .strip_prefix(dir)
            .unwrap_or(&f)
            .to_string_lossy()
            .to_string();
        if only.is_some_and(|o| !o.contains(&name)) {
            continue;
        }
        let Some(alpha) = crate::io::grid::read_alpha(&f)? else {
            continue;
        };
        check_alpha(&alpha, n).map_err(|m| IoError::format(&f, m))?;
        let g = read_grid(&f)?;
        let g = g.grid.as_dim::<D>().cloned().ok_or_else(|| {
            IoError::format(&f, format!("a {}D grid, but ψ0 is {D}D", g.grid.dim()))
        })?;
        if g.dims() != like.dims() || g.ncomp() != 1 {
            return Err(IoError::format(
                &f,
                format!(
                    "grid {:?} × {} does not match ψ0's {:?} × 1",
                    g.dims(),
                    g.ncomp(),
                    like.dims()
                ),
            )
            .into());
        }
        s.names.push(name);
        s.alphas.push(alpha.iter().map(|&a| a as f32).collect());
        s.grids.push(g);
    }
    if s.names.is_empty() {
        return Err(
            IoError::format(dir, "no SDF grid with an 'alpha' array in this directory").into(),
        );
    }
    Ok(s)
}

/// The data directory's sweep description, if it has one that fits `n` parameters (a
/// description that does not is reported and left out).
fn sweep_info(data: &Path, n: usize) -> Option<SweepInfo> {
    let path = data.join(SweepInfo::FILE);
    if !path.is_file() {
        return None;
    }
    match io::read_json::<SweepInfo>(&path) {
        Ok(info) if info.params.len() == n => Some(info),
        Ok(info) => {
            log::warn!(
                "{}: describes {} parameters, the deformations have {n}; the model keeps no names",
                path.display(),
                info.params.len()
            );
            None
        }
        Err(e) => {
            log::warn!("{e}; the model keeps no parameter names");
            None
        }
    }
}

/// α must have N entries in [0, 1].
pub fn check_alpha(alpha: &[f64], n: usize) -> Result<(), String> {
    if alpha.len() != n {
        return Err(format!(
            "alpha has {} entries, the model has {n} parameters",
            alpha.len()
        ));
    }
    if let Some(a) = alpha.iter().find(|a| !(0.0..=1.0).contains(*a)) {
        return Err(format!("alpha value {a} is outside [0, 1]"));
    }
    Ok(())
}

fn tensor2(rows: &[Vec<f32>]) -> candle_core::Result<Tensor> {
    let n = rows.first().map_or(0, Vec::len);
    Tensor::from_vec(rows.concat(), (rows.len(), n), &Device::Cpu)
}

/// The networks and the deformation machinery of one model.
pub struct Model<const D: usize> {
    pub json: ModelJson,
    varmap: VarMap,
    param: ParamNet,
    defo: DefoNet,
    deformer: Deformer<D>,
    /// ψ̃ of the last `generate`, kept so that the next one reuses its buffer.
    psi_t: Option<Grid<D>>,
    /// the last generated SDF's buffer
    out: Option<Grid<D>>,
    /// What [`Self::prepare`] made for the time-node-wise generation of [`Self::fill_time`].
    staged: Option<Staged<D>>,
    /// The deformation network for inference, made from the weights when the model is loaded
    /// (or by the next `generate`); dropped whenever they change (`fit`'s optimiser steps).
    defo_inf: Option<DefoInference>,
}

impl<const D: usize> Model<D> {
    fn build(json: ModelJson, deformer: Deformer<D>) -> Result<Self, RunError> {
        let varmap = VarMap::new();
        let mut rng = SplitMix64(json.seed ^ 0xDEF0);
        let e = nn_err("building the networks");
        let param = ParamNet::new(&varmap, &json.net, &mut rng).map_err(&e)?;
        let defo = DefoNet::new(&varmap, &json.net, &mut rng).map_err(&e)?;
        Ok(Model {
            json,
            varmap,
            param,
            defo,
            deformer,
            psi_t: None,
            out: None,
            staged: None,
            defo_inf: None,
        })
    }

    /// Loads a model directory.
    pub fn load(dir: &Path) -> Result<Self, RunError> {
        let json: ModelJson = io::read_model_json(&dir.join(MODEL_JSON), "defo-train")?;
        if json.dim != D {
            return Err(IoError::format(
                &dir.join(MODEL_JSON),
                format!("a {}D model, expected {D}D", json.dim),
            )
            .into());
        }
        let mj = dir.join(MODEL_JSON);
        let psi0 = read_dim::<D>(&dir.join(&json.psi0), &mj)?.0;
        let us = json
            .aligned
            .iter()
            .map(|f| read_dim::<D>(&dir.join(f), &mj).map(|g| g.0))
            .collect::<Result<Vec<_>, _>>()?;
        // the grids are bounded by their files; the networks are checked before they are built
        json.net
            .check(D, json.aligned.len())
            .map_err(|e| IoError::format(&mj, e))?;
        io::check_weights_size(&dir.join(MODEL_WEIGHTS), json.net.weights(), &mj)?;
        let deformer =
            Deformer::new(psi0, us).map_err(|e| RunError::Defo(dir.display().to_string(), e))?;
        let mut m = Self::build(json, deformer)?;
        io::load_weights(&mut m.varmap, &dir.join(MODEL_WEIGHTS))?;
        if m.json.steps_defo > 0 {
            m.prepare_inference()?;
        }
        Ok(m)
    }

    /// Writes the model directory (weights atomically through a temporary name).
    pub fn save(&self, dir: &Path) -> Result<(), RunError> {
        self.save_with(dir, |path, g, _| write_grid(path, g, None).map(|_| 0.0))
            .map(|_| ())
    }

    /// [`Model::save`] with ψ0 and the aligned deformations as packed grids (int16 in a
    /// compressed archive, docs/FORMATS.md); `st` marks ψ0 as 2D+t. The largest quantisation
    /// error of each grid file (world units), in the order ψ0, u*_1, ….
    pub fn save_packed(&self, dir: &Path, st: bool) -> Result<Vec<(String, f64)>, RunError> {
        self.save_with(dir, |path, g, is_psi0| {
            io::grid::write_grid_packed(path, g, None, st && is_psi0, None)
        })
    }

    /// The model directory with each grid written by `write` (its path, the grid, whether it
    /// is ψ0), which returns the grid's storage error; the errors by file name.
    fn save_with(
        &self,
        dir: &Path,
        write: impl Fn(&Path, &Grid<D>, bool) -> io::Result<f64>,
    ) -> Result<Vec<(String, f64)>, RunError> {
        io::create_dir_all(dir)?;
        io::save_weights(&self.varmap, &dir.join(MODEL_WEIGHTS))?;
        let grids = std::iter::once((&self.json.psi0, self.deformer.psi0(), true)).chain(
            self.json
                .aligned
                .iter()
                .zip(self.deformer.aligned())
                .map(|(f, u)| (f, u, false)),
        );
        let mut errs = Vec::new();
        for (f, g, is_psi0) in grids {
            errs.push((f.clone(), write(&dir.join(f), g, is_psi0)?));
        }
        io::write_json(&dir.join(MODEL_JSON), &self.json)?;
        Ok(errs)
    }

    fn w_grid_like(&self, data: Vec<f32>) -> Grid<D> {
        let psi0 = self.deformer.psi0();
        let dims: [usize; D] = std::array::from_fn(|a| self.json.net.defo_dims()[a]);
        let spacing: [f64; D] = std::array::from_fn(|a| self.json.net.cell[a] as f64);
        Grid::from_vec(dims, psi0.origin(), spacing, D, data).expect("refinement grid")
    }

    /// The undeformed surface ψ0 (the shape of every grid the model generates).
    pub fn psi0(&self) -> &Grid<D> {
        self.deformer.psi0()
    }

    /// β = f_p(α) for each α.
    pub fn betas(&self, alphas: &[Vec<f32>]) -> Result<Vec<Vec<f32>>, RunError> {
        let e = nn_err("parameter network");
        self.param
            .forward(&tensor2(alphas).map_err(&e)?)
            .and_then(|t| t.to_vec2::<f32>())
            .map_err(&e)
    }

    /// ψ0 deformed by the weighted deformations only (β = f_p(α)).
    pub fn deform(&mut self, beta: &[f32]) -> Result<Grid<D>, RunError> {
        self.deformer
            .deform(beta)
            .map_err(|e| RunError::Defo("deformation".into(), e))
    }

    /// The deformation network for inference from the current weights ([`DefoInference`]):
    /// made when a model is loaded, and again by the first `generate` after training steps.
    fn prepare_inference(&mut self) -> Result<(), RunError> {
        let inf = self.defo.inference();
        self.defo_inf = Some(inf.map_err(nn_err("deformation network"))?);
        Ok(())
    }

    /// The full method for one α: ψ = ψ̃(x − w) with ψ̃ = ψ0(x − v_fin(f_p(α))). The result
    /// lives in the model's buffer until the next call (which reuses it, as it does ψ̃'s). The
    /// deformation network runs alongside the assembly of ψ̃ (they are independent), in plain
    /// Rust ([`DefoInference`]).
    pub fn generate(&mut self, alpha: &[f32]) -> Result<&Grid<D>, RunError> {
        // the buffers are rewritten whole: a time-node-wise generation in progress ends
        self.staged = None;
        let beta = self.betas(&[alpha.to_vec()])?.remove(0);
        let deformation = |e| RunError::Defo("deformation".into(), e);
        let mut out = match self.out.take() {
            Some(g) => g,
            None => self.deformer.psi0().zeros_like(1),
        };
        if self.json.steps_defo == 0 {
            self.deformer
                .deform_into(&beta, &mut out)
                .map_err(deformation)?;
        } else if self.json.advection == Advection::Fused {
            if self.defo_inf.is_none() {
                self.prepare_inference()?;
            }
            let inf = self
                .defo_inf
                .as_ref()
                .expect("the inference network, made above");
            let deformer = &mut self.deformer;
            let (done, w) = rayon::join(|| deformer.set_vfin(&beta), || inf.forward(alpha));
            done.map_err(deformation)?;
            let w = self.w_grid_like(w);
            let d = &self.deformer;
            let v = &d.aligned()[0];
            fused_into(d.psi0(), d.vfin(), v, &w, self.json.refinement, &mut out)
                .map_err(|e| RunError::Defo("refinement".into(), e))?;
        } else {
            if self.defo_inf.is_none() {
                self.prepare_inference()?;
            }
            let mut psi_t = match self.psi_t.take() {
                Some(g) => g,
                None => self.deformer.psi0().zeros_like(1),
            };
            let inf = self
                .defo_inf
                .as_ref()
                .expect("the inference network, made above");
            let deformer = &mut self.deformer;
            let (done, w) = rayon::join(
                || deformer.deform_into(&beta, &mut psi_t),
                || inf.forward(alpha),
            );
            done.map_err(deformation)?;
            let w = self.w_grid_like(w);
            refine_into(&psi_t, &w, &mut out, self.json.refinement)
                .map_err(|e| RunError::Defo("refinement".into(), e))?;
            self.psi_t = Some(psi_t);
        }
        if let Some(t) = &self.json.tank {
            let n = out.data().len();
            keep_in_tank(&mut out, t, 0..n);
        }
        Ok(self.out.insert(out))
    }
}

/// The state between [`Model::prepare`] and [`Model::fill_time`]: the refinement field, its
/// reach along the time axis, and which time nodes of ψ̃ and of the output are done.
struct Staged<const D: usize> {
    w: Option<Grid<D>>,
    psi_done: Vec<bool>,
    out_done: Vec<bool>,
    timed: bool,
}

/// How many time nodes beyond `slices` their refinement samples ψ̃ at: a node samples it at
/// t − w_t, w_t of the refinement node nearest in time (Eq. 21) or blended from the two around
/// it (smooth), so ⌈max |w_t|⌉ + 1 over the refinement nodes of those time layers (all nodes
/// when w is not finite).
fn time_reach<const D: usize>(
    psi: &Grid<D>,
    w: &Grid<D>,
    slices: std::ops::Range<usize>,
    mode: Refinement,
) -> usize {
    let t = psi.dims()[D - 1];
    let nearest = super::refine::regions(psi.dims(), w.dims());
    let blend = super::refine::blend_tables(psi.dims(), w.dims());
    let layer = w.num_nodes() / w.dims()[D - 1] * D;
    let inv = 1.0 / psi.spacing()[D - 1] as f32;
    let mut m = 0.0f32;
    let (mut first, mut last) = (usize::MAX, 0);
    for k in slices {
        let (lo, hi) = match mode {
            Refinement::Constant => (nearest[D - 1][k], nearest[D - 1][k]),
            Refinement::Smooth => (blend[D - 1][k][0].0, blend[D - 1][k][1].0),
        };
        first = first.min(lo);
        last = last.max(hi);
    }
    if first > last {
        return 0;
    }
    for v in w.data()[first * layer..(last + 1) * layer].chunks_exact(D) {
        m = m.max((v[D - 1] * inv).abs());
    }
    if m.is_finite() {
        (m.ceil() as usize + 1).min(t)
    } else {
        t
    }
}

/// The runs of consecutive `true` in `want` (start, end).
fn runs_of(want: impl Iterator<Item = bool>) -> Vec<std::ops::Range<usize>> {
    let mut out: Vec<std::ops::Range<usize>> = Vec::new();
    for (i, w) in want.enumerate() {
        match out.last_mut() {
            Some(r) if w && r.end == i => r.end = i + 1,
            _ if w => out.push(i..i + 1),
            _ => {}
        }
    }
    out
}

impl<const D: usize> Model<D> {
    /// Time nodes of the model's grids (1 unless `timed`: the last axis is time).
    fn time_nodes(&self, timed: bool) -> usize {
        if timed {
            self.psi0().dims()[D - 1]
        } else {
            1
        }
    }

    /// (x, y)-planes per time node.
    fn planes_per_time_node(&self, timed: bool) -> usize {
        let d = self.psi0().dims();
        let planes = if D < 3 {
            1
        } else {
            self.psi0().num_nodes() / (d[0] * d[1])
        };
        planes / self.time_nodes(timed)
    }

    /// The first step of generating α time node by time node (the interactive page's): β,
    /// v_fin and the refinement field; `timed`: the grids' last axis is time. Then
    /// [`Self::fill_time`] makes the time nodes asked for; together they give what
    /// [`Self::generate`] gives, value for value.
    pub fn prepare(&mut self, alpha: &[f32], timed: bool) -> Result<(), RunError> {
        let beta = self.betas(&[alpha.to_vec()])?.remove(0);
        if self.json.steps_defo > 0 && self.defo_inf.is_none() {
            self.prepare_inference()?;
        }
        let deformer = &mut self.deformer;
        let inf = self.defo_inf.as_ref().filter(|_| self.json.steps_defo > 0);
        let (done, w) = rayon::join(
            || deformer.set_vfin(&beta),
            || inf.map(|n| n.forward(alpha)),
        );
        done.map_err(|e| RunError::Defo("deformation".into(), e))?;
        let w = w.map(|w| self.w_grid_like(w));
        let t = self.time_nodes(timed);
        // ψ̃ is a grid of its own only in the two-pass form with a refinement
        let two_pass = w.is_some() && self.json.advection == Advection::TwoPass;
        for buf in [&mut self.out]
            .into_iter()
            .chain(two_pass.then_some(&mut self.psi_t))
        {
            if buf.is_none() {
                *buf = Some(self.deformer.psi0().zeros_like(1));
            }
        }
        self.staged = Some(Staged {
            w,
            psi_done: vec![false; t],
            out_done: vec![false; t],
            timed,
        });
        Ok(())
    }

    /// The time nodes `slices` of the SDF [`Self::prepare`] began (and the nodes of ψ̃ they
    /// sample); nodes already made are not made again. The whole grid is returned; only the
    /// time nodes filled so far are current.
    pub fn fill_time(&mut self, slices: std::ops::Range<usize>) -> Result<&Grid<D>, RunError> {
        let mut st = self
            .staged
            .take()
            .ok_or_else(|| RunError::Usage("fill_time needs prepare first".into()))?;
        let t = st.out_done.len();
        let (a, b) = (slices.start.min(t), slices.end.min(t));
        let per = self.planes_per_time_node(st.timed);
        let planes = |r: std::ops::Range<usize>| r.start * per..r.end * per;
        let mut out = self.out.take().expect("made by prepare");
        let result = match &st.w {
            None => {
                for r in runs_of((0..t).map(|k| (a..b).contains(&k) && !st.out_done[k])) {
                    self.deformer.advect_planes(out.data_mut(), planes(r));
                }
                Ok(())
            }
            Some(w) if self.json.advection == Advection::Fused => {
                let d = &self.deformer;
                let mut res = Ok(());
                for r in runs_of((0..t).map(|k| (a..b).contains(&k) && !st.out_done[k])) {
                    let (v, mode) = (&d.aligned()[0], self.json.refinement);
                    res = res.and(
                        fused_planes_into(d.psi0(), d.vfin(), v, w, mode, &mut out, planes(r))
                            .map_err(|e| RunError::Defo("refinement".into(), e)),
                    );
                }
                res
            }
            Some(w) => {
                let mut psi_t = self.psi_t.take().expect("made by prepare");
                let mode = self.json.refinement;
                let reach = if st.timed {
                    time_reach(&psi_t, w, a..b, mode)
                } else {
                    0
                };
                let (lo, hi) = (a.saturating_sub(reach), (b + reach).min(t));
                for r in runs_of((0..t).map(|k| (lo..hi).contains(&k) && !st.psi_done[k])) {
                    self.deformer.advect_planes(psi_t.data_mut(), planes(r));
                }
                st.psi_done[lo..hi].iter_mut().for_each(|d| *d = true);
                let mut res = Ok(());
                for r in runs_of((0..t).map(|k| (a..b).contains(&k) && !st.out_done[k])) {
                    res = res.and(
                        super::refine_planes_into(&psi_t, w, &mut out, planes(r), mode)
                            .map_err(|e| RunError::Defo("refinement".into(), e)),
                    );
                }
                self.psi_t = Some(psi_t);
                res
            }
        };
        if let Some(tank) = &self.json.tank {
            let plane = out.data().len() / (t * per).max(1);
            for r in runs_of((0..t).map(|k| (a..b).contains(&k) && !st.out_done[k])) {
                let p = planes(r);
                keep_in_tank(&mut out, tank, p.start * plane..p.end * plane);
            }
        }
        st.out_done[a..b].iter_mut().for_each(|d| *d = true);
        self.staged = Some(st);
        result?;
        Ok(self.out.insert(out))
    }
}

/// What `fit` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitSummary {
    pub train: usize,
    pub validation: usize,
    pub steps_param: usize,
    pub steps_defo: usize,
    pub final_loss: Option<f64>,
    pub final_val_loss: Option<f64>,
    pub seconds: f64,
}

/// `fit DATA_DIR --psi0 P --aligned A -o MODEL`.
pub fn fit(
    data: &Path,
    psi0: &Path,
    aligned: &Path,
    out: &Path,
    o: &FitOptions,
) -> Result<FitSummary, RunError> {
    let f = read_grid(psi0)?;
    // a set of another dimension than ψ0 is a mismatch of the two inputs, not a bad file
    let set = super::run::set_dim(aligned)?;
    if set != f.grid.dim() {
        return Err(RunError::Usage(format!(
            "{}: the aligned deformations are {set}D, but --psi0 {} is {}D",
            aligned.display(),
            psi0.display(),
            f.grid.dim()
        )));
    }
    let tank = f.tank.clone();
    crate::with_grid!(&f.grid, g => fit_dim(g.clone(), tank, data, psi0, aligned, out, o))
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn fit_dim<const D: usize>(
    psi0: Grid<D>,
    tank: Option<(Vec<f64>, Vec<f64>)>,
    data: &Path,
    psi0_path: &Path,
    aligned: &Path,
    out: &Path,
    o: &FitOptions,
) -> Result<FitSummary, RunError> {
    let clock = std::time::Instant::now();
    if o.defo_res.is_some_and(|r| r < 4) {
        return Err(RunError::Usage(
            "--defo-res must be at least 4 (nodes per axis of the generated deformation)".into(),
        ));
    }
    if o.batch == 0
        || !(o.lr > 0.0 && o.lr.is_finite())
        || !(o.gamma1 >= 0.0 && o.gamma1.is_finite())
        || o.channels.is_empty()
        || !(0.0..1.0).contains(&o.val_fraction)
    {
        return Err(RunError::Usage(
            "--batch ≥ 1, --lr a positive number, --gamma1 a finite number ≥ 0, --channels \
             non-empty and --val-fraction in [0, 1)"
                .into(),
        ));
    }
    let us = read_aligned::<D>(aligned, psi0_path)?;
    let n = us.len();
    let deformer = Deformer::new(psi0.clone(), us)
        .map_err(|e| RunError::Defo(psi0_path.display().to_string(), e))?;
    let resume = o.resume && out.join(MODEL_JSON).is_file();
    let mut model = if resume {
        let m = Model::<D>::load(out)?;
        if m.json.net.n != n {
            return Err(RunError::Usage(format!(
                "{}: the model to resume has {} parameters, {} has {n} deformations",
                out.display(),
                m.json.net.n,
                aligned.display()
            )));
        }
        if let Some(r) = o.refinement.filter(|&r| r != m.json.refinement) {
            return Err(RunError::Usage(format!(
                "{}: the model to resume was trained with --refinement {}, not {}",
                out.display(),
                m.json.refinement.name(),
                r.name()
            )));
        }
        if let Some(a) = o.advection.filter(|&a| a != m.json.advection) {
            return Err(RunError::Usage(format!(
                "{}: the model to resume was trained with --advection {}, not {}",
                out.display(),
                m.json.advection.name(),
                a.name()
            )));
        }
        m
    } else {
        let width = o.tanh_width.unwrap_or(3.0 * psi0.spacing()[0]);
        let longest = *psi0.dims().iter().max().unwrap();
        let res = o.defo_res.unwrap_or(longest.div_ceil(4)).max(4);
        let layers = o.channels.len();
        let target = super::flow::scaled_dims(psi0.dims(), res);
        let base: Vec<usize> = target
            .iter()
            .map(|&t| t.div_ceil(1 << layers).max(1))
            .collect();
        let dd: Vec<usize> = base.iter().map(|&b| b << layers).collect();
        let cell: Vec<f32> = (0..D)
            .map(|a| {
                let ext = psi0.spacing()[a] * (psi0.dims()[a] - 1) as f64;
                (ext / (dd[a] - 1).max(1) as f64) as f32
            })
            .collect();
        let mut channels = o.channels.clone();
        channels.push(D);
        let all = read_samples::<D>(data, &psi0, n, None)?;
        let (val_idx, train_idx) = split(&all.alphas, o.val_fraction, o.seed);
        let mut validation: Vec<String> = val_idx.iter().map(|&i| all.names[i].clone()).collect();
        let mut train: Vec<String> = train_idx.iter().map(|&i| all.names[i].clone()).collect();
        validation.sort();
        train.sort();
        let json = ModelJson {
            tool: "defo-train".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            dim: D,
            net: NetConfig {
                n,
                dim: D,
                hidden_param: o.hidden_param,
                hidden_defo: o.hidden_defo,
                base,
                channels,
                cell,
            },
            tanh_width: width,
            gradient: o.gradient,
            refinement: o.refinement.unwrap_or(Refinement::Smooth),
            // two-pass unless asked: the fused form measured no faster (BENCHMARKS.md, "Fused
            // generation") and trains slower
            advection: o.advection.unwrap_or_default(),
            // ψ0's spatial axes: all D, or D − 1 of a space-time grid
            tank: tank
                .filter(|(lo, _)| lo.len() == D || lo.len() + 1 == D)
                .map(|(min, max)| Tank { min, max }),
            lr: o.lr,
            batch: o.batch,
            gamma1: o.gamma1,
            gamma2: o.gamma2,
            steps_param: 0,
            steps_defo: 0,
            psi0: "psi0.npz".into(),
            aligned: (1..=n).map(|i| format!("ustar_{i}.npz")).collect(),
            data_dir: std::path::absolute(data)
                .unwrap_or_else(|_| data.to_path_buf())
                .display()
                .to_string(),
            train,
            validation,
            seed: o.seed,
            history: Vec::new(),
            parameters: sweep_info(data, n),
            provenance: None,
        };
        Model::build(json, deformer)?
    };
    let train = read_samples::<D>(data, &psi0, n, Some(&model.json.train))?;
    let val = if model.json.validation.is_empty() {
        None
    } else {
        Some(read_samples::<D>(
            data,
            &psi0,
            n,
            Some(&model.json.validation),
        )?)
    };
    let width = model.json.tanh_width as f32;
    let mode = model.json.gradient;
    let e = nn_err("training");
    let mut rng = SplitMix64(o.seed ^ 0xF17 ^ model.json.steps_param as u64);
    let npix = psi0.num_nodes();
    let mut scratch = vec![0f32; npix];

    // stage 1: the parameter network (Eq. 12–14, 18)
    let mut opt = AdamW::new(
        model.param.vars(),
        ParamsAdamW {
            lr: o.lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .map_err(&e)?;
    let bar = crate::cli::progress(
        (o.steps_param.saturating_sub(model.json.steps_param)
            + o.steps_defo.saturating_sub(model.json.steps_defo)) as u64,
        "steps",
    );
    let mut losses = Vec::new();
    let batch = o.batch.min(train.names.len());
    while model.json.steps_param < o.steps_param {
        let idx: Vec<usize> = (0..batch).map(|_| rng.below(train.names.len())).collect();
        let alphas: Vec<Vec<f32>> = idx.iter().map(|&i| train.alphas[i].clone()).collect();
        let at = tensor2(&alphas).map_err(&e)?;
        let beta_t = model.param.forward(&at).map_err(&e)?;
        let betas = beta_t.to_vec2::<f32>().map_err(&e)?;
        let mut g = Vec::with_capacity(batch * n);
        let mut l = 0.0;
        for (&i, b) in idx.iter().zip(&betas) {
            let (loss, grad) = model
                .deformer
                .loss_and_beta_grad(b, train.grids[i].data(), width, mode, &mut scratch)
                .map_err(|e| RunError::Defo(train.names[i].clone(), e))?;
            l += loss / batch as f64;
            g.extend(grad.iter().map(|&x| (x / batch as f64) as f32));
        }
        let gt = Tensor::from_vec(g, (batch, n), &Device::Cpu).map_err(&e)?;
        let surrogate = (beta_t * gt).and_then(|t| t.sum_all()).map_err(&e)?;
        opt.backward_step(&surrogate).map_err(&e)?;
        losses.push(l);
        model.json.steps_param += 1;
        bar.inc(1);
        bar.set_message(format!(
            "parameter network, loss {l:.4}{}",
            val_text(&model.json.history)
        ));
        let step = model.json.steps_param;
        after_step(
            &mut model,
            Stage::Param,
            step,
            o.steps_param,
            o,
            &mut losses,
            val.as_ref(),
            out,
        )?;
    }

    // stage 2: the deformation network on the surfaces the parameter network gives (Eq. 22)
    if model.json.steps_defo < o.steps_defo {
        let betas = model.betas(&train.alphas)?;
        // per training sample what its refinement reads: ψ̃ (two-pass) or v_fin (fused: ψ0 is
        // advected inside the loss, as generation does it)
        let fused = model.json.advection == Advection::Fused;
        let cache: Vec<Grid<D>> = betas
            .iter()
            .map(|b| {
                if fused {
                    model
                        .deformer
                        .set_vfin(b)
                        .map_err(|e| RunError::Defo("deformation".into(), e))?;
                    Ok(model.deformer.vfin_grid())
                } else {
                    model.deform(b)
                }
            })
            .collect::<Result<_, RunError>>()?;
        let mut opt = AdamW::new(
            model.defo.vars(),
            ParamsAdamW {
                lr: o.lr,
                weight_decay: o.gamma1,
                ..Default::default()
            },
        )
        .map_err(&e)?;
        let wd: [usize; D] = std::array::from_fn(|a| model.json.net.defo_dims()[a]);
        let nw: usize = wd.iter().product();
        let mut gw = vec![0f32; nw * D];
        while model.json.steps_defo < o.steps_defo {
            let idx: Vec<usize> = (0..batch).map(|_| rng.below(train.names.len())).collect();
            let alphas: Vec<Vec<f32>> = idx.iter().map(|&i| train.alphas[i].clone()).collect();
            let w_t = model
                .defo
                .forward(&tensor2(&alphas).map_err(&e)?)
                .map_err(&e)?;
            let mut grads = Vec::with_capacity(batch * nw * D);
            let mut l = 0.0;
            for (k, &i) in idx.iter().enumerate() {
                let w = DefoNet::grid_data(&w_t, k).map_err(&e)?;
                let (phi, mode) = (train.grids[i].data(), model.json.refinement);
                l += if fused {
                    let (psi0, v) = (model.deformer.psi0(), &cache[i]);
                    let vd = v.data();
                    fused_loss_and_grad(
                        psi0,
                        vd,
                        v,
                        &w,
                        wd,
                        phi,
                        width,
                        &mut scratch,
                        &mut gw,
                        mode,
                    )
                } else {
                    refine_loss_and_grad(&cache[i], &w, wd, phi, width, &mut scratch, &mut gw, mode)
                } / batch as f64;
                // nodes × D → D × nodes, the network's layout
                for a in 0..D {
                    grads.extend((0..nw).map(|j| gw[j * D + a] / batch as f32));
                }
            }
            let gt = Tensor::from_vec(grads, w_t.shape(), &Device::Cpu).map_err(&e)?;
            let reg = (w_t.sqr().and_then(|t| t.sum_all()))
                .and_then(|t| t.affine(o.gamma2 / batch as f64, 0.0))
                .map_err(&e)?;
            let surrogate = (w_t * gt)
                .and_then(|t| t.sum_all())
                .and_then(|t| t + reg)
                .map_err(&e)?;
            opt.backward_step(&surrogate).map_err(&e)?;
            // the inference copy of the network is stale now
            model.defo_inf = None;
            losses.push(l);
            model.json.steps_defo += 1;
            bar.inc(1);
            bar.set_message(format!(
                "deformation network, loss {l:.4}{}",
                val_text(&model.json.history)
            ));
            let step = model.json.steps_defo;
            after_step(
                &mut model,
                Stage::Defo,
                step,
                o.steps_defo,
                o,
                &mut losses,
                val.as_ref(),
                out,
            )?;
        }
    }
    bar.finish_and_clear();
    model.save(out)?;
    let last = model.json.history.last();
    Ok(FitSummary {
        train: train.names.len(),
        validation: val.as_ref().map_or(0, |v| v.names.len()),
        steps_param: model.json.steps_param,
        steps_defo: model.json.steps_defo,
        final_loss: last.map(|h| h.loss),
        final_val_loss: last.and_then(|h| h.val_loss),
        seconds: clock.elapsed().as_secs_f64(),
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Param,
    Defo,
}

/// The bookkeeping after a training step: every `--val-every` steps (and at the last) a history
/// entry with the mean training loss and the validation loss of the stage's method; a
/// checkpoint every `--checkpoint-every` steps.
#[allow(clippy::too_many_arguments)]
fn after_step<const D: usize>(
    model: &mut Model<D>,
    stage: Stage,
    step: usize,
    last: usize,
    o: &FitOptions,
    losses: &mut Vec<f64>,
    val: Option<&Samples<D>>,
    out: &Path,
) -> Result<(), RunError> {
    if let Some(bad) = losses.last().filter(|l| !l.is_finite()) {
        let kept = if out.join(MODEL_JSON).is_file() {
            format!("{} keeps its last checkpoint", out.display())
        } else {
            "no checkpoint was written".into()
        };
        return Err(RunError::Network(format!(
            "training diverged at step {step} of the {} network: the loss is {bad} ({kept}); \
             lower --lr",
            match stage {
                Stage::Param => "parameter",
                Stage::Defo => "deformation",
            }
        )));
    }
    if step.is_multiple_of(o.val_every.max(1)) || step == last {
        let width = model.json.tanh_width as f32;
        let val_loss = match (val, stage) {
            (Some(v), Stage::Param) => Some(param_loss(model, v, width)?),
            (Some(v), Stage::Defo) => Some(full_loss(model, v, width)?),
            (None, _) => None,
        };
        model.json.history.push(HistoryEntry {
            stage: match stage {
                Stage::Param => "param".into(),
                Stage::Defo => "defo".into(),
            },
            step,
            loss: mean(losses),
            val_loss,
        });
        losses.clear();
    }
    if o.checkpoint_every > 0 && step.is_multiple_of(o.checkpoint_every) {
        model.save(out)?;
    }
    Ok(())
}

/// ", validation L" from the last history entry that has one.
fn val_text(h: &[HistoryEntry]) -> String {
    h.iter()
        .rev()
        .find_map(|e| e.val_loss)
        .map_or(String::new(), |v| format!(", validation {v:.4}"))
}

/// Mean loss of ψ̃(f_p(α)) over samples.
fn param_loss<const D: usize>(
    m: &mut Model<D>,
    s: &Samples<D>,
    width: f32,
) -> Result<f64, RunError> {
    let betas = m.betas(&s.alphas)?;
    let mut l = Vec::new();
    for (b, g) in betas.iter().zip(&s.grids) {
        l.push(grid_loss(m.deform(b)?.data(), g.data(), width));
    }
    Ok(mean(&l))
}

/// Mean over samples of the lowest loss that `steps` Adam steps on β alone reach from the
/// parameter network's β (the Eq. 18 gradient; step 0.02, the usual moment decays).
fn fitted_beta_loss<const D: usize>(
    m: &mut Model<D>,
    s: &Samples<D>,
    width: f32,
    steps: usize,
) -> Result<f64, RunError> {
    let betas = m.betas(&s.alphas)?;
    let mode = m.json.gradient;
    let mut scratch = vec![0f32; m.deformer.psi0().num_nodes()];
    let (lr, b1, b2, eps) = (0.02f64, 0.9f64, 0.999f64, 1e-8f64);
    let mut l = Vec::new();
    for ((b0, g), name) in betas.iter().zip(&s.grids).zip(&s.names) {
        let mut beta: Vec<f64> = b0.iter().map(|&x| x as f64).collect();
        let (mut mom, mut var) = (vec![0.0; beta.len()], vec![0.0; beta.len()]);
        let mut best = f64::INFINITY;
        for t in 1..=steps {
            let bf: Vec<f32> = beta.iter().map(|&x| x as f32).collect();
            let (loss, grad) = m
                .deformer
                .loss_and_beta_grad(&bf, g.data(), width, mode, &mut scratch)
                .map_err(|e| RunError::Defo(name.clone(), e))?;
            best = best.min(loss);
            for k in 0..beta.len() {
                mom[k] = b1 * mom[k] + (1.0 - b1) * grad[k];
                var[k] = b2 * var[k] + (1.0 - b2) * grad[k] * grad[k];
                let mh = mom[k] / (1.0 - b1.powi(t as i32));
                let vh = var[k] / (1.0 - b2.powi(t as i32));
                beta[k] -= lr * mh / (vh.sqrt() + eps);
            }
        }
        log::info!("{name}: fitted β {beta:.3?}, loss {best:.4}");
        l.push(best);
    }
    Ok(mean(&l))
}

/// Mean loss of the full method over samples.
fn full_loss<const D: usize>(
    m: &mut Model<D>,
    s: &Samples<D>,
    width: f32,
) -> Result<f64, RunError> {
    let mut l = Vec::new();
    for (a, g) in s.alphas.iter().zip(&s.grids) {
        l.push(grid_loss(m.generate(a)?.data(), g.data(), width));
    }
    Ok(mean(&l))
}

/// `generate --model M --alpha …` for one or many α: the grids, in order. `out_dir` (the batch
/// form's directory) is created once the model has loaded and every α has been checked.
/// `advection`: generate in that form instead of the model's (for comparisons; a model
/// generates best in the form it was trained in).
#[allow(clippy::too_many_arguments)]
pub fn generate(
    model: &Path,
    alphas: &[Vec<f64>],
    outs: &[PathBuf],
    out_dir: Option<&Path>,
    vtk: bool,
    mesh: bool,
    vdb: Option<&Path>,
    advection: Option<Advection>,
) -> Result<f64, RunError> {
    let json: ModelJson = io::read_model_json(&model.join(MODEL_JSON), "defo-train")?;
    let a = (outs, out_dir, vtk, mesh, vdb, advection);
    match json.dim {
        2 => generate_dim::<2>(model, alphas, a),
        3 => generate_dim::<3>(model, alphas, a),
        _ => generate_dim::<4>(model, alphas, a),
    }
}

type GenerateArgs<'a> = (
    &'a [PathBuf],
    Option<&'a Path>,
    bool,
    bool,
    Option<&'a Path>,
    Option<Advection>,
);

/// One grid file of a packed model.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PackedGrid {
    pub file: String,
    /// The largest difference between a stored value and the original (world units).
    pub max_error: f64,
}

/// What `pack` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PackSummary {
    pub grids: Vec<PackedGrid>,
    /// The model directory's size before and after.
    pub bytes_before: u64,
    pub bytes_after: u64,
    /// α at the centre of [0, 1]^N generated by both models: the largest difference between
    /// their SDFs, in world units and in cells of ψ0's grid (its smallest spacing).
    pub generated_max_diff: f64,
    pub generated_max_diff_cells: f64,
}

/// `pack --model DIR -o OUT`: the model with ψ0 and the aligned deformations stored as packed
/// grids (a quarter of the size or less), checked by generating the centre α with both.
pub fn pack(model: &Path, out: &Path) -> Result<PackSummary, RunError> {
    let json: ModelJson = io::read_model_json(&model.join(MODEL_JSON), "defo-train")?;
    match json.dim {
        2 => pack_dim::<2>(model, out),
        3 => pack_dim::<3>(model, out),
        _ => pack_dim::<4>(model, out),
    }
}

fn pack_dim<const D: usize>(dir: &Path, out: &Path) -> Result<PackSummary, RunError> {
    let mut m = Model::<D>::load(dir)?;
    let st = read_grid(&dir.join(&m.json.psi0))?.time_axis;
    let staged = StagedDir::create(out)?;
    let errs = m.save_packed(staged.path(), st)?;
    let mut p = Model::<D>::load(staged.path())?;
    let alpha = vec![0.5f32; m.json.net.n];
    let a = m.generate(&alpha)?.data().to_vec();
    let b = p.generate(&alpha)?.data();
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |d, (x, y)| d.max(f64::from((x - y).abs())));
    let cell = p
        .psi0()
        .spacing()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let s = PackSummary {
        grids: errs
            .into_iter()
            .map(|(file, max_error)| PackedGrid { file, max_error })
            .collect(),
        bytes_before: io::dir_bytes(dir)?,
        bytes_after: io::dir_bytes(staged.path())?,
        generated_max_diff: diff,
        generated_max_diff_cells: diff / cell,
    };
    staged.commit(|_| false)?;
    Ok(s)
}

const VDB_CREATOR: &str = concat!("liquid-dl defo-train ", env!("CARGO_PKG_VERSION"));

fn generate_dim<const D: usize>(
    dir: &Path,
    alphas: &[Vec<f64>],
    (outs, out_dir, vtk, mesh, vdb, advection): GenerateArgs,
) -> Result<f64, RunError> {
    let mut m = Model::<D>::load(dir)?;
    if let Some(a) = advection {
        m.json.advection = a;
    }
    // a 2D+t model generates 2D+t grids (as its ψ0 is)
    let st = read_grid(&dir.join(&m.json.psi0))?.time_axis;
    for a in alphas {
        check_alpha(a, m.json.net.n).map_err(RunError::Usage)?;
    }
    // a directory of SDFs is built beside its target and moved into it once complete
    let staged = out_dir.map(StagedDir::create).transpose()?;
    let outs: Vec<PathBuf> = match &staged {
        Some(s) => outs.iter().map(|o| s.staged(o)).collect(),
        None => outs.to_vec(),
    };
    let mut seconds = 0.0;
    for (a, out) in alphas.iter().zip(&outs) {
        let af: Vec<f32> = a.iter().map(|&x| x as f32).collect();
        let clock = std::time::Instant::now();
        let g = m.generate(&af)?;
        seconds += clock.elapsed().as_secs_f64();
        // an output ending in .vdb is OpenVDB only; --vdb adds OpenVDB beside the .npz
        io::grid::write_sdf(out, g, Some(a), st, None, vdb, VDB_CREATOR)?;
        if mesh || vtk {
            let any = AnyGrid::from_dim(g.clone());
            if mesh {
                let s =
                    crate::sdf::mesh::surfaces(&any, st).map_err(|m| IoError::format(out, m))?;
                io::grid::write_surface_vtk(&out.with_extension(""), &s)?;
            }
            if vtk {
                write_grid_vtk_st(&out.with_extension(""), &any, "sdf", st)?;
            }
        }
    }
    if let Some(s) = staged {
        s.commit(|name| name.starts_with("sdf_"))?;
    }
    Ok(seconds / alphas.len().max(1) as f64)
}

/// The ablation of paper A, fig. 4, on held-out samples: mean tanh losses and each as a fraction
/// of the undeformed ψ0's.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub samples: usize,
    pub tanh_width: f64,
    pub undeformed: f64,
    pub parameter_network: f64,
    pub full: f64,
    pub pca: Option<f64>,
    pub interpolation: Option<f64>,
    /// `--fit-beta K`: β fitted to each sample by K Adam steps from the network's β — what the
    /// deformations allow at best, the parameter network's ceiling.
    pub fitted_beta: Option<f64>,
    pub parameter_network_fraction: f64,
    pub full_fraction: f64,
    pub pca_fraction: Option<f64>,
    pub interpolation_fraction: Option<f64>,
    pub fitted_beta_fraction: Option<f64>,
}

/// `eval --model M TEST_DIR`: the files of TEST_DIR that the model was not trained on.
/// `fit_beta` > 0 also fits β to every sample by that many Adam steps (the parameter network's
/// ceiling).
pub fn eval(
    model: &Path,
    test: &Path,
    include_training: bool,
    fit_beta: usize,
) -> Result<EvalReport, RunError> {
    let json: ModelJson = io::read_model_json(&model.join(MODEL_JSON), "defo-train")?;
    match json.dim {
        2 => eval_dim::<2>(model, test, include_training, fit_beta),
        3 => eval_dim::<3>(model, test, include_training, fit_beta),
        _ => eval_dim::<4>(model, test, include_training, fit_beta),
    }
}

fn eval_dim<const D: usize>(
    dir: &Path,
    test: &Path,
    include_training: bool,
    fit_beta: usize,
) -> Result<EvalReport, RunError> {
    let mut m = Model::<D>::load(dir)?;
    let psi0 = m.deformer.psi0().clone();
    let n = m.json.net.n;
    let mut s = read_samples::<D>(test, &psi0, n, None)?;
    let same_dir = std::path::absolute(test).is_ok_and(|p| p == Path::new(&m.json.data_dir));
    if same_dir && !include_training {
        let keep: Vec<usize> = (0..s.names.len())
            .filter(|&i| !m.json.train.contains(&s.names[i]))
            .collect();
        s = Samples {
            names: keep.iter().map(|&i| s.names[i].clone()).collect(),
            alphas: keep.iter().map(|&i| s.alphas[i].clone()).collect(),
            grids: keep.iter().map(|&i| s.grids[i].clone()).collect(),
        };
        if s.names.is_empty() {
            return Err(RunError::Usage(format!(
                "{}: every grid was used for training; give a test directory or --include-training",
                test.display()
            )));
        }
    }
    let width = m.json.tanh_width as f32;
    let undeformed = mean(
        &s.grids
            .iter()
            .map(|g| grid_loss(psi0.data(), g.data(), width))
            .collect::<Vec<_>>(),
    );
    let parameter_network = param_loss(&mut m, &s, width)?;
    let full = full_loss(&mut m, &s, width)?;
    let fitted_beta = if fit_beta > 0 {
        Some(fitted_beta_loss(&mut m, &s, width, fit_beta)?)
    } else {
        None
    };
    // baselines from the training data
    let data = PathBuf::from(&m.json.data_dir);
    let (pca, interpolation) = match read_samples::<D>(&data, &psi0, n, Some(&m.json.train)) {
        Ok(train) => {
            let basis = pca_basis(&train.grids, 4);
            let pca = mean(
                &s.grids
                    .iter()
                    .map(|g| grid_loss(&basis.project(g.data()), g.data(), width))
                    .collect::<Vec<_>>(),
            );
            let interp = corner_interpolation(&train, &s, width);
            (Some(pca), interp)
        }
        Err(e) => {
            log::warn!("no baselines: the training data is not readable ({e})");
            (None, None)
        }
    };
    let frac = |x: f64| x / undeformed.max(f64::MIN_POSITIVE);
    Ok(EvalReport {
        samples: s.names.len(),
        tanh_width: m.json.tanh_width,
        undeformed,
        parameter_network,
        full,
        pca,
        interpolation,
        fitted_beta,
        parameter_network_fraction: frac(parameter_network),
        full_fraction: frac(full),
        pca_fraction: pca.map(frac),
        interpolation_fraction: interpolation.map(frac),
        fitted_beta_fraction: fitted_beta.map(frac),
    })
}

/// A PCA basis: the mean and the leading eigenvectors of the training grids' covariance.
pub struct Pca {
    mean: Vec<f32>,
    vectors: Vec<Vec<f32>>,
}

impl Pca {
    /// The mean plus the projection onto the basis (the paper re-projects each reference).
    pub fn project(&self, x: &[f32]) -> Vec<f32> {
        let mut out = self.mean.clone();
        for v in &self.vectors {
            let c: f64 = x
                .iter()
                .zip(&self.mean)
                .zip(v)
                .map(|((&a, &m), &e)| ((a - m) * e) as f64)
                .sum();
            for (o, &e) in out.iter_mut().zip(v) {
                *o += c as f32 * e;
            }
        }
        out
    }
}

/// The mean and `k` leading principal directions, from the eigenvectors of the Gram matrix
/// (cyclic Jacobi).
pub fn pca_basis<const D: usize>(grids: &[Grid<D>], k: usize) -> Pca {
    let m = grids.len();
    let p = grids[0].num_nodes();
    let mut mean = vec![0f32; p];
    for g in grids {
        for (a, &b) in mean.iter_mut().zip(g.data()) {
            *a += b / m as f32;
        }
    }
    let centred: Vec<Vec<f32>> = grids
        .iter()
        .map(|g| g.data().iter().zip(&mean).map(|(a, b)| a - b).collect())
        .collect();
    let mut gram = vec![0f64; m * m];
    for i in 0..m {
        for j in i..m {
            let d: f64 = centred[i]
                .iter()
                .zip(&centred[j])
                .map(|(a, b)| (a * b) as f64)
                .sum();
            gram[i * m + j] = d;
            gram[j * m + i] = d;
        }
    }
    let (vals, vecs) = jacobi_eigen(gram, m);
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let vectors = order
        .iter()
        .take(k.min(m))
        .filter(|&&j| vals[j] > 1e-9)
        .map(|&j| {
            let mut v = vec![0f32; p];
            for i in 0..m {
                let c = vecs[i * m + j] as f32;
                for (o, &x) in v.iter_mut().zip(&centred[i]) {
                    *o += c * x;
                }
            }
            let norm = v.iter().map(|x| (x * x) as f64).sum::<f64>().sqrt() as f32;
            v.iter_mut().for_each(|x| *x /= norm.max(f32::MIN_POSITIVE));
            v
        })
        .collect();
    Pca { mean, vectors }
}

/// Eigenvalues and eigenvectors (columns of the returned row-major matrix) of a symmetric
/// matrix, by cyclic Jacobi rotations.
pub fn jacobi_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum();
        let scale: f64 = (0..n)
            .map(|i| a[i * n + i] * a[i * n + i])
            .sum::<f64>()
            .max(1e-300);
        if off <= 1e-22 * scale {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

/// The validation and training indices of samples with these α: `fraction` of them (none for
/// fewer than 5 samples), chosen by `seed`. Samples at the parameter cube's corners always train:
/// the end-point deformations were computed from them, and the corner-interpolation baseline is
/// built from them.
fn split(alphas: &[Vec<f32>], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let n = alphas.len();
    let (corners, candidates): (Vec<usize>, Vec<usize>) = shuffled(n, seed)
        .into_iter()
        .partition(|&i| near_corner(&alphas[i]));
    let nval = if n >= 5 {
        ((n as f64 * fraction).round() as usize).min(candidates.len())
    } else {
        0
    };
    let train = corners
        .into_iter()
        .chain(candidates[nval..].iter().copied());
    (candidates[..nval].to_vec(), train.collect())
}

/// How near (Euclidean, in α) a sample must be to a corner of the parameter cube to stand for it.
const CORNER_TOL: f32 = 0.05;

/// Whether α lies within [`CORNER_TOL`] of a corner of [0, 1]^N.
fn near_corner(a: &[f32]) -> bool {
    a.iter()
        .map(|&x| x.min(1.0 - x).powi(2))
        .sum::<f32>()
        .sqrt()
        <= CORNER_TOL
}

/// Mean loss of the multilinear interpolation of the 2^N corner SDFs (the training grids nearest
/// the corners of [0, 1]^N); None when some corner is farther than [`CORNER_TOL`] from every sample.
fn corner_interpolation<const D: usize>(
    train: &Samples<D>,
    test: &Samples<D>,
    width: f32,
) -> Option<f64> {
    let n = train.alphas[0].len();
    let corners: Vec<usize> = (0..1usize << n)
        .map(|c| {
            let want: Vec<f32> = (0..n).map(|a| ((c >> a) & 1) as f32).collect();
            let (i, d) = train
                .alphas
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    (
                        i,
                        a.iter()
                            .zip(&want)
                            .map(|(x, y)| (x - y).powi(2))
                            .sum::<f32>(),
                    )
                })
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .expect("training samples");
            (d.sqrt() <= CORNER_TOL).then_some(i)
        })
        .collect::<Option<_>>()?;
    let p = train.grids[0].num_nodes();
    let losses: Vec<f64> = test
        .alphas
        .iter()
        .zip(&test.grids)
        .map(|(a, g)| {
            let mut mix = vec![0f32; p];
            for (c, &i) in corners.iter().enumerate() {
                let w: f32 = (0..n)
                    .map(|k| if (c >> k) & 1 == 1 { a[k] } else { 1.0 - a[k] })
                    .product();
                for (o, &x) in mix.iter_mut().zip(train.grids[i].data()) {
                    *o += w * x;
                }
            }
            grid_loss(&mix, g.data(), width)
        })
        .collect();
    Some(mean(&losses))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4D model with untrained networks on a moving sphere (the deformation network's random
    /// weights give a nonzero w), for each refinement and advection.
    fn toy_model(refinement: Refinement, advection: Advection) -> Model<4> {
        let n = 11;
        let h = 1.0 / (n - 1) as f64;
        let psi0 = Grid::<4>::from_fn([n; 4], [0.0; 4], [h; 4], |p| {
            let c = [0.45 + 0.1 * p[3], 0.5, 0.5];
            let d: f64 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
            (d.sqrt() - 0.25) as f32
        })
        .unwrap();
        let u = Grid::<4>::from_fn_comps([6; 4], [0.0; 4], [0.2; 4], 4, |p, o| {
            for a in 0..4 {
                o[a] = (0.05 * (3.0 * p[(a + 1) % 4] + a as f64).sin()) as f32;
            }
        })
        .unwrap();
        let cell = 1.0 / 7.0;
        let json = serde_json::json!({
            "tool": "defo-train", "version": "test", "dim": 4,
            "net": {"n": 1, "dim": 4, "hidden_param": 8, "hidden_defo": 8, "base": [2, 2, 2, 2],
                    "channels": [4, 4, 4], "cell": [cell, cell, cell, cell]},
            "tanh_width": 0.3, "gradient": "forward", "refinement": refinement,
            "advection": advection, "lr": 1e-3, "batch": 1, "gamma1": 0.0, "gamma2": 0.0,
            "steps_param": 1, "steps_defo": 1, "psi0": "psi0.npz", "aligned": ["ustar_1.npz"],
            "data_dir": "", "train": [], "validation": [], "seed": 3, "history": []
        });
        let json: ModelJson = serde_json::from_value(json).unwrap();
        Model::build(json, Deformer::new(psi0, vec![u]).unwrap()).unwrap()
    }

    #[test]
    fn time_node_wise_generation_equals_generate_in_every_form() {
        // what serve does for a drag (one time node, then the rest) is what generate makes,
        // for both refinements and both advection forms; and the forms differ only slightly
        let alpha = [0.3f32];
        let mut whole = Vec::new();
        for r in [Refinement::Constant, Refinement::Smooth] {
            for a in [Advection::Fused, Advection::TwoPass] {
                let mut m = toy_model(r, a);
                let g = m.generate(&alpha).unwrap().data().to_vec();
                m.prepare(&alpha, true).unwrap();
                m.fill_time(4..5).unwrap();
                let t = m.fill_time(0..11).unwrap().data().to_vec();
                assert!(
                    g == t,
                    "{r:?} {a:?}: time node by node differs from generate"
                );
                assert!(g != m.psi0().data(), "{r:?} {a:?}: nothing deformed ψ0");
                whole.push(g);
            }
        }
        for (f, t) in [(0, 1), (2, 3)] {
            let d = whole[f].iter().zip(&whole[t]).map(|(x, y)| (x - y).abs());
            let d = d.fold(0f32, f32::max);
            assert!(d > 0.0 && d < 0.02, "fused against two-pass: {d}");
        }
    }

    /// Hand-computed: all liquid (φ = -1) on [-1, 2]² in a [0, 1]² tank; outside a node is its
    /// distance from the tank (corner: diagonal), inside the depth is capped by the nearest
    /// wall; a 2D+t grid leaves its time axis alone; doing a part twice changes nothing.
    #[test]
    fn keep_in_tank_is_the_intersection_with_the_tanks_box() {
        let tank = Tank {
            min: vec![0.0, 0.0],
            max: vec![1.0, 1.0],
        };
        let mut g = Grid::<2>::from_fn([7, 7], [-1.0; 2], [0.5; 2], |_| -1.0).unwrap();
        let n = g.data().len();
        keep_in_tank(&mut g, &tank, 0..n);
        let at = |g: &Grid<2>, i: usize, j: usize| g.data()[i + 7 * j];
        assert_eq!(at(&g, 0, 3), 1.0); // (-1, 0.5): 1 left of the wall
        assert!((at(&g, 0, 0) - 2f32.sqrt()).abs() < 1e-6); // (-1, -1): the corner's diagonal
        assert_eq!(at(&g, 3, 3), -0.5); // (0.5, 0.5): half a unit from every wall
        assert_eq!(at(&g, 2, 3), 0.0); // (0, 0.5): on the wall
        let once = g.clone();
        keep_in_tank(&mut g, &tank, 0..n / 2);
        assert_eq!(g, once);
        // 2D+t: x and y are spatial, the last axis (t from -1 to 2) is not
        let mut st = Grid::<3>::from_fn([7, 7, 7], [-1.0; 3], [0.5; 3], |_| -1.0).unwrap();
        let m = st.data().len();
        keep_in_tank(&mut st, &tank, 0..m);
        for k in 0..7 {
            assert_eq!(st.data()[3 + 7 * 3 + 49 * k], -0.5, "time node {k}");
        }
    }

    #[test]
    fn split_holds_out_the_fraction_and_never_a_corner() {
        // a 6 × 6 α grid: 4 corners among 36 samples, 4 held out
        let alphas: Vec<Vec<f32>> = (0..36)
            .map(|k| vec![(k / 6) as f32 / 5.0, (k % 6) as f32 / 5.0])
            .collect();
        for seed in 0..50 {
            let (val, train) = split(&alphas, 0.1, seed);
            assert_eq!(val.len(), 4, "seed {seed}");
            let mut all: Vec<usize> = val.iter().chain(&train).copied().collect();
            all.sort();
            assert_eq!(
                all,
                (0..36).collect::<Vec<_>>(),
                "a partition (seed {seed})"
            );
            for c in [0, 5, 30, 35] {
                assert!(train.contains(&c), "corner {c} held out (seed {seed})");
            }
        }
        // the held-out set depends on the seed
        assert_ne!(split(&alphas, 0.1, 0).0, split(&alphas, 0.1, 1).0);
        assert!(
            split(&alphas[..4], 0.5, 0).0.is_empty(),
            "too few to hold out"
        );
    }

    #[test]
    fn jacobi_finds_the_eigenpairs_of_a_known_matrix() {
        // [[2, 1], [1, 2]]: eigenvalues 1 and 3
        let (vals, vecs) = jacobi_eigen(vec![2.0, 1.0, 1.0, 2.0], 2);
        let mut v = vals.clone();
        v.sort_by(f64::total_cmp);
        assert!((v[0] - 1.0).abs() < 1e-12 && (v[1] - 3.0).abs() < 1e-12);
        let j = if vals[0] > vals[1] { 0 } else { 1 };
        assert!((vecs[j].abs() - 0.5f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn pca_reproduces_grids_in_the_span() {
        let base = |f: fn(f64) -> f64| {
            Grid::<2>::from_fn([8, 8], [0.0; 2], [1.0; 2], move |p| {
                f(p[0] + 2.0 * p[1]) as f32
            })
            .unwrap()
        };
        let (a, b) = (base(|x| x.sin()), base(|x| (0.3 * x).cos()));
        let mix = |s: f32, t: f32| {
            let d: Vec<f32> = a
                .data()
                .iter()
                .zip(b.data())
                .map(|(x, y)| s * x + t * y)
                .collect();
            Grid::from_vec([8, 8], [0.0; 2], [1.0; 2], 1, d).unwrap()
        };
        let train = vec![mix(1.0, 0.0), mix(0.0, 1.0), mix(0.0, 0.0), mix(1.0, 1.0)];
        let pca = pca_basis(&train, 4);
        let test = mix(0.3, 1.7);
        let back = pca.project(test.data());
        for (x, y) in back.iter().zip(test.data()) {
            assert!((x - y).abs() < 1e-4);
        }
    }
}
