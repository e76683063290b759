//! The visible-cloud 3DPickNet1/2's trainer (`clothcorr train picknet-visible`): the pick nets
//! of `ffan:flow=corrnet` ([`VisiblePickNet`]: GAT layers on a kNN graph of the camera's points,
//! no mesh), trained on `clothcorr gen --kind corr` single-step pairs.
//!
//! Inputs per point: `[xyz, flow]`, PickNet2 also the Gaussian of PickNet1's current first pick
//! ([`first_pick_channel`]). The input flow is the pair's label flow (the thesis trains its pick
//! nets on ground-truth flow), or an estimate given per pair ([`train_picknet_visible`]'s
//! `flows`). The labels are the visible points near the observed position of each picked
//! particle, `obs_positions[pick_index]`: **privileged**, the simulator's state, read at
//! training time only to make the labels; at run time the nets see the points and a flow.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use clothcorr_nets::NetsError;
use clothcorr_nets::models::{PickOutput, VisiblePickNet, VisiblePickNetConfig, knn_graph};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_policies::ffan::features::{PICK_SIGMA_M, first_pick_channel, pick_features};
use clothcorr_tasks::{CorrData, CorrSample};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::corrnet::Dihedral;
use crate::picknet::{argmax, pick_loss};
use crate::supervised::{SupervisedRun, SupervisedTask, TaskStart, train_supervised};
use crate::tensors::{host, points, tensor3};
use crate::{Progress, TrainConfig, TrainError, TrainState, run_files};

/// The run's name: its state, CSV and PNG files are `picknet_visible_*`.
pub const VISIBLE_PICK_RUN: &str = "picknet_visible";

/// The soft labels of `targets` on `points`: the largest Gaussian (σ = [`PICK_SIGMA_M`]/2, as
/// the mesh pick nets' labels) of the distance to a target.
fn soft_labels_at(points: &[Point3<f32>], targets: &[Point3<f32>]) -> Vec<f32> {
    let s2 = 2.0 * (PICK_SIGMA_M / 2.0).powi(2);
    points
        .iter()
        .map(|p| targets.iter().map(|t| (-(p - t).norm_squared() / s2).exp()).fold(0.0, f32::max))
        .collect()
}

/// The pairs with a pick to learn (single-step folds; crumpled pairs have none), in order.
pub fn pick_pairs(data: &CorrData) -> Vec<usize> {
    (0..data.samples.len()).filter(|&k| !data.samples[k].picks.is_empty()).collect()
}

/// `pick_pairs` split as [`CorrData::split`] splits pairs: the last `fraction` held out.
fn split(usable: usize, fraction: f32) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    let val = ((usable as f32 * fraction).round() as usize)
        .clamp(usize::from(usable > 1), usable.saturating_sub(1));
    (0..usable - val, usable - val..usable)
}

/// One pair as the nets see it: points, input flow, and the picked particles' observed
/// positions (the labels' centres; privileged, training only), all mapped by one map.
struct PickPair {
    obs: Vec<f32>,
    flow: Vec<f32>,
    pts: Vec<Point3<f32>>,
    targets: Vec<Point3<f32>>,
}

fn pick_pair(sample: &CorrSample, flow: &[f32], map: Dihedral) -> PickPair {
    let mut obs = sample.obs.clone();
    let mut flow = flow.to_vec();
    // Privileged: the picked particles' observed positions, from the simulator's full state.
    let mut targets: Vec<f32> = sample
        .picks
        .iter()
        .flat_map(|&p| sample.obs_positions[3 * p..3 * p + 3].to_vec())
        .collect();
    for v in [&mut obs, &mut flow, &mut targets] {
        map.apply(v);
    }
    let pts = points(&obs);
    PickPair { obs, flow, pts, targets: points(&targets) }
}

/// The true pick PickNet2 learns given the first pick `first`: the one farther from it (none
/// for a one-arm pair).
fn second_target(pair: &PickPair, first: usize) -> Vec<Point3<f32>> {
    match pair.targets.as_slice() {
        [a, b] => {
            let f = pair.pts[first];
            vec![if (a - f).norm() > (b - f).norm() { *a } else { *b }]
        }
        _ => Vec::new(),
    }
}

/// Trains the visible-cloud PickNet1 and PickNet2 together on the single-step pairs of `data`
/// into `out` (`picknet1_visible.*`, `picknet2_visible.*`, state and curves under
/// [`VISIBLE_PICK_RUN`]); resumes from them when present. `flows[k]`, when given, is pair `k`'s
/// input flow (`N × 3`, m) in place of its label flow.
pub fn train_picknet_visible(
    data: &CorrData,
    out: &Path,
    config: &TrainConfig,
    model_config: &VisiblePickNetConfig,
    flows: Option<&[Vec<f32>]>,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    let usable = pick_pairs(data);
    if usable.len() < 2 {
        return Err(TrainError::Data {
            path: data.dir.clone(),
            problem: format!(
                "{} pairs with a pick (single-step folds); make pairs with `clothcorr gen --kind corr --goals single-step`",
                usable.len()
            ),
        });
    }
    if let Some(f) = flows
        && (f.len() != data.samples.len()
            || f.iter().zip(&data.samples).any(|(f, s)| f.len() != s.flow.len()))
    {
        return Err(TrainError::Data {
            path: data.dir.clone(),
            problem: "the estimated flows do not match the pairs (one N × 3 flow per pair)".into(),
        });
    }
    let (train, val) = split(usable.len(), config.val_fraction);
    let [w1, ..] = run_files(out, "picknet1_visible");
    let [w2, ..] = run_files(out, "picknet2_visible");
    let run = SupervisedRun {
        out,
        name: VISIBLE_PICK_RUN,
        config,
        data: &data.dir,
        train,
        val,
        weights: vec![w1.clone(), w2.clone()],
    };
    train_supervised(
        &run,
        |start| {
            VisiblePickTrainer::start(
                data,
                usable.clone(),
                flows,
                config,
                model_config,
                [w1, w2],
                start,
            )
        },
        on_step,
    )
}

/// The two configurations: PickNet1 on 6 channels, PickNet2 on 7, the rest `model_config`'s.
pub fn visible_pick_configs(
    model_config: &VisiblePickNetConfig,
) -> (VisiblePickNetConfig, VisiblePickNetConfig) {
    let with = |c: usize| VisiblePickNetConfig {
        net: model_config.net.clone().with_in_channels(c),
        knn: model_config.knn,
    };
    (with(6), with(7))
}

struct VisiblePickTrainer<'a> {
    data: &'a CorrData,
    /// Index `k` of a batch is pair `usable[k]`.
    usable: Vec<usize>,
    flows: Option<&'a [Vec<f32>]>,
    config: &'a TrainConfig,
    c1: VisiblePickNetConfig,
    c2: VisiblePickNetConfig,
    w1: PathBuf,
    w2: PathBuf,
    device: Device,
    net1: VisiblePickNet,
    net2: VisiblePickNet,
    opt1: ModuleOptimizer,
    opt2: ModuleOptimizer,
    val: Vec<usize>,
    steps: u64,
}

impl<'a> VisiblePickTrainer<'a> {
    fn start(
        data: &'a CorrData,
        usable: Vec<usize>,
        flows: Option<&'a [Vec<f32>]>,
        config: &'a TrainConfig,
        model_config: &VisiblePickNetConfig,
        [w1, w2]: [PathBuf; 2],
        start: &TaskStart,
    ) -> Result<Self, TrainError> {
        let (c1, c2) = visible_pick_configs(model_config);
        let device = Device::default().autodiff();
        let (net1, net2) = if start.resumed {
            let load = |path: &Path, want: &VisiblePickNetConfig| {
                let (net, saved) = load_model::<VisiblePickNet>(path, &device)?;
                if saved != *want {
                    return Err(TrainError::Config(format!(
                        "{} is a VisiblePickNet of {saved:?}, not the {want:?} these flags ask for; give the flags it was trained with or another --out",
                        path.display()
                    )));
                }
                Ok(net)
            };
            (load(&w1, &c1)?, load(&w2, &c2)?)
        } else {
            (c1.init_seeded(&device, config.seed)?, c2.init_seeded(&device, config.seed ^ 1)?)
        };
        let val = start.val.iter().map(|&k| usable[k]).collect();
        Ok(Self {
            data,
            usable,
            flows,
            config,
            c1,
            c2,
            w1,
            w2,
            device,
            net1,
            net2,
            opt1: AdamConfig::new().init(),
            opt2: AdamConfig::new().init(),
            val,
            steps: 0,
        })
    }
}

/// Pair `k`'s input flow: the estimate when given, else its label flow.
fn input_flow<'a>(data: &'a CorrData, flows: Option<&'a [Vec<f32>]>, k: usize) -> &'a [f32] {
    flows.map_or(&data.samples[k].flow, |f| &f[k])
}

impl SupervisedTask for VisiblePickTrainer<'_> {
    fn step(&mut self, batch: &[usize], learning_rate: f64) -> Result<f64, TrainError> {
        // The batch already depends on (seed, step); mixing it in gives each pair of each step
        // its own map, as CorrNet's trainer does.
        let key = batch.iter().fold(self.config.seed, |h, &k| {
            (h ^ k as u64).wrapping_mul(0x0100_0000_01b3).rotate_left(17)
        }) ^ self.steps;
        self.steps += 1;
        let mut rng = ChaCha8Rng::seed_from_u64(key);
        let pairs: Vec<PickPair> = batch
            .iter()
            .map(|&k| {
                let i = self.usable[k];
                let map = if self.config.augment {
                    Dihedral::random(&mut rng)
                } else {
                    Dihedral::IDENTITY
                };
                pick_pair(&self.data.samples[i], input_flow(self.data, self.flows, i), map)
            })
            .collect();
        let (b, n) = (pairs.len(), pairs[0].pts.len());
        if let Some(p) = pairs.iter().find(|p| p.pts.len() != n) {
            return Err(TrainError::Data {
                path: self.data.dir.clone(),
                problem: format!("pairs of {} and {} points in one batch", n, p.pts.len()),
            });
        }
        let device = &self.device;
        let clouds: Vec<Vec<Point3<f32>>> = pairs.iter().map(|p| p.pts.clone()).collect();
        let graph = knn_graph(&clouds, self.c1.knn, device)?;
        let bump = self.config.pick_weight - 1.0;
        let (mut x1, mut y1) = (Vec::new(), Vec::new());
        for p in &pairs {
            x1.extend(pick_features(&p.obs, &p.flow, None, None));
            y1.extend(soft_labels_at(&p.pts, &p.targets));
        }
        let logits1 = self.net1.forward(tensor3(x1, [b, n, 6], device), &graph)?;
        let scores1 = host(logits1.clone().detach())?;
        let loss1 = pick_loss(self.c1.net.output, logits1, y1, bump, device);
        let (mut x2, mut y2) = (Vec::new(), Vec::new());
        for (i, p) in pairs.iter().enumerate() {
            let first = argmax(&scores1[i * n..(i + 1) * n]);
            y2.extend(soft_labels_at(&p.pts, &second_target(p, first)));
            let g = first_pick_channel(&p.pts, first);
            x2.extend(pick_features(&p.obs, &p.flow, None, Some(&g)));
        }
        let logits2 = self.net2.forward(tensor3(x2, [b, n, 7], device), &graph)?;
        let loss2 = pick_loss(self.c2.net.output, logits2, y2, bump, device);
        let value =
            f64::from(loss1.clone().into_scalar::<f32>() + loss2.clone().into_scalar::<f32>());
        let g1 = GradientsParams::from_grads(loss1.backward(), &self.net1);
        self.net1 = self.opt1.step(learning_rate, self.net1.clone(), g1);
        let g2 = GradientsParams::from_grads(loss2.backward(), &self.net2);
        self.net2 = self.opt2.step(learning_rate, self.net2.clone(), g2);
        Ok(value)
    }

    fn validate(&mut self) -> Result<(f64, f64), TrainError> {
        let (v1, v2) = (self.net1.valid(), self.net2.valid());
        let r = visible_pick_report(
            &v1,
            &v2,
            self.data,
            &self.val,
            self.flows,
            self.config.pick_weight,
        )?;
        Ok((r.first_loss, r.first_mm))
    }

    fn save(&self) -> Result<(), TrainError> {
        save_model(&self.net1.valid(), &self.c1, &self.w1)?;
        Ok(save_model(&self.net2.valid(), &self.c2, &self.w2)?)
    }
}

/// How the visible-cloud pick nets do on a set of pairs ([`visible_pick_report`]).
#[derive(Debug, Clone, Serialize)]
pub struct VisiblePickReport {
    /// Pairs scored.
    pub pairs: usize,
    /// PickNet1's loss (its training loss: BCE or cross-entropy), the mean over pairs.
    pub first_loss: f64,
    /// Mean distance of PickNet1's first pick to the nearest picked particle's observed
    /// position, mm.
    pub first_mm: f64,
    /// Share of pairs whose first pick lies within 2 cm of a picked particle.
    pub first_within_2cm: f64,
    /// Two-arm pairs scored for the second pick.
    pub two_arm_pairs: usize,
    /// Mean distance of PickNet2's argmax (given PickNet1's first pick) to the other picked
    /// particle, mm, on two-arm pairs.
    pub second_mm: f64,
    /// Share of pairs where PickNet2's arm score (threshold 0.2 for a sigmoid net, 0.5 for a
    /// softmax one, as FFAN reads it) asks for as many arms as the pair's action had.
    pub arms_right: f64,
}

/// Scores the nets on the pairs `idx` of `data`, on their input flow (`flows[k]` when given,
/// else the label flow), unmapped.
pub fn visible_pick_report(
    net1: &VisiblePickNet,
    net2: &VisiblePickNet,
    data: &CorrData,
    idx: &[usize],
    flows: Option<&[Vec<f32>]>,
    pick_weight: f32,
) -> Result<VisiblePickReport, TrainError> {
    let device = Device::default();
    let mut r = VisiblePickReport {
        pairs: 0,
        first_loss: 0.0,
        first_mm: 0.0,
        first_within_2cm: 0.0,
        two_arm_pairs: 0,
        second_mm: 0.0,
        arms_right: 0.0,
    };
    let threshold = match net2.output() {
        PickOutput::Sigmoid => 0.2,
        PickOutput::Softmax => 0.5,
    };
    for &k in idx {
        let s = &data.samples[k];
        if s.picks.is_empty() {
            continue;
        }
        let p = pick_pair(s, input_flow(data, flows, k), Dihedral::IDENTITY);
        let n = p.pts.len();
        let graph = knn_graph(std::slice::from_ref(&p.pts), net1.knn(), &device)?;
        let x1 = tensor3(pick_features(&p.obs, &p.flow, None, None), [1, n, 6], &device);
        let logits = net1.forward(x1, &graph)?;
        let first = argmax(&host(logits.clone())?);
        let y = soft_labels_at(&p.pts, &p.targets);
        r.first_loss += f64::from(
            pick_loss(net1.output(), logits, y, pick_weight - 1.0, &device).into_scalar::<f32>(),
        );
        let d = p.targets.iter().map(|t| (t - p.pts[first]).norm()).fold(f32::INFINITY, f32::min);
        r.first_mm += f64::from(d) * 1e3;
        r.first_within_2cm += f64::from(u8::from(d < 0.02));
        let g = first_pick_channel(&p.pts, first);
        let x2 = tensor3(pick_features(&p.obs, &p.flow, None, Some(&g)), [1, n, 7], &device);
        let p2 = host(net2.probabilities(x2, &graph)?)?;
        let second = argmax(&p2);
        let score = match net2.output() {
            PickOutput::Sigmoid => p2[second],
            PickOutput::Softmax => p2.iter().sum(),
        };
        let two = score >= threshold;
        r.arms_right += f64::from(u8::from(two == (p.targets.len() == 2)));
        if let [t] = second_target(&p, first).as_slice() {
            r.two_arm_pairs += 1;
            r.second_mm += f64::from((t - p.pts[second]).norm()) * 1e3;
        }
        r.pairs += 1;
    }
    if r.pairs == 0 {
        return Err(TrainError::Data {
            path: data.dir.clone(),
            problem: "no pairs with a pick to score".into(),
        });
    }
    let m = r.pairs as f64;
    r.first_loss /= m;
    r.first_mm /= m;
    r.first_within_2cm /= m;
    r.arms_right /= m;
    r.second_mm /= r.two_arm_pairs.max(1) as f64;
    Ok(r)
}

/// The visible-cloud PickNet1 and PickNet2 written into `dir` by [`train_picknet_visible`].
pub fn load_visible_picknets(dir: &Path) -> Result<(VisiblePickNet, VisiblePickNet), TrainError> {
    let device = Device::default();
    let [w1, ..] = run_files(dir, "picknet1_visible");
    let [w2, ..] = run_files(dir, "picknet2_visible");
    let (net1, config1) = load_model::<VisiblePickNet>(&w1, &device)?;
    let (net2, config2) = load_model::<VisiblePickNet>(&w2, &device)?;
    // PickNet1 reads `[xyz, flow]`, PickNet2 also the Gaussian at the first pick: swapped files
    // are refused here rather than failing inside burn at the first forward pass.
    for (path, config, channels) in [(&w1, &config1, 6), (&w2, &config2, 7)] {
        if config.net.in_channels != channels {
            return Err(NetsError::WeightsMismatch {
                path: path.clone(),
                details: format!(
                    "the net takes {} input channels, this file's role takes {channels} \
                     (picknet1_visible and picknet2_visible swapped?)",
                    config.net.in_channels
                ),
            }
            .into());
        }
    }
    Ok((net1, net2))
}

/// The held-out pairs of `data` as [`train_picknet_visible`] splits them at `fraction`.
pub fn visible_pick_val(data: &CorrData, fraction: f32) -> Vec<usize> {
    let usable = pick_pairs(data);
    let (_, val) = split(usable.len(), fraction);
    val.map(|k| usable[k]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swapped_visible_pick_net_files_are_refused_at_loading() {
        let device = Device::default();
        let dir = tempfile::tempdir().unwrap();
        let (c1, c2) = visible_pick_configs(&VisiblePickNetConfig::new(
            clothcorr_nets::models::PickNet3dConfig::picknet1(),
        ));
        let [w1, ..] = run_files(dir.path(), "picknet1_visible");
        let [w2, ..] = run_files(dir.path(), "picknet2_visible");
        let save = |path: &Path, config: &VisiblePickNetConfig| {
            save_model(&config.init(&device).unwrap(), config, path).unwrap();
        };
        save(&w1, &c1);
        save(&w2, &c2);
        assert!(load_visible_picknets(dir.path()).is_ok());
        save(&w1, &c2);
        save(&w2, &c1);
        let e = load_visible_picknets(dir.path()).err().unwrap().to_string();
        assert!(e.contains("picknet1_visible") && e.contains("takes 7 input channels"), "{e}");
    }

    #[test]
    fn labels_peak_at_the_picked_particle_and_the_second_target_is_the_far_pick() {
        let pts: Vec<Point3<f32>> =
            (0..10).map(|i| Point3::new(i as f32 * 0.01, 0.0, 0.0)).collect();
        let y = soft_labels_at(&pts, &[Point3::new(0.02, 0.0, 0.005)]);
        assert_eq!(argmax(&y), 2);
        assert!(y[2] < 1.0 && y[9] < 1e-6, "{y:?}");
        let pair = PickPair {
            obs: Vec::new(),
            flow: Vec::new(),
            pts: pts.clone(),
            targets: vec![pts[1], pts[8]],
        };
        assert_eq!(second_target(&pair, 0), vec![pts[8]]);
        assert_eq!(second_target(&pair, 9), vec![pts[1]]);
        assert_eq!(split(10, 0.1), (0..9, 9..10));
        assert_eq!(split(2, 0.0), (0..1, 1..2));
    }
}
