//! Training loops of FFAN's networks (`clothcorr train flownet|picknet`): 3DFlowNet with the
//! thesis' weighted L2 on the mesh graph, 3DPickNet1/2 with weighted BCE, Adam, a validation
//! split, atomic safetensors checkpoints, loss curves as CSV and PNG, resumable runs.
//!
//! Determinism: the sample of step `s` is drawn from a `ChaCha8Rng` seeded by (seed, s), so a
//! resumed run sees the samples an uninterrupted run would. What a resume does not restore is
//! Adam's moment estimates (they restart from zero), so resumed weights are close to, not the
//! same bits as, an uninterrupted run's.
//!
//! Privileged information: the networks run on the simulator's mesh graph (its edges), as the
//! thesis does; a real camera gives no such graph.

mod plot;

pub use clothcorr_nets::layers::BlockKind;
pub use clothcorr_nets::models::{
    FlowHead, FlowNet3dConfig, GlobalContext, NodeDegree, Octaves, PickNet3dConfig, PickOutput,
};
pub use plot::write_loss_png;

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::NetsError;
use clothcorr_nets::layers::GraphEdges;
use clothcorr_nets::models::{
    FlowNet3d, PickNet3d, mesh_graph, weighted_flow_loss, with_no_pick_logit,
};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_policies::ffan::features::{
    PICK_SIGMA_M, first_pick_channel, goal_layer_channels, pick_features, takes_goal_layers,
};
use clothcorr_tasks::metrics::grid_symmetries;
use clothcorr_tasks::{FoldData, FoldSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Errors of training: each names the file or setting and the fix.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("training data {path}: {problem}")]
    Data { path: PathBuf, problem: String },
    #[error(transparent)]
    Nets(#[from] NetsError),
    #[error("invalid training setting: {0}")]
    Config(String),
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {problem}; delete the output folder to start afresh")]
    Checkpoint { path: PathBuf, problem: String },
}

/// Settings of a training run (stored with every checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Total optimiser steps (a resumed run stops here too).
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// Adam learning rate (thesis: 1e-3).
    pub lr: f64,
    /// Learning rate at the last step: the rate falls from `lr` to this along a half cosine
    /// (`None`: constant `lr`, the thesis). A run's checkpoint states without it read as `None`.
    #[serde(default)]
    pub lr_end: Option<f64>,
    /// Loss weight of the ground-truth pick particles relative to the others.
    pub pick_weight: f32,
    /// Share of the samples held out for validation (the last ones).
    pub val_fraction: f32,
    /// Validation samples scored at each evaluation (the first of the held-out ones).
    pub val_samples: usize,
    /// Evaluate and write a checkpoint every this many steps.
    pub checkpoint_every: usize,
    pub seed: u64,
    /// Use at most this many samples of the dataset.
    pub limit: Option<usize>,
    /// Flow net only: when the observation looks the same under some of the towel's grid
    /// symmetries (the flat towel: all 8), take as the target the relabelled ground-truth flow
    /// closest to the prediction ([`SYMMETRY_TOLERANCE_M`]). Off (the thesis, and runs saved
    /// before the field): always the flow of the generator's labels, which for a flat towel and
    /// a turned goal is one of several flows the inputs cannot tell apart.
    #[serde(default)]
    pub symmetric_flow: bool,
    /// Pick nets only: the flow network whose estimate (FFAN's pipeline: K = 1, RANSAC
    /// alignment) the pick nets are trained on, so that they learn the flow they will be given;
    /// `None`: the ground truth (the thesis).
    #[serde(default)]
    pub flow_net: Option<PathBuf>,
    /// Pick nets only: two more input channels from the goal cloud ([`goal_layer_channels`]).
    /// Off (the thesis, and runs saved before the field): `[xyz, flow]`.
    #[serde(default)]
    pub goal_layers: bool,
    /// Flow net only: start from these weights instead of a seeded initialisation (fine-tuning,
    /// e.g. a decaying learning rate after a constant one); the architecture is the file's,
    /// which must equal the run's. `None` (and runs saved before the field): from scratch.
    #[serde(default)]
    pub init: Option<PathBuf>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch: 1,
            lr: 1e-3,
            lr_end: None,
            pick_weight: 10.0,
            val_fraction: 0.1,
            val_samples: 16,
            checkpoint_every: 100,
            seed: 0,
            limit: None,
            symmetric_flow: false,
            flow_net: None,
            goal_layers: false,
            init: None,
        }
    }
}

impl TrainConfig {
    /// The learning rate of step `step` (0-based): `lr`, or the half-cosine decay to `lr_end`.
    pub fn learning_rate(&self, step: usize) -> f64 {
        match self.lr_end {
            None => self.lr,
            Some(end) => {
                let t = step as f64 / self.steps.saturating_sub(1).max(1) as f64;
                end + 0.5 * (self.lr - end) * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }

    fn validate(&self) -> Result<(), TrainError> {
        let bad = |s: &str| Err(TrainError::Config(s.to_owned()));
        if self.steps == 0 || self.batch == 0 || self.checkpoint_every == 0 || self.val_samples == 0
        {
            return bad(
                "--steps, --batch, --checkpoint-every and --val-samples must be at least 1",
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("--lr must be finite and positive");
        }
        if let Some(end) = self.lr_end
            && !(end.is_finite() && end > 0.0 && end <= self.lr)
        {
            return bad("--lr-end must be finite, positive and at most --lr");
        }
        if !(self.pick_weight.is_finite() && self.pick_weight >= 1.0) {
            return bad("--pick-weight must be finite and at least 1");
        }
        if !(0.0..0.9).contains(&self.val_fraction) {
            return bad("--val-fraction must be in [0, 0.9)");
        }
        Ok(())
    }
}

/// One row of a loss curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossRow {
    pub step: usize,
    /// Mean training loss over the steps since the previous row.
    pub train: f64,
    /// Validation loss (the same loss, unweighted for the flow net).
    pub val: f64,
    /// Validation score in words of the task: mean flow end-point error, mm (flow net), or
    /// mean distance of the predicted first pick to the nearest true pick, mm (pick nets).
    pub val_mm: f64,
    /// Seconds of training so far.
    pub seconds: f64,
}

/// The state a checkpoint records next to its weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    pub config: TrainConfig,
    pub data: PathBuf,
    pub train_samples: usize,
    pub val_samples: usize,
    pub curve: Vec<LossRow>,
    pub seconds: f64,
}

/// What a training run reports per step (for a progress bar).
pub struct Progress {
    pub step: usize,
    pub steps: usize,
    pub loss: f64,
    pub last: Option<LossRow>,
}

fn write_err(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Write { path: path.to_owned(), source }
}

fn tensor3(values: Vec<f32>, dims: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values, dims), device)
}

fn tensor2(values: Vec<f32>, dims: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, dims), device)
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap_or_default()
}

fn host2(t: Tensor<2>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap_or_default()
}

/// The samples of step `step`: drawn from `range` by a generator seeded by (seed, step).
fn step_samples(
    seed: u64,
    step: usize,
    batch: usize,
    range: &std::ops::Range<usize>,
) -> Vec<usize> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    (0..batch).map(|_| rng.random_range(range.clone())).collect()
}

/// Per-particle loss weights: 1, and `pick_weight` on the picked particles.
fn pick_weights(sample: &FoldSample, n: usize, pick_weight: f32) -> Vec<f32> {
    let mut w = vec![1.0; n];
    for &p in &sample.picks {
        w[p] = pick_weight;
    }
    w
}

/// How far (m) the particle that a grid symmetry puts in another's place may lie from that
/// particle's image under the symmetry's map of the plane for the observation to count as
/// symmetric ([`FoldSample::symmetries_of_obs`]): the flat towel settles to within micrometres
/// of its mirror images, while a fold moves some particle by centimetres.
pub const SYMMETRY_TOLERANCE_M: f32 = 0.002;

/// The flow target and loss weights of `sample` for the prediction `pred` (`N × 3`): the
/// ground truth, or with `(symmetries, candidates)` the relabelling among `symmetries[c]` for
/// `c` in `candidates` (those under which the observation is a mirror or turn of itself,
/// [`FoldSample::symmetries_of_obs`]) whose flow is closest to `pred` in the weighted squared
/// error.
fn flow_target(
    sample: &FoldSample,
    pred: &[f32],
    symmetries: Option<(&[Vec<u32>], &[usize])>,
    pick_weight: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = sample.obs.len() / 3;
    let plain = || (sample.flow(), pick_weights(sample, n, pick_weight));
    let Some((symmetries, candidates)) = symmetries else { return plain() };
    let mut best: Option<(f64, Vec<f32>, Vec<f32>)> = None;
    for &s in candidates {
        let perm = &symmetries[s];
        let flow = sample.flow_relabelled(perm);
        // The particle that plays the picked one's part is the one whose place it takes.
        let w: Vec<f32> = perm
            .iter()
            .map(|src| if sample.picks.contains(&(*src as usize)) { pick_weight } else { 1.0 })
            .collect();
        let err: f64 = flow
            .chunks_exact(3)
            .zip(pred.chunks_exact(3))
            .zip(&w)
            .map(|((f, p), &w)| {
                f64::from(w) * (0..3).map(|c| f64::from(f[c] - p[c]).powi(2)).sum::<f64>()
            })
            .sum();
        if best.as_ref().is_none_or(|(e, _, _)| err < *e) {
            best = Some((err, flow, w));
        }
    }
    best.map_or_else(plain, |(_, flow, w)| (flow, w))
}

/// The paths of a run's files in `out`: weights, state, CSV, PNG.
pub fn run_files(out: &Path, name: &str) -> [PathBuf; 4] {
    [
        out.join(format!("{name}.safetensors")),
        out.join(format!("{name}_state.json")),
        out.join(format!("{name}_loss.csv")),
        out.join(format!("{name}_loss.png")),
    ]
}

/// Logs a checkpoint's row (`RUST_LOG=info`), adds it to the curve and rewrites the run's state,
/// CSV and PNG beside the weights (which the caller has just saved), so a resumed run and a
/// reader see the same curve.
fn record_checkpoint(
    run: &str,
    state: &mut TrainState,
    row: LossRow,
    state_path: &Path,
    csv_path: &Path,
    png_path: &Path,
) -> Result<(), TrainError> {
    tracing::info!(step = row.step, train = row.train, val = row.val, val_mm = row.val_mm, run);
    state.curve.push(row);
    state.seconds = row.seconds;
    save_state(state_path, state)?;
    write_csv(csv_path, &state.curve)?;
    write_loss_png(png_path, &state.curve).map_err(write_err(png_path))
}

fn save_state(path: &Path, state: &TrainState) -> Result<(), TrainError> {
    let text =
        serde_json::to_string_pretty(state).map_err(|e| TrainError::Config(e.to_string()))?;
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(write_err(path))
}

fn load_state(path: &Path) -> Result<Option<TrainState>, TrainError> {
    match std::fs::read_to_string(path) {
        Ok(t) => serde_json::from_str(&t)
            .map(Some)
            .map_err(|e| TrainError::Checkpoint { path: path.to_owned(), problem: e.to_string() }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(TrainError::Checkpoint { path: path.to_owned(), problem: e.to_string() }),
    }
}

fn write_csv(path: &Path, curve: &[LossRow]) -> Result<(), TrainError> {
    let mut text = String::from("step,train_loss,val_loss,val_mm,seconds\n");
    for r in curve {
        text.push_str(&format!(
            "{},{:.6e},{:.6e},{:.4},{:.1}\n",
            r.step, r.train, r.val, r.val_mm, r.seconds
        ));
    }
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(write_err(path))
}

/// Resumes `state` from `state_path` if there is one made with the same data and settings
/// (other than `steps`); else a fresh state.
fn resume_or_start(
    state_path: &Path,
    config: &TrainConfig,
    data: &FoldData,
    train: usize,
    val: usize,
) -> Result<TrainState, TrainError> {
    if let Some(old) = load_state(state_path)? {
        let same = TrainConfig { steps: config.steps, ..old.config.clone() } == *config;
        if !same || old.data != data.dir {
            return Err(TrainError::Checkpoint {
                path: state_path.to_owned(),
                problem: format!(
                    "made with other settings or data ({:?} on {}); use another --out",
                    old.config,
                    old.data.display()
                ),
            });
        }
        return Ok(TrainState { config: config.clone(), ..old });
    }
    Ok(TrainState {
        step: 0,
        config: config.clone(),
        data: data.dir.clone(),
        train_samples: train,
        val_samples: val,
        curve: Vec::new(),
        seconds: 0.0,
    })
}

/// Sets every sample's [`FoldSample::pick_flow`] to the flow FFAN's pipeline estimates with
/// the 3DFlowNet weights at `flow_net` (K = 1 pass, RANSAC alignment of the goal, a second
/// pass), so that the pick nets can be trained on the flow they are given at run time.
pub fn estimate_pick_flows(
    data: &mut FoldData,
    flow_net: &Path,
    on_sample: &mut dyn FnMut(usize),
) -> Result<(), TrainError> {
    use clothcorr_policies::ffan::net::NetFlow;
    use clothcorr_policies::ffan::{Ffan, FfanParams, FlowPickSelector};
    let estimator =
        NetFlow::load(flow_net).map_err(|e| TrainError::Config(format!("--flow-net: {e}")))?;
    let mut ffan = Ffan::new(
        "ffan",
        Box::new(estimator),
        Box::new(FlowPickSelector::default()),
        FfanParams::default(),
    );
    let mesh = data.mesh.clone();
    for (i, s) in data.samples.iter_mut().enumerate() {
        let (obs, goal) = (points(&s.obs), points(&s.goal));
        let plan = ffan
            .plan(&obs, &goal, &mesh)
            .map_err(|e| TrainError::Config(format!("--flow-net on sample {i}: {e}")))?;
        s.pick_flow = Some(plan.flow.iter().flat_map(|f| [f.x, f.y, f.z]).collect());
        on_sample(i);
    }
    Ok(())
}

/// What a cache of estimated flows was made from: the flow net's file (its length and CRC-32),
/// the samples (the CRC-32 of their observed and goal positions) and their shape.
fn pick_flow_key(data: &FoldData, flow_net: &Path) -> Result<[u64; 5], TrainError> {
    let bytes = std::fs::read(flow_net)
        .map_err(|e| TrainError::Config(format!("--flow-net {}: {e}", flow_net.display())))?;
    let mut samples = crc32fast::Hasher::new();
    for s in &data.samples {
        for v in s.obs.iter().chain(&s.goal) {
            samples.update(&v.to_le_bytes());
        }
    }
    Ok([
        u64::from(crc32fast::hash(&bytes)),
        bytes.len() as u64,
        u64::from(samples.finalize()),
        data.samples.len() as u64,
        data.mesh.len() as u64,
    ])
}

/// [`estimate_pick_flows`], kept in `cache` (an `.npz`: `flow`, `[samples, particles, 3]` f32,
/// metres; `key`, what it was made from) so that a resumed or repeated run skips the estimates
/// (about 11 minutes for 8192 samples on 2 cores). A cache made from another flow net or other
/// samples is recomputed and overwritten. Returns whether the flows came from the cache.
pub fn estimate_pick_flows_cached(
    data: &mut FoldData,
    flow_net: &Path,
    cache: &Path,
    on_sample: &mut dyn FnMut(usize),
) -> Result<bool, TrainError> {
    use ndarray::{Array1, Array3};
    let key = pick_flow_key(data, flow_net)?;
    let (count, n) = (data.samples.len(), data.mesh.len());
    let cached = (|| -> Option<Array3<f32>> {
        let mut npz = ndarray_npy::NpzReader::new(std::fs::File::open(cache).ok()?).ok()?;
        let k: Array1<u64> = npz.by_name("key").ok()?;
        let flow: Array3<f32> = npz.by_name("flow").ok()?;
        (k.as_slice()? == key && flow.dim() == (count, n, 3)).then_some(flow)
    })();
    if let Some(flow) = cached {
        for (s, f) in data.samples.iter_mut().zip(flow.outer_iter()) {
            s.pick_flow = Some(f.iter().copied().collect());
        }
        tracing::info!(cache = %cache.display(), "pick nets' input flows read from the cache");
        return Ok(true);
    }
    estimate_pick_flows(data, flow_net, on_sample)?;
    let flat = data.samples.iter().flat_map(|s| s.pick_flow.iter().flatten().copied()).collect();
    let flow = Array3::from_shape_vec((count, n, 3), flat)
        .map_err(|e| TrainError::Config(format!("estimated flows: {e}")))?;
    clothcorr_io::write_npz_atomic(cache, |npz| {
        npz.add("key", &Array1::from_vec(key.to_vec()))?;
        npz.add("flow", &flow)
    })
    .map_err(write_err(cache))?;
    Ok(false)
}

/// The examples of `data` as a [`clothcorr_policies::ffan::bank::PickBank`] with descriptors on about
/// `grid × grid` particles: each sample's observation, its goal as the policy will see it
/// (observation + [`FoldSample::pick_flow`] when the flows were estimated, else the true goal)
/// and its picked particles.
pub fn build_pick_bank(
    data: &FoldData,
    grid: usize,
) -> Result<clothcorr_policies::ffan::bank::PickBank, TrainError> {
    let mut bank = clothcorr_policies::ffan::bank::PickBank::new(&data.mesh, grid);
    for (i, s) in data.samples.iter().enumerate() {
        let obs = points(&s.obs);
        let goal = match &s.pick_flow {
            Some(f) => obs
                .iter()
                .zip(f.chunks_exact(3))
                .map(|(p, f)| p + nalgebra::Vector3::new(f[0], f[1], f[2]))
                .collect(),
            None => points(&s.goal),
        };
        bank.push(&obs, &goal, &s.picks, &s.places).map_err(|e| TrainError::Data {
            path: data.dir.clone(),
            problem: format!("sample {i}: {e}"),
        })?;
    }
    Ok(bank)
}

/// Trains 3DFlowNet on `data` into `out` (`flownet.safetensors`, `flownet_state.json`,
/// `flownet_loss.csv`, `flownet_loss.png`); resumes from them when present.
pub fn train_flownet(
    data: &FoldData,
    out: &Path,
    config: &TrainConfig,
    model_config: &FlowNet3dConfig,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    train_flownet_as(data, out, "flownet", config, model_config, on_step)
}

/// [`train_flownet`] into files named `NAME.safetensors`, `NAME_state.json`, ... (e.g.
/// `flownet_aligned`, the second-pass net FFAN uses after alignment when it is there).
pub fn train_flownet_as(
    data: &FoldData,
    out: &Path,
    name: &str,
    config: &TrainConfig,
    model_config: &FlowNet3dConfig,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    config.validate()?;
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(TrainError::Config(format!(
            "run name `{name}`: use letters, digits, `_` and `-` only (it names the files)"
        )));
    }
    std::fs::create_dir_all(out).map_err(write_err(out))?;
    let [weights_path, state_path, csv_path, png_path] = run_files(out, name);
    let (train, val) = data.split(config.val_fraction);
    let mut state = resume_or_start(&state_path, config, data, train.len(), val.len())?;
    let device = Device::default().autodiff();
    let mut model: FlowNet3d = if state.step > 0 {
        load_model::<FlowNet3d>(&weights_path, &device)?.0
    } else if let Some(init) = &config.init {
        let (model, init_config) = load_model::<FlowNet3d>(init, &device)?;
        if init_config != *model_config {
            return Err(TrainError::Config(format!(
                "--init {} is a FlowNet3d of {init_config:?}, not the {model_config:?} these \
                 flags ask for; give the architecture flags it was trained with",
                init.display()
            )));
        }
        model
    } else {
        // Seeded, so that the same command gives the same weights.
        model_config.init_seeded(&device, config.seed)?
    };
    let n = data.mesh.len();
    let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &device)?
        .repeat(config.batch)
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let val_graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &Device::default())?;
    let val_idx: Vec<usize> = val.clone().take(config.val_samples).collect();
    let mut optim = AdamConfig::new().init();
    let started = Instant::now();
    let base_seconds = state.seconds;
    let (mut sum, mut count) = (0.0f64, 0usize);
    let symmetries = config.symmetric_flow.then(|| grid_symmetries(&data.mesh));
    // Each training observation's symmetries, found once (an observation never changes).
    let candidates: Vec<Vec<usize>> = match &symmetries {
        Some(symmetries) => {
            let found: Vec<Vec<usize>> = data
                .samples
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    if train.contains(&k) {
                        s.symmetries_of_obs(symmetries, SYMMETRY_TOLERANCE_M)
                    } else {
                        Vec::new()
                    }
                })
                .collect();
            let symmetric = found.iter().filter(|c| c.len() > 1).count();
            tracing::info!(
                "symmetric flow targets: {symmetric} of {} training observations are symmetric",
                train.len()
            );
            found
        }
        None => Vec::new(),
    };
    while state.step < config.steps {
        let picks = step_samples(config.seed, state.step, config.batch, &train);
        let (mut obs, mut goal) = (Vec::new(), Vec::new());
        for &k in &picks {
            obs.extend_from_slice(&data.samples[k].obs);
            goal.extend_from_slice(&data.samples[k].goal);
        }
        let b = config.batch;
        let pred = model.forward(
            tensor3(obs, [b, n, 3], &device),
            tensor3(goal, [b, n, 3], &device),
            &graph,
        )?;
        // The prediction picks the target among the symmetric ones, so it is read first.
        let pred_host = if symmetries.is_some() { host(pred.clone()) } else { Vec::new() };
        let (mut flow, mut w) = (Vec::new(), Vec::new());
        for (i, &k) in picks.iter().enumerate() {
            let p = pred_host.get(3 * n * i..3 * n * (i + 1)).unwrap_or(&[]);
            let sym = symmetries.as_deref().map(|all| (all, candidates[k].as_slice()));
            let (f, wt) = flow_target(&data.samples[k], p, sym, config.pick_weight);
            flow.extend(f);
            w.extend(wt);
        }
        let loss = weighted_flow_loss(
            pred,
            tensor3(flow, [b, n, 3], &device),
            tensor2(w, [b, n], &device),
        )?;
        let value = f64::from(loss.clone().into_scalar::<f32>());
        if !value.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss became {value} at step {}; lower --lr",
                state.step
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(config.learning_rate(state.step), model, grads);
        state.step += 1;
        sum += value;
        count += 1;
        let mut last = None;
        if state.step % config.checkpoint_every == 0 || state.step == config.steps {
            let valid = model.valid();
            let (val_loss, val_mm) = flow_error(&valid, data, &val_idx, &val_graph, 1)?;
            let row = LossRow {
                step: state.step,
                train: sum / count.max(1) as f64,
                val: val_loss,
                val_mm,
                seconds: base_seconds + started.elapsed().as_secs_f64(),
            };
            (sum, count) = (0.0, 0);
            save_model(&valid, model_config, &weights_path)?;
            record_checkpoint(name, &mut state, row, &state_path, &csv_path, &png_path)?;
            last = Some(row);
        }
        on_step(&Progress { step: state.step, steps: config.steps, loss: value, last });
    }
    Ok(state)
}

/// Mean squared flow error per coordinate (the thesis' unweighted Eq. 4.1 divided by 3N) and
/// the mean end-point error in mm of `model` with `k` iterations on the samples `idx`.
pub fn flow_error(
    model: &FlowNet3d,
    data: &FoldData,
    idx: &[usize],
    graph: &GraphEdges,
    k: usize,
) -> Result<(f64, f64), TrainError> {
    let device = Device::default();
    let n = data.mesh.len();
    let (mut mse, mut epe) = (0.0f64, 0.0f64);
    for &i in idx {
        let s = &data.samples[i];
        let pred = model.forward_iterative(
            tensor3(s.obs.clone(), [1, n, 3], &device),
            tensor3(s.goal.clone(), [1, n, 3], &device),
            graph,
            k,
        )?;
        let pred = host(pred);
        let truth = s.flow();
        let mut sq = 0.0f64;
        let mut ep = 0.0f64;
        for p in 0..n {
            let d: f64 =
                (0..3).map(|a| f64::from(pred[3 * p + a] - truth[3 * p + a]).powi(2)).sum();
            sq += d;
            ep += d.sqrt();
        }
        mse += sq / (3 * n) as f64;
        epe += ep / n as f64 * 1e3;
    }
    let m = idx.len().max(1) as f64;
    Ok((mse / m, epe / m))
}

/// The soft pick labels of `picks` on `points`: the largest Gaussian (σ = [`PICK_SIGMA_M`]/2)
/// of the distance to a pick.
fn soft_labels(points: &[nalgebra::Point3<f32>], picks: &[usize]) -> Vec<f32> {
    let s2 = 2.0 * (PICK_SIGMA_M / 2.0).powi(2);
    points
        .iter()
        .map(|p| {
            picks.iter().map(|&k| (-(p - points[k]).norm_squared() / s2).exp()).fold(0.0, f32::max)
        })
        .collect()
}

fn points(flat: &[f32]) -> Vec<nalgebra::Point3<f32>> {
    flat.chunks_exact(3).map(|c| nalgebra::Point3::new(c[0], c[1], c[2])).collect()
}

fn weighted_bce(logits: Tensor<2>, labels: Tensor<2>, weights: Tensor<2>) -> Tensor<1> {
    let l =
        logits.clone().clamp_min(0.0) - logits.clone() * labels + logits.abs().neg().exp().log1p();
    (l * weights.clone()).sum() / weights.sum()
}

/// The pick nets' loss on logits `[b, n]` against soft labels `labels` (`b·n`, row-major): the
/// thesis' BCE weighted `1 + bump·label` ([`PickOutput::Sigmoid`]), or the cross-entropy of
/// `softmax([l, 0])` against the labels normalised per row, where a row without labels (no
/// second arm) puts all its mass on the "no pick" entry ([`PickOutput::Softmax`]).
fn pick_loss(
    output: PickOutput,
    logits: Tensor<2>,
    labels: Vec<f32>,
    bump: f32,
    device: &Device,
) -> Tensor<1> {
    let [b, n] = logits.dims();
    match output {
        PickOutput::Sigmoid => {
            let w: Vec<f32> = labels.iter().map(|y| 1.0 + bump * y).collect();
            weighted_bce(logits, tensor2(labels, [b, n], device), tensor2(w, [b, n], device))
        }
        PickOutput::Softmax => {
            let mut target = Vec::with_capacity(b * (n + 1));
            for row in labels.chunks_exact(n) {
                let mass: f32 = row.iter().sum();
                if mass > 0.0 {
                    target.extend(row.iter().map(|y| y / mass));
                    target.push(0.0);
                } else {
                    target.extend(std::iter::repeat_n(0.0, n));
                    target.push(1.0);
                }
            }
            let log_p = with_no_pick_logit(logits);
            (tensor2(target, [b, n + 1], device) * log_p).sum().neg() / b as f32
        }
    }
}

fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |b, (k, &x)| if x > b.1 { (k, x) } else { b })
        .0
}

/// One sample's particles, input flow and (with `--goal-layers`) goal-layer channels.
type PickInput = (Vec<nalgebra::Point3<f32>>, Vec<f32>, Option<Vec<[f32; 2]>>);

/// Trains 3DPickNet1 and 3DPickNet2 together on ground-truth flow: PickNet1 on [xyz, flow] to
/// the picked particles (soft labels), PickNet2 on [xyz, flow, Gaussian of PickNet1's current
/// first pick] to the other arm's pick (none for one-arm samples). Files `picknet1.*`,
/// `picknet2.*` in `out` (state and curves under `picknet`).
pub fn train_picknet(
    data: &FoldData,
    out: &Path,
    config: &TrainConfig,
    model_config: &PickNet3dConfig,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    config.validate()?;
    std::fs::create_dir_all(out).map_err(write_err(out))?;
    let [_, state_path, csv_path, png_path] = run_files(out, "picknet");
    let [w1_path, ..] = run_files(out, "picknet1");
    let [w2_path, ..] = run_files(out, "picknet2");
    // PickNet1 takes `model_config` as given; PickNet2 the same with the Gaussian channel.
    let extra = if config.goal_layers { 2 } else { 0 };
    let (c1, c2) = (
        model_config.clone().with_in_channels(6 + extra),
        model_config.clone().with_in_channels(7 + extra),
    );
    let (train, val) = data.split(config.val_fraction);
    let mut state = resume_or_start(&state_path, config, data, train.len(), val.len())?;
    let device = Device::default().autodiff();
    let (mut net1, mut net2): (PickNet3d, PickNet3d) = if state.step > 0 {
        (
            load_model::<PickNet3d>(&w1_path, &device)?.0,
            load_model::<PickNet3d>(&w2_path, &device)?.0,
        )
    } else {
        (c1.init_seeded(&device, config.seed)?, c2.init_seeded(&device, config.seed ^ 1)?)
    };
    let n = data.mesh.len();
    let b = config.batch;
    let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &device)?
        .repeat(b)
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let val_graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &Device::default())?;
    let val_idx: Vec<usize> = val.clone().take(config.val_samples).collect();
    let (mut opt1, mut opt2) = (AdamConfig::new().init(), AdamConfig::new().init());
    let started = Instant::now();
    let base_seconds = state.seconds;
    let (mut sum, mut count) = (0.0f64, 0usize);
    let bump = config.pick_weight - 1.0;
    while state.step < config.steps {
        let batch = step_samples(config.seed, state.step, b, &train);
        let (mut x1, mut y1) = (Vec::new(), Vec::new());
        // Each sample's particles, input flow and goal-layer channels, for both nets.
        let inputs: Vec<PickInput> = batch
            .iter()
            .map(|&k| {
                let s = &data.samples[k];
                let pts = points(&s.obs);
                let layers = config
                    .goal_layers
                    .then(|| goal_layer_channels(&pts, &points(&s.goal), data.mesh.spacing));
                (pts, s.pick_input_flow(), layers)
            })
            .collect();
        for (&k, (pts, flow, layers)) in batch.iter().zip(&inputs) {
            let s = &data.samples[k];
            y1.extend(soft_labels(pts, &s.picks));
            x1.extend(pick_features(&s.obs, flow, layers.as_deref(), None));
        }
        let logits1 = net1.forward(tensor3(x1, [b, n, c1.in_channels], &device), &graph)?;
        let scores1 = host2(logits1.clone().detach());
        let loss1 = pick_loss(c1.output, logits1, y1, bump, &device);
        let (mut x2, mut y2) = (Vec::new(), Vec::new());
        for (i, (&k, (pts, flow, layers))) in batch.iter().zip(&inputs).enumerate() {
            let s = &data.samples[k];
            let first = argmax(&scores1[i * n..(i + 1) * n]);
            // The second pick is whichever true pick is farther from the predicted first.
            let second: Vec<usize> = if s.picks.len() == 2 {
                let d = |p: usize| (pts[p] - pts[first]).norm();
                vec![if d(s.picks[0]) > d(s.picks[1]) { s.picks[0] } else { s.picks[1] }]
            } else {
                Vec::new()
            };
            y2.extend(soft_labels(pts, &second));
            let g = first_pick_channel(pts, first);
            x2.extend(pick_features(&s.obs, flow, layers.as_deref(), Some(&g)));
        }
        let logits2 = net2.forward(tensor3(x2, [b, n, c2.in_channels], &device), &graph)?;
        let loss2 = pick_loss(c2.output, logits2, y2, bump, &device);
        let value =
            f64::from(loss1.clone().into_scalar::<f32>() + loss2.clone().into_scalar::<f32>());
        if !value.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss became {value} at step {}; lower --lr",
                state.step
            )));
        }
        let g1 = GradientsParams::from_grads(loss1.backward(), &net1);
        net1 = opt1.step(config.learning_rate(state.step), net1, g1);
        let g2 = GradientsParams::from_grads(loss2.backward(), &net2);
        net2 = opt2.step(config.learning_rate(state.step), net2, g2);
        state.step += 1;
        sum += value;
        count += 1;
        let mut last = None;
        if state.step % config.checkpoint_every == 0 || state.step == config.steps {
            let (v1, v2) = (net1.valid(), net2.valid());
            let (val_loss, val_mm) =
                pick_error(&v1, &v2, data, &val_idx, &val_graph, config.pick_weight)?;
            let row = LossRow {
                step: state.step,
                train: sum / count.max(1) as f64,
                val: val_loss,
                val_mm,
                seconds: base_seconds + started.elapsed().as_secs_f64(),
            };
            (sum, count) = (0.0, 0);
            save_model(&v1, &c1, &w1_path)?;
            save_model(&v2, &c2, &w2_path)?;
            record_checkpoint("picknet", &mut state, row, &state_path, &csv_path, &png_path)?;
            last = Some(row);
        }
        on_step(&Progress { step: state.step, steps: config.steps, loss: value, last });
    }
    Ok(state)
}

/// PickNet1's validation loss (its training loss: BCE or cross-entropy) and the mean distance,
/// mm, of its first pick to the nearest true pick, on its input flow (the ground truth, or the
/// estimate of `--flow-net`).
pub fn pick_error(
    net1: &PickNet3d,
    _net2: &PickNet3d,
    data: &FoldData,
    idx: &[usize],
    graph: &GraphEdges,
    pick_weight: f32,
) -> Result<(f64, f64), TrainError> {
    let device = Device::default();
    let n = data.mesh.len();
    let (mut loss, mut mm) = (0.0f64, 0.0f64);
    for &i in idx {
        let s = &data.samples[i];
        let pts = points(&s.obs);
        let layers = takes_goal_layers(net1)
            .then(|| goal_layer_channels(&pts, &points(&s.goal), data.mesh.spacing));
        let features = pick_features(&s.obs, &s.pick_input_flow(), layers.as_deref(), None);
        let logits = net1.forward(tensor3(features, [1, n, net1.in_channels()], &device), graph)?;
        let y = soft_labels(&pts, &s.picks);
        let first = argmax(&host2(logits.clone()));
        loss += f64::from(
            pick_loss(net1.output(), logits, y, pick_weight - 1.0, &device).into_scalar::<f32>(),
        );
        mm += s
            .picks
            .iter()
            .map(|&p| f64::from((pts[p] - pts[first]).norm()))
            .fold(f64::INFINITY, f64::min)
            * 1e3;
    }
    let m = idx.len().max(1) as f64;
    Ok((loss / m, mm / m))
}

/// [`flow_error`] of `model` on samples `idx` for each K in `ks`: `(K, mse, epe_mm)`.
pub fn flow_error_vs_k(
    model: &FlowNet3d,
    data: &FoldData,
    idx: &[usize],
    ks: &[usize],
) -> Result<Vec<(usize, f64, f64)>, TrainError> {
    let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &Device::default())?;
    ks.iter().map(|&k| flow_error(model, data, idx, &graph, k).map(|(m, e)| (k, m, e))).collect()
}

/// Loads a trained 3DFlowNet for inference.
pub fn load_flownet(path: &Path) -> Result<FlowNet3d, TrainError> {
    Ok(load_model::<FlowNet3d>(path, &Device::default())?.0)
}

/// Number of parameters of a module (for the manifest).
pub fn parameter_count<M: Module>(m: &M) -> usize {
    m.num_params()
}

#[cfg(test)]
mod tests {
    use clothcorr_sim::{ClothMesh, ClothState};

    use super::*;

    /// A sample on a 6 × 6 towel: the flat towel, and as goal the flat towel turned a quarter
    /// about z (every particle moves, yet the goal's point set is the observation's).
    fn turned_flat_sample() -> (ClothMesh, FoldSample) {
        let mesh = ClothMesh::grid(6, 6, 0.01).unwrap();
        let flat = ClothState::flat(&mesh, 0.0025);
        let obs: Vec<f32> = flat.positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let goal: Vec<f32> = flat.positions.iter().flat_map(|p| [-p.y, p.x, p.z]).collect();
        (
            mesh,
            FoldSample {
                obs,
                goal,
                picks: vec![0],
                places: vec![[0.0; 3]],
                sample_index: 0,
                pick_flow: None,
            },
        )
    }

    #[test]
    fn a_flat_towel_has_every_symmetry_and_a_folded_one_only_the_identity() {
        let (mesh, mut sample) = turned_flat_sample();
        let symmetries = grid_symmetries(&mesh);
        assert_eq!(sample.symmetries_of_obs(&symmetries, SYMMETRY_TOLERANCE_M).len(), 8);
        assert_eq!(sample.flow_relabelled(&symmetries[0]), sample.flow());
        // Particle 1 (beside the corner) lifted by 1 cm: no symmetry but the identity keeps it
        // in place (lifting the corner itself would keep the diagonal mirror through it).
        sample.obs[5] += 0.01;
        assert_eq!(sample.symmetries_of_obs(&symmetries, SYMMETRY_TOLERANCE_M), vec![0]);
    }

    #[test]
    fn the_symmetric_target_is_the_relabelled_flow_nearest_the_prediction() {
        let (mesh, sample) = turned_flat_sample();
        let symmetries = grid_symmetries(&mesh);
        let n = mesh.len();
        // The turned goal is the flat towel again: some relabelling has zero flow everywhere,
        // and a prediction of zero flow must be given that one as its target.
        let zero = vec![0.0; 3 * n];
        let (plain, _) = flow_target(&sample, &zero, None, 10.0);
        assert!(plain.iter().any(|f| f.abs() > 0.01), "the labels' flow turns the towel");
        let candidates = sample.symmetries_of_obs(&symmetries, SYMMETRY_TOLERANCE_M);
        let sym = Some((symmetries.as_slice(), candidates.as_slice()));
        let (target, w) = flow_target(&sample, &zero, sym, 10.0);
        assert!(target.iter().all(|f| f.abs() < 1e-6), "{target:?}");
        // The picked particle 0 is played by the particle whose place it takes.
        assert_eq!(w.iter().filter(|&&w| w == 10.0).count(), 1);
        // A prediction equal to the labels' flow keeps the labels.
        let (kept, _) = flow_target(&sample, &sample.flow(), sym, 10.0);
        assert_eq!(kept, sample.flow());
    }

    #[test]
    fn the_softmax_pick_loss_is_the_cross_entropy_with_a_no_pick_entry() {
        let device = Device::default();
        let logits = [2.0f32, 0.0, -1.0, 0.5, 0.5, 0.5];
        // Row 0 labels particle 0 (and half of particle 1); row 1 has no pick.
        let labels = vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        let loss = pick_loss(
            PickOutput::Softmax,
            tensor2(logits.to_vec(), [2, 3], &device),
            labels,
            9.0,
            &device,
        )
        .into_scalar::<f32>();
        let lse = |row: &[f32]| (row.iter().map(|l| l.exp()).sum::<f32>() + 1.0).ln();
        let (r0, r1) = (&logits[..3], &logits[3..]);
        let ce0 = -0.5 * (r0[0] - lse(r0)) - 0.5 * (r0[1] - lse(r0));
        let ce1 = -(0.0 - lse(r1));
        assert!((loss - (ce0 + ce1) / 2.0).abs() < 1e-5, "{loss} vs {}", (ce0 + ce1) / 2.0);
        // Raising the labelled logit lowers the loss; raising another raises it.
        let at = |l: [f32; 3]| {
            pick_loss(
                PickOutput::Softmax,
                tensor2(l.to_vec(), [1, 3], &device),
                vec![1.0, 0.0, 0.0],
                9.0,
                &device,
            )
            .into_scalar::<f32>()
        };
        assert!(at([3.0, 0.0, 0.0]) < at([1.0, 0.0, 0.0]));
        assert!(at([1.0, 2.0, 0.0]) > at([1.0, 0.0, 0.0]));
    }

    #[test]
    fn goal_layers_count_a_folded_half_twice_and_the_uncovered_half_not_at_all() {
        let mesh = ClothMesh::grid(8, 8, 0.01).unwrap();
        let flat = ClothState::flat(&mesh, 0.0025).positions;
        let mid = flat.iter().map(|p| p.x).sum::<f32>() / flat.len() as f32;
        // The half with x < mid laid over the other half, 4 mm up.
        let goal: Vec<nalgebra::Point3<f32>> =
            flat.iter()
                .map(|p| {
                    if p.x < mid { nalgebra::Point3::new(2.0 * mid - p.x, p.y, 0.0065) } else { *p }
                })
                .collect();
        let layers = goal_layer_channels(&flat, &goal, mesh.spacing);
        let flat_layers = goal_layer_channels(&flat, &flat, mesh.spacing);
        // An interior particle of the covered half, and of the uncovered one (row 4, cols 5, 2).
        let (covered, bare) = (4 * 8 + 5, 4 * 8 + 2);
        assert!((layers[covered][0] - 2.0 * flat_layers[covered][0]).abs() < 1e-6);
        assert!((layers[covered][1] - 0.65).abs() < 1e-4, "{:?}", layers[covered]);
        assert_eq!(layers[bare], [0.0, 0.0]);
        // One flat layer: the particle, its 4 neighbours and its 4 diagonal ones.
        assert!((flat_layers[covered][0] - 9.0 / 7.0).abs() < 1e-6, "{:?}", flat_layers[covered]);
    }
}
