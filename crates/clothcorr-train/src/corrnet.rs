//! CorrNet's trainer (thesis §5.2.3): the thesis' L2 between the estimated and the true flow of
//! every observed point, on `clothcorr gen --kind corr` pairs, and its measurement
//! ([`corr_error`]: the MSE as PyTorch's `nn.MSELoss` defines it, and per-point errors in mm).
//!
//! The network sees two clouds only: the observation's N points and M points of the goal
//! (farthest point sampling of the complete goal, [`clothcorr_tasks::corr_data::goal_cloud`]).
//! The particle ids and the full states in the pairs define the labels and are never inputs.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use clothcorr_nets::models::{CorrNet, CorrNetConfig, knn_index};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_tasks::corr_data::{PairFamily, goal_cloud};
use clothcorr_tasks::{CorrData, CorrSample};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::supervised::{SupervisedRun, SupervisedTask, TaskStart, train_supervised};
use crate::tensors::{host, tensor3};
use crate::{Progress, TrainConfig, TrainError, TrainState, run_files};

/// The loss is the squared error in cm² (the MSE in m² times 10⁴), so that its values and
/// gradients are of order one for Adam; the curves' validation column is the MSE in m².
const LOSS_SCALE: f32 = 1e4;

/// One of the eight maps of the plane that keep the towel's axes: `(swap x and y, negate x,
/// negate y)`, applied in that order; z is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dihedral {
    swap: bool,
    flip_x: bool,
    flip_y: bool,
}

impl Dihedral {
    /// The identity.
    pub const IDENTITY: Self = Self { swap: false, flip_x: false, flip_y: false };

    /// One of the eight, uniformly.
    pub fn random(rng: &mut impl Rng) -> Self {
        Self { swap: rng.random(), flip_x: rng.random(), flip_y: rng.random() }
    }

    /// Maps `[x, y, z, x, …]` in place (points and flows alike: the map is linear).
    pub fn apply(self, flat: &mut [f32]) {
        for c in flat.chunks_exact_mut(3) {
            if self.swap {
                c.swap(0, 1);
            }
            if self.flip_x {
                c[0] = -c[0];
            }
            if self.flip_y {
                c[1] = -c[1];
            }
        }
    }
}

/// The network's inputs for one pair: observation, goal cloud and label flow, flat.
pub(crate) struct Inputs {
    pub(crate) obs: Vec<f32>,
    pub(crate) goal: Vec<f32>,
    pub(crate) flow: Vec<f32>,
}

fn flat(points: &[Point3<f32>]) -> Vec<f32> {
    points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
}

/// The inputs of `sample` for a network trained on `config`: the goal resampled to M with
/// `seed`, the whole pair mapped by `map`.
pub(crate) fn inputs(
    sample: &CorrSample,
    config: &CorrNetConfig,
    seed: u64,
    map: Dihedral,
    data_dir: &Path,
) -> Result<Inputs, TrainError> {
    if sample.len() != config.points {
        return Err(TrainError::Data {
            path: data_dir.to_owned(),
            problem: format!(
                "pair {} has {} points but the network takes N = {}; make the data with \
                 `--points {}` or train with `--points {}`",
                sample.sample_index,
                sample.len(),
                config.points,
                config.points,
                sample.len()
            ),
        });
    }
    let goal = goal_cloud(&sample.goal_points(), config.goal_points, seed)
        .map_err(|e| TrainError::Data { path: data_dir.to_owned(), problem: e.to_string() })?;
    let (mut obs, mut goal, mut flow) = (sample.obs.clone(), flat(&goal), sample.flow.clone());
    for v in [&mut obs, &mut goal, &mut flow] {
        map.apply(v);
    }
    Ok(Inputs { obs, goal, flow })
}

/// Runs `model` on a batch of inputs: the predicted flow `[B, N, 3]` and the batch's dims.
pub(crate) fn forward(
    model: &CorrNet,
    config: &CorrNetConfig,
    batch: &[Inputs],
    device: &Device,
) -> Result<burn::tensor::Tensor<3>, TrainError> {
    let (b, n, m) = (batch.len(), config.points, config.goal_points);
    let obs_pts: Vec<Vec<Point3<f32>>> =
        batch.iter().map(|i| clothcorr_tasks::corr_data::points_of(&i.obs)).collect();
    let goal_pts: Vec<Vec<Point3<f32>>> =
        batch.iter().map(|i| clothcorr_tasks::corr_data::points_of(&i.goal)).collect();
    let obs_knn = knn_index(&obs_pts, config.knn, device)?;
    let goal_knn = knn_index(&goal_pts, config.knn, device)?;
    let obs =
        tensor3(batch.iter().flat_map(|i| i.obs.iter().copied()).collect(), [b, n, 3], device);
    let goal =
        tensor3(batch.iter().flat_map(|i| i.goal.iter().copied()).collect(), [b, m, 3], device);
    Ok(model.forward(obs, goal, &obs_knn, &goal_knn)?.flow)
}

/// Trains CorrNet on `data` into `out` as `NAME.safetensors`, `NAME_state.json`,
/// `NAME_loss.csv` and `NAME_loss.png`; resumes from them when present.
pub fn train_corrnet(
    data: &CorrData,
    out: &Path,
    name: &str,
    config: &TrainConfig,
    model_config: &CorrNetConfig,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    let (train, val) = data.split(config.val_fraction);
    let [weights, ..] = run_files(out, name);
    let run = SupervisedRun {
        out,
        name,
        config,
        data: &data.dir,
        train,
        val,
        weights: vec![weights.clone()],
    };
    train_supervised(
        &run,
        |start| CorrTrainer::start(data, config, model_config, weights, start),
        on_step,
    )
}

struct CorrTrainer<'a> {
    data: &'a CorrData,
    config: &'a TrainConfig,
    model_config: &'a CorrNetConfig,
    weights: PathBuf,
    device: Device,
    model: CorrNet,
    optim: ModuleOptimizer,
    val: Vec<usize>,
    steps: u64,
}

impl<'a> CorrTrainer<'a> {
    fn start(
        data: &'a CorrData,
        config: &'a TrainConfig,
        model_config: &'a CorrNetConfig,
        weights: PathBuf,
        start: &TaskStart,
    ) -> Result<Self, TrainError> {
        if data.corr.points != model_config.points {
            return Err(TrainError::Config(format!(
                "{} holds N = {} points per observation but the network is configured for {}; \
                 pass --points {}",
                data.dir.display(),
                data.corr.points,
                model_config.points,
                data.corr.points
            )));
        }
        let device = Device::default().autodiff();
        let model: CorrNet = if start.resumed {
            let (model, saved) = load_model::<CorrNet>(&weights, &device)?;
            if saved != *model_config {
                return Err(TrainError::Config(format!(
                    "{} is a CorrNet of {saved:?}, not the {model_config:?} these flags ask for; \
                     give the flags it was trained with or another --out",
                    weights.display()
                )));
            }
            model
        } else if let Some(init) = &config.init {
            let (model, saved) = load_model::<CorrNet>(init, &device)?;
            if saved != *model_config {
                return Err(TrainError::Config(format!(
                    "--init {} is a CorrNet of {saved:?}, not the {model_config:?} these flags \
                     ask for",
                    init.display()
                )));
            }
            model
        } else {
            model_config.init_seeded(&device, config.seed)?
        };
        Ok(Self {
            data,
            config,
            model_config,
            weights,
            device,
            model,
            optim: AdamConfig::new().init(),
            val: start.val.clone(),
            steps: 0,
        })
    }
}

impl SupervisedTask for CorrTrainer<'_> {
    fn step(&mut self, batch: &[usize], learning_rate: f64) -> Result<f64, TrainError> {
        // The batch indices already depend on (seed, step); mixing them in gives each pair of
        // each step its own goal sampling and map, reproducible on resume.
        let key = batch.iter().fold(self.config.seed, |h, &k| {
            (h ^ k as u64).wrapping_mul(0x0100_0000_01b3).rotate_left(17)
        }) ^ self.steps;
        self.steps += 1;
        let mut rng = ChaCha8Rng::seed_from_u64(key);
        let inputs = batch
            .iter()
            .map(|&k| {
                let map = if self.config.augment {
                    Dihedral::random(&mut rng)
                } else {
                    Dihedral::IDENTITY
                };
                inputs(&self.data.samples[k], self.model_config, rng.random(), map, &self.data.dir)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let pred = forward(&self.model, self.model_config, &inputs, &self.device)?;
        let (b, n) = (inputs.len(), self.model_config.points);
        let truth = tensor3(
            inputs.iter().flat_map(|i| i.flow.iter().copied()).collect(),
            [b, n, 3],
            &self.device,
        );
        let loss = (pred - truth).powf_scalar(2.0).mean() * LOSS_SCALE;
        let value = f64::from(loss.clone().into_scalar::<f32>()) / f64::from(LOSS_SCALE);
        let grads = GradientsParams::from_grads(loss.backward(), &self.model);
        self.model = self.optim.step(learning_rate, self.model.clone(), grads);
        Ok(value)
    }

    fn validate(&mut self) -> Result<(f64, f64), TrainError> {
        let report = corr_error(&self.model.valid(), self.model_config, self.data, &self.val)?;
        Ok((report.mse, report.mean_l2_mm))
    }

    fn save(&self) -> Result<(), TrainError> {
        Ok(save_model(&self.model.valid(), self.model_config, &self.weights)?)
    }
}

/// Errors of a set of pairs, as `clothcorr train corr-error` reports them.
#[derive(Debug, Clone, Serialize)]
pub struct CorrErrorReport {
    /// Pairs scored.
    pub pairs: usize,
    /// The MSE as the thesis and PyTorch's `nn.MSELoss` define it: the mean over pairs, points
    /// *and* coordinates of the squared flow error, m².
    pub mse: f64,
    /// The mean over pairs and points of the per-point L2 flow error, mm.
    pub mean_l2_mm: f64,
    /// Quantiles of the per-point L2 error over every scored point, mm: 50, 90, 95 and 99 %.
    pub l2_quantiles_mm: [f64; 4],
    /// The same MSE of predicting zero flow (how much there was to learn), m².
    pub zero_flow_mse: f64,
    /// Per family (`single-step`, `crumpled`): pairs, MSE (m²) and mean L2 (mm).
    pub families: Vec<FamilyError>,
}

/// [`CorrErrorReport`]'s numbers for one goal family.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyError {
    /// `single-step` or `crumpled`.
    pub family: &'static str,
    /// Pairs of the family scored.
    pub pairs: usize,
    /// MSE, m².
    pub mse: f64,
    /// Mean per-point L2 error, mm.
    pub mean_l2_mm: f64,
}

/// Scores `model` on the pairs `idx` of `data` (no augmentation; each pair's goal sampled with
/// the seed 0, so that the score is the same bits every time).
pub fn corr_error(
    model: &CorrNet,
    config: &CorrNetConfig,
    data: &CorrData,
    idx: &[usize],
) -> Result<CorrErrorReport, TrainError> {
    let device = Device::default();
    let mut l2s = Vec::new();
    let (mut sq, mut zero) = (0.0f64, 0.0f64);
    // (pairs, squared error, L2 sum) for single-step, crumpled.
    let mut fam = [(0usize, 0.0f64, 0.0f64); 2];
    for &i in idx {
        let sample = &data.samples[i];
        let input = inputs(sample, config, 0, Dihedral::IDENTITY, &data.dir)?;
        let pred = host(forward(model, config, std::slice::from_ref(&input), &device)?)?;
        let n = sample.len();
        let (mut s_sq, mut s_l2) = (0.0f64, 0.0f64);
        for (p, t) in pred.chunks_exact(3).zip(input.flow.chunks_exact(3)) {
            let d: f64 = (0..3).map(|a| f64::from(p[a] - t[a]).powi(2)).sum();
            s_sq += d;
            s_l2 += d.sqrt();
            l2s.push(d.sqrt() * 1e3);
            zero += t.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>();
        }
        sq += s_sq / (3 * n) as f64;
        let f = &mut fam[usize::from(sample.family == PairFamily::Crumpled)];
        f.0 += 1;
        f.1 += s_sq / (3 * n) as f64;
        f.2 += s_l2 / n as f64 * 1e3;
    }
    let pairs = idx.len();
    if pairs == 0 || l2s.is_empty() {
        return Err(TrainError::Data {
            path: data.dir.clone(),
            problem: "no pairs to score; lower --val-fraction or pass more pairs".into(),
        });
    }
    l2s.sort_by(f64::total_cmp);
    let q = |p: f64| l2s[((l2s.len() - 1) as f64 * p).round() as usize];
    let mean_l2 = l2s.iter().sum::<f64>() / l2s.len() as f64;
    let families = ["single-step", "crumpled"]
        .into_iter()
        .zip(fam)
        .filter(|(_, f)| f.0 > 0)
        .map(|(family, (k, s, l))| FamilyError {
            family,
            pairs: k,
            mse: s / k as f64,
            mean_l2_mm: l / k as f64,
        })
        .collect();
    Ok(CorrErrorReport {
        pairs,
        mse: sq / pairs as f64,
        mean_l2_mm: mean_l2,
        l2_quantiles_mm: [q(0.5), q(0.9), q(0.95), q(0.99)],
        zero_flow_mse: zero / (3 * l2s.len()) as f64,
        families,
    })
}

/// Loads trained CorrNet weights for inference, with their configuration.
pub fn load_corrnet(path: &Path) -> Result<(CorrNet, CorrNetConfig), TrainError> {
    Ok(load_model::<CorrNet>(path, &Device::default())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eight_maps_are_distinct_isometries() {
        let p = [0.3f32, 0.1, 0.05];
        let mut images = Vec::new();
        for bits in 0..8u8 {
            let map =
                Dihedral { swap: bits & 1 != 0, flip_x: bits & 2 != 0, flip_y: bits & 4 != 0 };
            let mut q = p;
            map.apply(&mut q);
            assert!((q[0].hypot(q[1]) - p[0].hypot(p[1])).abs() < 1e-7 && q[2] == p[2]);
            images.push(q);
        }
        images.sort_by(|a, b| a.partial_cmp(b).unwrap());
        images.dedup();
        assert_eq!(images.len(), 8);
    }
}
