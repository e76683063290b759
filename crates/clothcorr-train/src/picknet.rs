//! 3DPickNet1 and 3DPickNet2's trainer: weighted BCE (or a cross-entropy with a "no pick"
//! entry) to soft pick labels, PickNet2 fed PickNet1's current first pick, validated by the
//! distance of the first pick to the nearest true pick.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use clothcorr_nets::layers::GraphEdges;
use clothcorr_nets::models::{
    PickNet3d, PickNet3dConfig, PickOutput, mesh_graph, with_no_pick_logit,
};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_policies::ffan::features::{
    PICK_SIGMA_M, first_pick_channel, goal_layer_channels, pick_features, takes_goal_layers,
};
use clothcorr_tasks::FoldData;

use crate::supervised::{SupervisedRun, SupervisedTask, TaskStart, train_supervised};
use crate::tensors::{host, points, tensor2, tensor3};
use crate::{Progress, TrainConfig, TrainError, TrainState, run_files};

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

fn weighted_bce(logits: Tensor<2>, labels: Tensor<2>, weights: Tensor<2>) -> Tensor<1> {
    let l =
        logits.clone().clamp_min(0.0) - logits.clone() * labels + logits.abs().neg().exp().log1p();
    (l * weights.clone()).sum() / weights.sum()
}

/// The pick nets' loss on logits `[b, n]` against soft labels `labels` (`b·n`, row-major): the
/// thesis' BCE weighted `1 + bump·label` ([`PickOutput::Sigmoid`]), or the cross-entropy of
/// `softmax([l, 0])` against the labels normalised per row, where a row without labels (no
/// second arm) puts all its mass on the "no pick" entry ([`PickOutput::Softmax`]).
pub(crate) fn pick_loss(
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

pub(crate) fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |b, (k, &x)| if x > b.1 { (k, x) } else { b })
        .0
}

/// One sample's particles, input flow and (with `--goal-layers`) goal-layer channels.
type PickInput = (Vec<nalgebra::Point3<f32>>, Vec<f32>, Option<Vec<[f32; 2]>>);

/// Trains 3DPickNet1 and 3DPickNet2 together on each sample's input flow
/// ([`FoldSample::pick_input_flow`]: the ground truth, or the estimate [`estimate_pick_flows`]
/// put there): PickNet1 on [xyz, flow] to the picked particles (soft labels), PickNet2 on [xyz,
/// flow, Gaussian of PickNet1's current first pick] to the other arm's pick (none for one-arm
/// samples). Files `picknet1.*`, `picknet2.*` in `out` (state and curves under `picknet`).
///
/// [`FoldSample::pick_input_flow`]: clothcorr_tasks::FoldSample::pick_input_flow
/// [`estimate_pick_flows`]: crate::estimate_pick_flows
pub fn train_picknet(
    data: &FoldData,
    out: &Path,
    config: &TrainConfig,
    model_config: &PickNet3dConfig,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    let [w1, ..] = run_files(out, "picknet1");
    let [w2, ..] = run_files(out, "picknet2");
    let run = SupervisedRun {
        weights: vec![w1.clone(), w2.clone()],
        ..SupervisedRun::fold(data, out, "picknet", config)
    };
    train_supervised(
        &run,
        |start| PickTrainer::start(data, config, model_config, [w1, w2], start),
        on_step,
    )
}

/// 3DPickNet1 and 3DPickNet2 as the supervised loop trains them: one step is a step of each,
/// its loss their sum.
struct PickTrainer<'a> {
    data: &'a FoldData,
    goal_layers: bool,
    pick_weight: f32,
    c1: PickNet3dConfig,
    c2: PickNet3dConfig,
    w1: PathBuf,
    w2: PathBuf,
    device: Device,
    net1: PickNet3d,
    net2: PickNet3d,
    opt1: ModuleOptimizer,
    opt2: ModuleOptimizer,
    /// The mesh graph repeated for a batch.
    graph: GraphEdges,
    /// The mesh graph once, on the inner backend the validated nets run on.
    val_graph: GraphEdges,
    val: Vec<usize>,
}

impl<'a> PickTrainer<'a> {
    fn start(
        data: &'a FoldData,
        config: &TrainConfig,
        model_config: &PickNet3dConfig,
        [w1, w2]: [PathBuf; 2],
        start: &TaskStart,
    ) -> Result<Self, TrainError> {
        // PickNet1 takes `model_config` as given; PickNet2 the same with the Gaussian channel.
        let extra = if config.goal_layers { 2 } else { 0 };
        let (c1, c2) = (
            model_config.clone().with_in_channels(6 + extra),
            model_config.clone().with_in_channels(7 + extra),
        );
        let device = Device::default().autodiff();
        let (net1, net2): (PickNet3d, PickNet3d) = if start.resumed {
            (load_model::<PickNet3d>(&w1, &device)?.0, load_model::<PickNet3d>(&w2, &device)?.0)
        } else {
            (c1.init_seeded(&device, config.seed)?, c2.init_seeded(&device, config.seed ^ 1)?)
        };
        let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &device)?
            .repeat(config.batch)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let val_graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &Device::default())?;
        Ok(Self {
            data,
            goal_layers: config.goal_layers,
            pick_weight: config.pick_weight,
            c1,
            c2,
            w1,
            w2,
            device,
            net1,
            net2,
            opt1: AdamConfig::new().init(),
            opt2: AdamConfig::new().init(),
            graph,
            val_graph,
            val: start.val.clone(),
        })
    }
}

impl SupervisedTask for PickTrainer<'_> {
    fn step(&mut self, batch: &[usize], learning_rate: f64) -> Result<f64, TrainError> {
        let (data, device) = (self.data, &self.device);
        let (n, b) = (data.mesh.len(), batch.len());
        let bump = self.pick_weight - 1.0;
        let (mut x1, mut y1) = (Vec::new(), Vec::new());
        // Each sample's particles, input flow and goal-layer channels, for both nets.
        let inputs: Vec<PickInput> = batch
            .iter()
            .map(|&k| {
                let s = &data.samples[k];
                let pts = points(&s.obs);
                let layers = self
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
        let logits1 =
            self.net1.forward(tensor3(x1, [b, n, self.c1.in_channels], device), &self.graph)?;
        let scores1 = host(logits1.clone().detach())?;
        let loss1 = pick_loss(self.c1.output, logits1, y1, bump, device);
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
        let logits2 =
            self.net2.forward(tensor3(x2, [b, n, self.c2.in_channels], device), &self.graph)?;
        let loss2 = pick_loss(self.c2.output, logits2, y2, bump, device);
        let value =
            f64::from(loss1.clone().into_scalar::<f32>() + loss2.clone().into_scalar::<f32>());
        // The optimisers take the modules by value; the clones share their parameters.
        let g1 = GradientsParams::from_grads(loss1.backward(), &self.net1);
        self.net1 = self.opt1.step(learning_rate, self.net1.clone(), g1);
        let g2 = GradientsParams::from_grads(loss2.backward(), &self.net2);
        self.net2 = self.opt2.step(learning_rate, self.net2.clone(), g2);
        Ok(value)
    }

    fn validate(&mut self) -> Result<(f64, f64), TrainError> {
        let (v1, v2) = (self.net1.valid(), self.net2.valid());
        pick_error(&v1, &v2, self.data, &self.val, &self.val_graph, self.pick_weight)
    }

    fn save(&self) -> Result<(), TrainError> {
        save_model(&self.net1.valid(), &self.c1, &self.w1)?;
        Ok(save_model(&self.net2.valid(), &self.c2, &self.w2)?)
    }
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
        let first = argmax(&host(logits.clone())?);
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

#[cfg(test)]
mod tests {
    use clothcorr_sim::{ClothMesh, ClothState};

    use super::*;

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
