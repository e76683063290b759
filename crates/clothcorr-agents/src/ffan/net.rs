//! The learned parts of FFAN: 3DFlowNet as a [`FlowEstimator`] and 3DPickNet1/2 as a
//! [`PickSelector`], loaded from the models folder.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::layers::GraphEdges;
use clothcorr_nets::models::{FlowNet3d, PickNet3d, PickOutput, mesh_graph};
use clothcorr_nets::weights::load_model;
use clothcorr_sim::{ClothMesh, PickPlace};
use clothcorr_tasks::TaskError;
use nalgebra::{Point3, Vector3};

use super::{FlowEstimator, PickSelector, action_from_picks};
use crate::train::{first_pick_channel, goal_layer_channels, pick_features, takes_goal_layers};

/// The folder weights are looked up in: `$CLOTHCORR_MODELS`, else `models/`.
pub fn models_dir() -> PathBuf {
    std::env::var_os("CLOTHCORR_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("models"))
}

/// 3DFlowNet's weights file in `dir`.
pub fn flownet_path(dir: &Path) -> PathBuf {
    dir.join("flownet.safetensors")
}

/// The weights of the 3DFlowNet FFAN's second pass uses (on the goal aligned by RANSAC) in
/// `dir`, when there: the net fine-tuned on aligned goals only (README).
pub fn aligned_flownet_path(dir: &Path) -> PathBuf {
    dir.join("flownet_aligned.safetensors")
}

/// 3DPickNet1's and 3DPickNet2's weights files in `dir`.
pub fn picknet_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join("picknet1.safetensors"), dir.join("picknet2.safetensors")]
}

/// The pick nets trained on aligned goals only, which FFAN uses beside `flownet_aligned` when
/// the goal needed no turning (README).
pub fn aligned_picknet_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join("picknet1_aligned.safetensors"), dir.join("picknet2_aligned.safetensors")]
}

fn policy_err(problem: String) -> TaskError {
    TaskError::Policy { policy: "ffan".into(), problem }
}

/// The mesh graph for `mesh`, cached while the mesh stays the same.
struct GraphCache {
    key: Option<(usize, usize, usize)>,
    graph: Option<GraphEdges>,
}

impl GraphCache {
    fn get(&mut self, mesh: &ClothMesh, device: &Device) -> Result<&GraphEdges, TaskError> {
        let key = (mesh.rows, mesh.cols, mesh.edges.len());
        if self.key != Some(key) || self.graph.is_none() {
            let g = mesh_graph(mesh, device).map_err(|e| policy_err(format!("mesh graph: {e}")))?;
            self.graph = Some(g);
            self.key = Some(key);
        }
        self.graph.as_ref().ok_or_else(|| policy_err("mesh graph missing".into()))
    }
}

fn flat(points: &[Point3<f32>]) -> Vec<f32> {
    points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
}

fn to_host(t: Tensor<3>) -> Result<Vec<f32>, TaskError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| policy_err(format!("network output: {e:?}")))
}

/// 3DFlowNet as a flow estimator (one forward pass per call; FFAN iterates).
pub struct NetFlow {
    model: FlowNet3d,
    device: Device,
    graph: GraphCache,
}

impl NetFlow {
    /// Loads the weights at `path`.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        let device = Device::default();
        let (model, _) = load_model::<FlowNet3d>(&device_path(path)?, &device).map_err(|e| {
            policy_err(format!("{e}; train it with `clothcorr train flownet` or pass --flow gt"))
        })?;
        Ok(Self { model, device, graph: GraphCache { key: None, graph: None } })
    }
}

fn device_path(path: &Path) -> Result<PathBuf, TaskError> {
    if path.is_file() {
        Ok(path.to_owned())
    } else {
        Err(policy_err(format!(
            "no weights at {}; train them with `clothcorr train` (or set CLOTHCORR_MODELS), or pass --flow gt",
            path.display()
        )))
    }
}

impl FlowEstimator for NetFlow {
    fn name(&self) -> &str {
        "net"
    }

    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        super::check_clouds_of(obs, goal, mesh)?;
        let n = obs.len();
        let graph = self.graph.get(mesh, &self.device)?;
        let t = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [1, n, 3]), &self.device);
        let out = self
            .model
            .forward(t(flat(obs)), t(flat(goal)), graph)
            .map_err(|e| policy_err(format!("3DFlowNet: {e}")))?;
        let v = to_host(out)?;
        Ok(v.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect())
    }
}

/// 3DPickNet1 → first pick; 3DPickNet2 on the Gaussian of the first → second pick; one arm when
/// PickNet2's arm score is low, the picks are close or the second's flow is short.
pub struct NetPicks {
    net1: PickNet3d,
    net2: PickNet3d,
    device: Device,
    graph: GraphCache,
    /// One arm when PickNet2's arm score ([`PickScores::arm_score`]) is below this: set on
    /// loading by how PickNet2's output is read, 0.2 for a sigmoid net (FabricFlowNet's best
    /// probability) and 0.5 for a softmax one (half its mass on particles, the rest on "no
    /// pick").
    pub min_second: f32,
    /// One arm when the picks are closer than this in xy, m (FabricFlowNet: 30 px ≈ 8 cm).
    pub min_separation: f32,
    /// One arm when the second's flow is shorter than this, m.
    pub min_flow: f32,
}

impl NetPicks {
    /// Loads both nets from `dir`; `None` when their files are not there.
    pub fn load(dir: &Path) -> Result<Option<Self>, TaskError> {
        Self::load_files(picknet_paths(dir))
    }

    /// Loads 3DPickNet1 and 3DPickNet2 from these two files; `None` when they are not there.
    pub fn load_files([p1, p2]: [PathBuf; 2]) -> Result<Option<Self>, TaskError> {
        if !(p1.is_file() && p2.is_file()) {
            return Ok(None);
        }
        let device = Device::default();
        let load = |p: &Path| {
            load_model::<PickNet3d>(p, &device)
                .map(|m| m.0)
                .map_err(|e| policy_err(format!("{e}; retrain with `clothcorr train picknet`")))
        };
        let net2 = load(&p2)?;
        let min_second = match net2.output() {
            PickOutput::Sigmoid => 0.2,
            PickOutput::Softmax => 0.5,
        };
        Ok(Some(Self {
            net1: load(&p1)?,
            net2,
            device: device.clone(),
            graph: GraphCache { key: None, graph: None },
            min_second,
            min_separation: 0.08,
            min_flow: 0.01,
        }))
    }
}

impl PickSelector for NetPicks {
    fn name(&self) -> &str {
        "picknet"
    }

    fn select(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Option<PickPlace>, TaskError> {
        let scores = self.scores(positions, flow, goal, mesh)?;
        let second = scores.two_arms(self.min_second).then_some(scores.second);
        Ok(Some(action_from_picks(
            positions,
            flow,
            scores.first,
            second,
            self.min_separation,
            self.min_flow,
        )))
    }
}

/// What 3DPickNet1/2 say about one observation and flow.
#[derive(Debug, Clone)]
pub struct PickScores {
    /// PickNet1's probability per particle, and its argmax.
    pub first_probabilities: Vec<f32>,
    pub first: usize,
    /// PickNet2's probability per particle (given `first`), and its argmax.
    pub second_probabilities: Vec<f32>,
    pub second: usize,
    /// How PickNet2's output is read.
    pub output: PickOutput,
}

impl PickScores {
    /// Whether PickNet2 asks for a second arm: its best probability (a sigmoid net), or the
    /// mass its particles hold (a softmax net: the rest is "no pick"), is at least `threshold`.
    pub fn two_arms(&self, threshold: f32) -> bool {
        self.arm_score() >= threshold
    }

    /// PickNet2's best probability (sigmoid) or its particles' mass (softmax).
    pub fn arm_score(&self) -> f32 {
        match self.output {
            PickOutput::Sigmoid => self.second_probabilities[self.second],
            PickOutput::Softmax => self.second_mass(),
        }
    }

    /// Σ of PickNet2's probabilities over the particles.
    pub fn second_mass(&self) -> f32 {
        self.second_probabilities.iter().sum()
    }
}

impl NetPicks {
    /// Runs PickNet1, then PickNet2 on the Gaussian of PickNet1's argmax.
    pub fn scores(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<PickScores, TaskError> {
        let n = positions.len();
        if n != mesh.len() || flow.len() != n {
            return Err(TaskError::ParticleCountMismatch {
                what: "pick input",
                expected: mesh.len(),
                got: n,
            });
        }
        let obs = flat(positions);
        let fl: Vec<f32> = flow.iter().flat_map(|f| [f.x, f.y, f.z]).collect();
        let graph = self.graph.get(mesh, &self.device)?.clone();
        let run = |net: &PickNet3d, feats: Vec<f32>, c: usize| -> Result<Vec<f32>, TaskError> {
            let t = Tensor::<3>::from_data(TensorData::new(feats, [1, n, c]), &self.device);
            let p =
                net.probabilities(t, &graph).map_err(|e| policy_err(format!("3DPickNet: {e}")))?;
            p.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| policy_err(format!("{e:?}")))
        };
        // Nets trained with `--goal-layers` take two more channels from the goal cloud.
        let layers = takes_goal_layers(&self.net1)
            .then(|| goal_layer_channels(positions, goal, mesh.spacing));
        let (c1, c2) = (self.net1.in_channels(), self.net2.in_channels());
        let p1 = run(&self.net1, pick_features(&obs, &fl, layers.as_deref(), None), c1)?;
        let first = argmax(&p1);
        let g = first_pick_channel(positions, first);
        let p2 = run(&self.net2, pick_features(&obs, &fl, layers.as_deref(), Some(&g)), c2)?;
        let second = argmax(&p2);
        Ok(PickScores {
            first_probabilities: p1,
            first,
            second_probabilities: p2,
            second,
            output: self.net2.output(),
        })
    }
}

fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |b, (k, &x)| if x > b.1 { (k, x) } else { b })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_softmax_picknet2_asks_for_two_arms_by_its_mass_and_a_sigmoid_one_by_its_best() {
        let scores = |output, p2: Vec<f32>| PickScores {
            first_probabilities: vec![0.9, 0.0, 0.0],
            first: 0,
            second: argmax(&p2),
            second_probabilities: p2,
            output,
        };
        // Spread over particles: no one is likely, yet the mass says "a second arm".
        let spread = scores(PickOutput::Softmax, vec![0.0, 0.3, 0.3]);
        assert!((spread.arm_score() - 0.6).abs() < 1e-6);
        assert!(spread.two_arms(0.5) && !spread.two_arms(0.7));
        let sigmoid = scores(PickOutput::Sigmoid, vec![0.0, 0.3, 0.3]);
        assert!((sigmoid.arm_score() - 0.3).abs() < 1e-6);
        assert!(sigmoid.two_arms(0.2) && !sigmoid.two_arms(0.5));
    }
}
