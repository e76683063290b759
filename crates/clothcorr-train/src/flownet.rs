//! 3DFlowNet's trainer: the thesis' weighted L2 to the ground-truth flow (or, with
//! `symmetric_flow`, to its relabelling nearest the prediction), validated by the end-point error.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use clothcorr_nets::layers::GraphEdges;
use clothcorr_nets::models::{FlowNet3d, FlowNet3dConfig, mesh_graph, weighted_flow_loss};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_tasks::metrics::grid_symmetries;
use clothcorr_tasks::{FoldData, FoldSample};

use crate::supervised::{SupervisedRun, SupervisedTask, TaskStart, train_supervised};
use crate::tensors::{host, tensor2, tensor3};
use crate::{Progress, TrainConfig, TrainError, TrainState, run_files};

/// How far (m) the particle that a grid symmetry puts in another's place may lie from that
/// particle's image under the symmetry's map of the plane for the observation to count as
/// symmetric ([`FoldSample::symmetries_of_obs`]): the flat towel settles to within micrometres
/// of its mirror images, while a fold moves some particle by centimetres.
pub const SYMMETRY_TOLERANCE_M: f32 = 0.002;

/// Per-particle loss weights: 1, and `pick_weight` on the picked particles.
fn pick_weights(sample: &FoldSample, n: usize, pick_weight: f32) -> Vec<f32> {
    let mut w = vec![1.0; n];
    for &p in &sample.picks {
        w[p] = pick_weight;
    }
    w
}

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
    let [weights, ..] = run_files(out, name);
    let run = SupervisedRun {
        weights: vec![weights.clone()],
        ..SupervisedRun::fold(data, out, name, config)
    };
    train_supervised(
        &run,
        |start| FlowTrainer::start(data, config, model_config, weights, start),
        on_step,
    )
}

/// 3DFlowNet as the supervised loop trains it.
struct FlowTrainer<'a> {
    data: &'a FoldData,
    pick_weight: f32,
    model_config: &'a FlowNet3dConfig,
    weights: PathBuf,
    device: Device,
    model: FlowNet3d,
    optim: ModuleOptimizer,
    /// The mesh graph repeated for a batch.
    graph: GraphEdges,
    /// The mesh graph once, on the inner backend the validated model runs on.
    val_graph: GraphEdges,
    val: Vec<usize>,
    /// With `symmetric_flow`.
    symmetries: Option<Symmetries>,
}

/// What the symmetric flow targets choose among: the towel's grid symmetries and, per sample,
/// those under which its observation is itself (found once: an observation never changes;
/// training samples only).
struct Symmetries {
    all: Vec<Vec<u32>>,
    of_obs: Vec<Vec<usize>>,
}

impl<'a> FlowTrainer<'a> {
    fn start(
        data: &'a FoldData,
        config: &TrainConfig,
        model_config: &'a FlowNet3dConfig,
        weights: PathBuf,
        start: &TaskStart,
    ) -> Result<Self, TrainError> {
        let device = Device::default().autodiff();
        let model: FlowNet3d = if start.resumed {
            load_model::<FlowNet3d>(&weights, &device)?.0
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
        let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &device)?
            .repeat(config.batch)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let val_graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &Device::default())?;
        let symmetries = config.symmetric_flow.then(|| {
            let all = grid_symmetries(&data.mesh);
            let of_obs: Vec<Vec<usize>> = data
                .samples
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    if start.train.contains(&k) {
                        s.symmetries_of_obs(&all, SYMMETRY_TOLERANCE_M)
                    } else {
                        Vec::new()
                    }
                })
                .collect();
            let symmetric = of_obs.iter().filter(|c| c.len() > 1).count();
            tracing::info!(
                "symmetric flow targets: {symmetric} of {} training observations are symmetric",
                start.train.len()
            );
            Symmetries { all, of_obs }
        });
        Ok(Self {
            data,
            pick_weight: config.pick_weight,
            model_config,
            weights,
            device,
            model,
            optim: AdamConfig::new().init(),
            graph,
            val_graph,
            val: start.val.clone(),
            symmetries,
        })
    }
}

impl SupervisedTask for FlowTrainer<'_> {
    fn step(&mut self, batch: &[usize], learning_rate: f64) -> Result<f64, TrainError> {
        let (n, b, device) = (self.data.mesh.len(), batch.len(), &self.device);
        let (mut obs, mut goal) = (Vec::new(), Vec::new());
        for &k in batch {
            obs.extend_from_slice(&self.data.samples[k].obs);
            goal.extend_from_slice(&self.data.samples[k].goal);
        }
        let pred = self.model.forward(
            tensor3(obs, [b, n, 3], device),
            tensor3(goal, [b, n, 3], device),
            &self.graph,
        )?;
        // The prediction picks the target among the symmetric ones, so it is read first.
        let pred_host = if self.symmetries.is_some() { host(pred.clone())? } else { Vec::new() };
        let (mut flow, mut w) = (Vec::new(), Vec::new());
        for (i, &k) in batch.iter().enumerate() {
            let p = pred_host.get(3 * n * i..3 * n * (i + 1)).unwrap_or(&[]);
            let sym = self.symmetries.as_ref().map(|s| (s.all.as_slice(), s.of_obs[k].as_slice()));
            let (f, wt) = flow_target(&self.data.samples[k], p, sym, self.pick_weight);
            flow.extend(f);
            w.extend(wt);
        }
        let loss =
            weighted_flow_loss(pred, tensor3(flow, [b, n, 3], device), tensor2(w, [b, n], device))?;
        let value = f64::from(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &self.model);
        // The optimiser takes the module by value; the clone shares its parameters.
        self.model = self.optim.step(learning_rate, self.model.clone(), grads);
        Ok(value)
    }

    fn validate(&mut self) -> Result<(f64, f64), TrainError> {
        flow_error(&self.model.valid(), self.data, &self.val, &self.val_graph, 1)
    }

    fn save(&self) -> Result<(), TrainError> {
        Ok(save_model(&self.model.valid(), self.model_config, &self.weights)?)
    }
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
        let pred = host(pred)?;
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
}
