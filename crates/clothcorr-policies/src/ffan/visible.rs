//! FFAN on what a camera sees (`ffan:flow=corrnet`, preset `ffan-corrnet`): CorrNet's flow from
//! the camera's visible cloud to a goal cloud, RANSAC alignment on that flow, a second pass on
//! the aligned goal, then picks on the visible points and place = pick + flow.
//!
//! What it reads: the camera's view of the current state ([`Observation::view`]: its
//! back-projected depth pixels, never their particle ids), and for the goal either the camera's
//! view of it (`goal=visible`) or every particle of the goal as an unordered cloud without ids
//! (`goal=complete`, as the thesis gives it: **privileged**, [`Privilege::CompleteGoal`]). No
//! mesh, no particle state, no ground truth: the pick nets run on a kNN graph of the points
//! ([`VisiblePickNet`]), and the towel's size for the flow rule is read off the cloud.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_geom::RansacConfig;
use clothcorr_nets::models::{CorrNet, CorrNetConfig, PickOutput, VisiblePickNet, knn_index};
use clothcorr_nets::weights::load_model;
use clothcorr_sim::PickPlace;
use clothcorr_tasks::{CloudObservation, Decision, Observation, Policy, Privilege, TaskError};
use clothcorr_vision::VisiblePointCloud;
use nalgebra::{Isometry3, Point3, Vector3};

use super::features::{first_pick_channel, pick_features};
use super::net::{PickScores, models_dir};
use super::{action_from_picks, align_planar, clamp};
use crate::config::{FfanConfig, FlowSource, GoalCloud, PickSource, SecondPick};
use crate::{OracleFlow, OracleFlowParams, PolicyError, longest_flow_apart};

/// CorrNet's default weights file in the models folder (`corrnet-weights`).
pub const CORRNET_FILE: &str = "corrnet_visible_400.safetensors";

/// The seed the observation and the goal are resampled with to CorrNet's N and M points. Fixed,
/// so that one state always gives the same points (the training pairs drew theirs per pair).
pub const RESAMPLE_SEED: u64 = 0;

/// The visible-cloud pick nets' files in `dir`.
pub fn visible_picknet_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join("picknet1_visible.safetensors"), dir.join("picknet2_visible.safetensors")]
}

/// `corrnet-weights` resolved: relative to `dir` (the models folder) unless absolute.
pub fn corrnet_path(dir: &Path, weights: &str) -> PathBuf {
    let p = Path::new(weights);
    if p.is_absolute() { p.to_owned() } else { dir.join(p) }
}

/// The policy's label in errors raised before it has one.
const NAME: &str = "ffan:flow=corrnet";

fn net_err(net: &'static str) -> impl Fn(clothcorr_nets::NetsError) -> TaskError {
    move |source| PolicyError::Net { net, source }.at(NAME)
}

fn output_err(net: &'static str) -> impl Fn(burn::tensor::DataError) -> TaskError {
    move |e| PolicyError::Output { net, problem: format!("{e:?}") }.at(NAME)
}

/// Checks that `cloud` has points and that every coordinate is finite.
pub fn check_cloud(what: &'static str, cloud: &[Point3<f32>]) -> Result<(), TaskError> {
    if cloud.is_empty() {
        return Err(TaskError::Empty { what });
    }
    if let Some(index) = cloud.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(TaskError::NotFinite { what, index });
    }
    Ok(())
}

/// `points` resampled to exactly `n` ([`VisiblePointCloud::resample`], the resampling the
/// correspondence pairs were made with).
pub fn resample(
    points: &[Point3<f32>],
    n: usize,
    seed: u64,
) -> Result<Vec<Point3<f32>>, TaskError> {
    // The resampling reads positions only; a camera's points carry no particle ids, so the
    // cloud is given placeholders, which are dropped again.
    let cloud = VisiblePointCloud { points: points.to_vec(), particle: vec![0; points.len()] };
    Ok(cloud.resample(n, seed)?.points)
}

/// Flow between two unlabelled clouds: per point of the observation, where it goes in the goal.
pub trait CloudFlow: Send {
    /// A short name (`corrnet`).
    fn name(&self) -> &str;
    /// Points N the observation must have.
    fn points(&self) -> usize;
    /// Points M the goal must have.
    fn goal_points(&self) -> usize;
    /// Flow from `obs[i]` to its estimated place in the goal, m, one per observed point.
    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<Vec<Vector3<f32>>, TaskError>;
}

/// CorrNet (`clothcorr_nets::models::CorrNet`) as a [`CloudFlow`], fed exactly as its trainer
/// feeds it: N observed points, M goal points, each cloud's own kNN index of its k.
pub struct CorrNetFlow {
    model: CorrNet,
    config: CorrNetConfig,
    device: Device,
}

impl CorrNetFlow {
    /// Loads the weights at `path`.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        if !path.is_file() {
            return Err(PolicyError::Missing {
                what: "CorrNet weights",
                path: path.to_owned(),
                fix: "train them with `clothcorr train corrnet`, put them in the models folder (or set CLOTHCORR_MODELS), or pass corrnet-weights=FILE",
            }
            .at(NAME));
        }
        let device = Device::default();
        let (model, config) = load_model::<CorrNet>(path, &device).map_err(|source| {
            PolicyError::Weights {
                what: "CorrNet",
                path: path.to_owned(),
                source,
                fix: "pass a file written by `clothcorr train corrnet` as corrnet-weights",
            }
            .at(NAME)
        })?;
        Ok(Self { model, config, device })
    }

    /// A network as it is, with the configuration it was built from.
    pub fn new(model: CorrNet, config: CorrNetConfig) -> Self {
        Self { model, config, device: Device::default() }
    }
}

fn flat(points: &[Point3<f32>]) -> Vec<f32> {
    points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
}

impl CloudFlow for CorrNetFlow {
    fn name(&self) -> &str {
        "corrnet"
    }

    fn points(&self) -> usize {
        self.config.points
    }

    fn goal_points(&self) -> usize {
        self.config.goal_points
    }

    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        check_cloud("observed cloud", obs)?;
        check_cloud("goal cloud", goal)?;
        let (n, m) = (self.config.points, self.config.goal_points);
        for (what, got, expected) in
            [("observed cloud", obs.len(), n), ("goal cloud", goal.len(), m)]
        {
            if got != expected {
                return Err(TaskError::ParticleCountMismatch { what, expected, got });
            }
        }
        let k = self.config.knn;
        let obs_knn =
            knn_index(&[obs.to_vec()], k, &self.device).map_err(net_err("CorrNet's kNN"))?;
        let goal_knn =
            knn_index(&[goal.to_vec()], k, &self.device).map_err(net_err("CorrNet's kNN"))?;
        let t = |v: Vec<f32>, len: usize| {
            Tensor::<3>::from_data(TensorData::new(v, [1, len, 3]), &self.device)
        };
        let out = self
            .model
            .forward(t(flat(obs), n), t(flat(goal), m), &obs_knn, &goal_knn)
            .map_err(net_err("CorrNet"))?;
        let v = out
            .flow
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(output_err("CorrNet"))?;
        Ok(v.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect())
    }
}

/// The towel's longer side as the observed cloud shows it, m: its diameter in xy over √2 (a
/// flat square towel's side, however it is turned). A camera gives no mesh to read the side
/// from, and the rules only need it to keep two picks apart.
pub fn side_from_cloud(points: &[Point3<f32>]) -> f32 {
    let mut d2 = 0.0f32;
    for (i, p) in points.iter().enumerate() {
        for q in &points[i + 1..] {
            d2 = d2.max((p.xy() - q.xy()).norm_squared());
        }
    }
    d2.sqrt() / std::f32::consts::SQRT_2
}

/// Chooses the pick(s) and places on unlabelled points and their flow.
pub trait CloudPicks: Send {
    /// A short name (`flow-rule`, `picknet-visible`).
    fn name(&self) -> &str;
    /// The action, or `None` when there is nothing worth doing; `side` is the towel's side as
    /// [`side_from_cloud`] reads it, m.
    fn select(
        &mut self,
        points: &[Point3<f32>],
        flow: &[Vector3<f32>],
        side: f32,
    ) -> Result<Option<PickPlace>, TaskError>;
}

/// `oracle-flow`'s rule on the estimated flow: the longest flow, and the longest a third of the
/// towel from it.
#[derive(Debug, Clone, Default)]
pub struct RulePicks {
    /// The rule and its settings.
    pub rule: OracleFlow,
}

impl CloudPicks for RulePicks {
    fn name(&self) -> &str {
        "flow-rule"
    }

    fn select(
        &mut self,
        points: &[Point3<f32>],
        flow: &[Vector3<f32>],
        side: f32,
    ) -> Result<Option<PickPlace>, TaskError> {
        Ok(self.rule.pick_place_from_flow(points, flow, side))
    }
}

/// 3DPickNet1/2 on the visible points ([`VisiblePickNet`]): PickNet1's argmax is the first pick,
/// PickNet2 (with the Gaussian of the first) the second; one arm by PickNet2's arm score, the
/// picks' separation and the second's flow, as [`super::net::NetPicks`] decides on particles.
pub struct VisibleNetPicks {
    net1: VisiblePickNet,
    net2: VisiblePickNet,
    device: Device,
    /// One arm when PickNet2's arm score is below this (0.2 for a sigmoid net, 0.5 for a
    /// softmax one, as [`super::net::NetPicks::min_second`]).
    pub min_second: f32,
    /// One arm when the picks are closer than this in xy, m.
    pub min_separation: f32,
    /// One arm when the second's flow is shorter than this, m.
    pub min_flow: f32,
    /// A second arm at the longest flow a third of the towel from the first pick, not at
    /// PickNet2's argmax (`second-pick=flow`).
    pub second_by_flow: bool,
}

fn load_visible_net(path: &Path) -> Result<VisiblePickNet, TaskError> {
    load_model::<VisiblePickNet>(path, &Device::default()).map(|m| m.0).map_err(|source| {
        PolicyError::Weights {
            what: "visible-cloud 3DPickNet",
            path: path.to_owned(),
            source,
            fix: "train it with `clothcorr train picknet-visible` or pass picks=rule",
        }
        .at(NAME)
    })
}

impl VisibleNetPicks {
    /// Loads both nets from these files; `None` when either is not there.
    pub fn load_files([p1, p2]: [PathBuf; 2]) -> Result<Option<Self>, TaskError> {
        if !(p1.is_file() && p2.is_file()) {
            return Ok(None);
        }
        Ok(Some(Self::from_nets(load_visible_net(&p1)?, load_visible_net(&p2)?)?))
    }

    /// The two nets as they are: PickNet1 on `[xyz, flow]` (6 channels), PickNet2 on those and
    /// the first pick's Gaussian (7).
    pub fn from_nets(net1: VisiblePickNet, net2: VisiblePickNet) -> Result<Self, TaskError> {
        if net1.in_channels() != 6 || net2.in_channels() != 7 {
            return Err(PolicyError::Output {
                net: "visible-cloud 3DPickNet",
                problem: format!(
                    "PickNet1 must take 6 channels and PickNet2 7, got {} and {}; retrain them with `clothcorr train picknet-visible`",
                    net1.in_channels(),
                    net2.in_channels()
                ),
            }
            .at(NAME));
        }
        let min_second = match net2.output() {
            PickOutput::Sigmoid => 0.2,
            PickOutput::Softmax => 0.5,
        };
        Ok(Self {
            net1,
            net2,
            device: Device::default(),
            min_second,
            min_separation: 0.08,
            min_flow: 0.01,
            second_by_flow: false,
        })
    }

    fn run(
        &self,
        net: &VisiblePickNet,
        points: &[Point3<f32>],
        features: Vec<f32>,
    ) -> Result<Vec<f32>, TaskError> {
        let n = points.len();
        let graph = net
            .graph(&[points.to_vec()], &self.device)
            .map_err(net_err("the points' kNN graph"))?;
        let x = Tensor::<3>::from_data(
            TensorData::new(features, [1, n, net.in_channels()]),
            &self.device,
        );
        net.probabilities(x, &graph)
            .map_err(net_err("visible-cloud 3DPickNet"))?
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(output_err("visible-cloud 3DPickNet"))
    }

    /// PickNet1's scores, then PickNet2's given PickNet1's argmax.
    pub fn scores(
        &self,
        points: &[Point3<f32>],
        flow: &[Vector3<f32>],
    ) -> Result<PickScores, TaskError> {
        if flow.len() != points.len() {
            return Err(TaskError::ParticleCountMismatch {
                what: "pick input flow",
                expected: points.len(),
                got: flow.len(),
            });
        }
        let (obs, fl) =
            (flat(points), flow.iter().flat_map(|f| [f.x, f.y, f.z]).collect::<Vec<_>>());
        let p1 = self.run(&self.net1, points, pick_features(&obs, &fl, None, None))?;
        let first = argmax(&p1);
        let g = first_pick_channel(points, first);
        let p2 = self.run(&self.net2, points, pick_features(&obs, &fl, None, Some(&g)))?;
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

impl CloudPicks for VisibleNetPicks {
    fn name(&self) -> &str {
        "picknet-visible"
    }

    fn select(
        &mut self,
        points: &[Point3<f32>],
        flow: &[Vector3<f32>],
        side: f32,
    ) -> Result<Option<PickPlace>, TaskError> {
        let s = self.scores(points, flow)?;
        let second = match (s.two_arms(self.min_second), self.second_by_flow) {
            (false, _) => None,
            (true, false) => Some(s.second),
            (true, true) => {
                let len: Vec<f32> = flow.iter().map(|f| f.norm()).collect();
                let far = OracleFlowParams::default().min_pick_separation * side;
                longest_flow_apart(points, &len, s.first, far)
            }
        };
        Ok(Some(action_from_picks(
            points,
            flow,
            s.first,
            second,
            self.min_separation,
            self.min_flow,
        )))
    }
}

/// Settings of [`VisibleFfan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibleFfanParams {
    /// Passes of iterative flow estimation K (thesis Algorithm 2, on the moved points).
    pub iters: usize,
    /// Align the goal by RANSAC on the flow before the second pass.
    pub align: bool,
    /// RANSAC settings (its seed is mixed with the episode seed).
    pub ransac: RansacConfig,
    /// Stop once the mean estimated flow (after alignment) is below this, m.
    pub done_mean_flow_m: f32,
    /// Keep the goal where it is when the alignment would move the observed points by a mean of
    /// at most this, m ([`super::FfanParams::snap_m`]).
    pub snap_m: f32,
}

impl Default for VisibleFfanParams {
    fn default() -> Self {
        let p = super::FfanParams::default();
        Self {
            iters: p.iters,
            align: p.align,
            ransac: p.ransac,
            done_mean_flow_m: p.done_mean_flow_m,
            snap_m: p.snap_m,
        }
    }
}

/// What one decision found.
#[derive(Debug, Clone)]
pub struct VisiblePlan {
    /// The observed points the flow is of (the visible cloud resampled to CorrNet's N).
    pub points: Vec<Point3<f32>>,
    /// The goal cloud as CorrNet saw it in the first pass (resampled to its M).
    pub goal: Vec<Point3<f32>>,
    /// `goal_from_obs` found by RANSAC (identity without alignment or when snapped).
    pub goal_from_obs: Isometry3<f32>,
    /// RANSAC's inlier count (0 without alignment).
    pub inliers: usize,
    /// The final flow per point, to the aligned goal.
    pub flow: Vec<Vector3<f32>>,
    /// The action (`None`: nothing worth doing).
    pub action: Option<PickPlace>,
}

/// FFAN on the camera's points (`ffan:flow=corrnet`).
pub struct VisibleFfan {
    name: String,
    /// The flow between the clouds.
    pub flow: Box<dyn CloudFlow>,
    /// The pick selector.
    pub picks: Box<dyn CloudPicks>,
    /// Which goal cloud the flow runs to.
    pub goal: GoalCloud,
    /// Iterations, alignment and the stopping rule.
    pub params: VisibleFfanParams,
    seed: u64,
}

/// Builds `ffan:flow=corrnet` as `config` describes it with the weights in
/// [`models_dir`].
pub fn make_visible_ffan(config: &FfanConfig) -> Result<VisibleFfan, TaskError> {
    make_visible_ffan_in(config, &models_dir())
}

/// [`make_visible_ffan`] with the weights in `dir`.
pub fn make_visible_ffan_in(config: &FfanConfig, dir: &Path) -> Result<VisibleFfan, TaskError> {
    let name = config.label();
    if config.flow != FlowSource::Corrnet {
        return Err(PolicyError::WrongBuilder {
            setting: format!("{name} (flow other than corrnet)"),
            fix: "it runs on the simulator's particles; build it with ffan::make_ffan",
        }
        .at(name));
    }
    config.validate().map_err(|e| PolicyError::Config(e).at(name.clone()))?;
    let flow = CorrNetFlow::load(&corrnet_path(dir, &config.corrnet_weights))?;
    let picks: Box<dyn CloudPicks> = match config.picks {
        PickSource::Rule => Box::<RulePicks>::default(),
        PickSource::Bank => {
            return Err(PolicyError::WrongBuilder {
                setting: name.clone(),
                fix: "the pick bank's examples are the mesh's particles; use picks=auto, net or rule",
            }
            .at(name));
        }
        PickSource::Auto | PickSource::Net => {
            let paths = visible_picknet_paths(dir);
            match VisibleNetPicks::load_files(paths.clone())? {
                Some(mut p) => {
                    if let Some(t) = config.second.get() {
                        p.min_second = t;
                    }
                    p.second_by_flow = config.second_pick == SecondPick::Flow;
                    Box::new(p)
                }
                None if config.picks == PickSource::Net => {
                    return Err(PolicyError::Missing {
                        what: "visible-cloud 3DPickNet weights",
                        path: paths[0].clone(),
                        fix: "train them with `clothcorr train picknet-visible` or pass picks=rule",
                    }
                    .at(name));
                }
                None => Box::<RulePicks>::default(),
            }
        }
    };
    let params = VisibleFfanParams {
        iters: config.iters as usize,
        align: config.align.is_on(),
        snap_m: config.snap * 1e-3,
        ..VisibleFfanParams::default()
    };
    Ok(VisibleFfan::new(name, Box::new(flow), picks, config.goal, params))
}

impl VisibleFfan {
    /// A visible-cloud FFAN called `name`.
    pub fn new(
        name: impl Into<String>,
        flow: Box<dyn CloudFlow>,
        picks: Box<dyn CloudPicks>,
        goal: GoalCloud,
        params: VisibleFfanParams,
    ) -> Self {
        Self { name: name.into(), flow, picks, goal, params, seed: 0 }
    }

    /// `iters` passes of the flow from `obs` to `goal`, each on the points moved by the flow so
    /// far, summed.
    fn iterate(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        let mut moved = obs.to_vec();
        let mut total = vec![Vector3::zeros(); obs.len()];
        for _ in 0..self.params.iters.max(1) {
            let f = self.flow.flow(&moved, goal)?;
            if f.len() != obs.len() {
                return Err(TaskError::ParticleCountMismatch {
                    what: "estimated flow",
                    expected: obs.len(),
                    got: f.len(),
                });
            }
            if let Some(index) = f.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
                return Err(TaskError::NotFinite { what: "estimated flow", index });
            }
            for ((t, m), v) in total.iter_mut().zip(&mut moved).zip(&f) {
                *t += v;
                *m += v;
            }
        }
        Ok(total)
    }

    /// The whole pipeline on the camera's observed points and a goal cloud (any sizes: each is
    /// resampled to the flow's N and M with [`RESAMPLE_SEED`]).
    pub fn plan(
        &mut self,
        observed: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<VisiblePlan, TaskError> {
        check_cloud("visible cloud (the camera sees no cloth)", observed)?;
        check_cloud("goal cloud", goal)?;
        let obs = resample(observed, self.flow.points(), RESAMPLE_SEED)?;
        let goal = resample(goal, self.flow.goal_points(), RESAMPLE_SEED)?;
        let mut flow = self.iterate(&obs, &goal)?;
        let mut goal_from_obs = Isometry3::identity();
        let mut inliers = 0;
        if self.params.align {
            let config =
                RansacConfig { seed: self.params.ransac.seed ^ self.seed, ..self.params.ransac };
            let (t, n) = match align_planar(&obs, &flow, &config) {
                Ok(found) => found,
                // No three points whose flow one rigid motion explains: nothing to align by, so
                // the goal stays where it lies, as a snapped alignment does.
                Err(clothcorr_geom::GeomError::NoConsensus { .. }) => (Isometry3::identity(), 0),
                Err(e) => return Err(PolicyError::Ransac(e).at(self.name.clone())),
            };
            let moves = obs.iter().map(|p| (t * p - p).norm()).sum::<f32>() / obs.len() as f32;
            if moves > self.params.snap_m {
                goal_from_obs = t;
            }
            inliers = n;
            let obs_from_goal = goal_from_obs.inverse();
            let aligned: Vec<Point3<f32>> = goal.iter().map(|g| obs_from_goal * g).collect();
            flow = self.iterate(&obs, &aligned)?;
        }
        let mean = flow.iter().map(|f| f.norm()).sum::<f32>() / flow.len() as f32;
        let action = if mean < self.params.done_mean_flow_m {
            None
        } else {
            self.picks.select(&obs, &flow, side_from_cloud(&obs))?
        };
        Ok(VisiblePlan { points: obs, goal, goal_from_obs, inliers, flow, action })
    }

    /// The goal cloud this policy is given: the goal's every particle without ids
    /// (`goal=complete`, privileged) or the camera's view of it.
    fn goal_cloud(&self, obs: &Observation<'_>) -> Result<Vec<Point3<f32>>, TaskError> {
        match self.goal {
            GoalCloud::Complete => {
                // Privileged (CompleteGoal): every particle of the goal, read as an unordered
                // cloud; the order is lost in the resampling and never used.
                let goal = &obs.privileged.goal.positions;
                // The particle count is the towel's, not its state: it only checks that the goal
                // is of this towel.
                let particles = obs.privileged.state.positions.len();
                if goal.len() != particles {
                    return Err(TaskError::ParticleCountMismatch {
                        what: "complete goal cloud (a goal of another towel)",
                        expected: particles,
                        got: goal.len(),
                    });
                }
                Ok(goal.clone())
            }
            GoalCloud::Visible => Ok(obs.goal_view()?.cloud.points.clone()),
        }
    }
}

impl Policy for VisibleFfan {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
    }

    fn privileges(&self) -> Vec<Privilege> {
        match self.goal {
            GoalCloud::Complete => vec![Privilege::CompleteGoal],
            GoalCloud::Visible => Vec::new(),
        }
    }

    fn act_on_clouds(&mut self, obs: &CloudObservation<'_>) -> Result<Decision, TaskError> {
        let plan = self.plan(obs.observed, obs.goal)?;
        Ok(match plan.action {
            Some(a) => Decision::Act(super::clamp_to_workspace(a, obs.params)),
            None => Decision::Done,
        })
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let goal = self.goal_cloud(obs)?;
        // The camera's back-projected depth pixels; their particle ids are not read.
        let observed = &obs.view()?.cloud.points;
        let plan = self.plan(observed, &goal)?;
        Ok(match plan.action {
            Some(a) => Decision::Act(clamp(a, obs)),
            None => Decision::Done,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_nets::layers::DgcnnConfig;
    use clothcorr_nets::models::{FlowNet3dConfig, PickNet3dConfig, VisiblePickNetConfig};
    use clothcorr_nets::weights::save_model;
    use clothcorr_sim::{ClothState, SimParams, TowelParams};
    use clothcorr_tasks::{
        EpisodeOptions, Suite, SuiteSpec, generate_suite, run_episode, suite_spec,
    };

    use crate::config::resolve;

    fn tiny_corrnet() -> (CorrNet, CorrNetConfig) {
        let config = CorrNetConfig::new()
            .with_encoder(DgcnnConfig::new().with_channels(vec![8, 8]).with_emb_dims(16))
            .with_attention_heads(2)
            .with_residual_hidden(vec![8, 8, 8])
            .with_knn(6)
            .with_points(48)
            .with_goal_points(40);
        (config.init_seeded(&Device::default(), 3).unwrap(), config)
    }

    /// A models folder with a seeded random-init CorrNet and, with `nets`, visible pick nets.
    fn models(nets: bool) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let (net, config) = tiny_corrnet();
        save_model(&net, &config, &dir.path().join(CORRNET_FILE)).unwrap();
        if nets {
            let device = Device::default();
            for (path, channels, seed) in visible_picknet_paths(dir.path())
                .into_iter()
                .zip([6, 7])
                .zip([4, 5])
                .map(|((p, c), s)| (p, c, s))
            {
                let c = VisiblePickNetConfig::new(
                    PickNet3dConfig::picknet1()
                        .with_in_channels(channels)
                        .with_head_channels(4)
                        .with_output(PickOutput::Softmax),
                )
                .with_knn(6);
                save_model(&c.init_seeded(&device, seed).unwrap(), &c, &path).unwrap();
            }
        }
        dir
    }

    fn tiny_suite() -> Suite {
        let spec = SuiteSpec { count: 1, ..*suite_spec("fold-aligned").unwrap() };
        let towel = TowelParams { rows: 12, cols: 12, spacing: 0.025, mass: 0.0054 };
        generate_suite(&spec, &towel, &SimParams::default(), None).unwrap()
    }

    fn policy(label: &str, dir: &Path) -> Result<VisibleFfan, TaskError> {
        match resolve(label, &[]).unwrap().config {
            crate::PolicyConfig::Ffan(c) => make_visible_ffan_in(&c, dir),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_random_corrnet_on_a_tiny_towel_runs_end_to_end_to_a_valid_action() {
        let suite = tiny_suite();
        let options = EpisodeOptions::default();
        for (label, nets) in [
            ("ffan:flow=corrnet,picks=rule", false),
            ("ffan:flow=corrnet,goal=visible,picks=net", true),
            ("ffan:flow=corrnet,iters=2,align=off", false),
        ] {
            let dir = models(nets);
            let mut p = policy(label, dir.path()).unwrap();
            assert_eq!(p.name(), label);
            let want = if label.contains("goal=visible") {
                Vec::new()
            } else {
                vec![Privilege::CompleteGoal]
            };
            assert_eq!(p.privileges(), want, "{label}");
            let e = run_episode(&suite, &suite.cases[0], &mut p, 1, 7, &options).unwrap();
            // A random net's soft correspondence pulls every point towards the goal's centre:
            // a long flow, so an action, which the simulator took.
            assert_eq!(e.actions.len(), 1, "{label}");
            let a = &e.actions[0];
            assert!((1..=2).contains(&a.arms.len()));
            let (lo, hi) = (suite.params.workspace_min, suite.params.workspace_max);
            for arm in &a.arms {
                for p in [arm.pick, arm.place] {
                    assert!((0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]), "{label}: {a:?}");
                }
                assert_eq!(arm.place.z, 0.0);
            }
            // Seeded: the same episode again takes the same action, bit for bit.
            let again = run_episode(&suite, &suite.cases[0], &mut p, 1, 7, &options).unwrap();
            assert_eq!(again.actions, e.actions, "{label}");
        }
    }

    /// The flow that moves the observation's centroid onto the goal's: a goal that is the
    /// observation shifted is aligned away.
    struct CentroidFlow;

    impl CloudFlow for CentroidFlow {
        fn name(&self) -> &str {
            "centroid"
        }
        fn points(&self) -> usize {
            30
        }
        fn goal_points(&self) -> usize {
            30
        }
        fn flow(
            &mut self,
            obs: &[Point3<f32>],
            goal: &[Point3<f32>],
        ) -> Result<Vec<Vector3<f32>>, TaskError> {
            let c = |p: &[Point3<f32>]| {
                p.iter().map(|q| q.coords).sum::<Vector3<f32>>() / p.len() as f32
            };
            Ok(vec![c(goal) - c(obs); obs.len()])
        }
    }

    fn grid(n: usize, dx: f32) -> Vec<Point3<f32>> {
        (0..n * n)
            .map(|k| Point3::new((k % n) as f32 * 0.02 + dx, (k / n) as f32 * 0.02, 0.003))
            .collect()
    }

    #[test]
    fn a_shifted_goal_is_aligned_away_and_an_unaligned_one_is_acted_on() {
        let obs = grid(6, 0.0);
        let goal = grid(6, 0.05);
        let mut p = VisibleFfan::new(
            "test",
            Box::new(CentroidFlow),
            Box::<RulePicks>::default(),
            GoalCloud::Visible,
            VisibleFfanParams::default(),
        );
        let plan = p.plan(&obs, &goal).unwrap();
        assert!((plan.goal_from_obs.translation.vector.x - 0.05).abs() < 1e-4);
        assert!(plan.action.is_none(), "nothing left to do once the shift is undone");
        p.params.align = false;
        let plan = p.plan(&obs, &goal).unwrap();
        let a = plan.action.unwrap();
        assert!((a.arms[0].place.x - a.arms[0].pick.x - 0.05).abs() < 1e-4, "{a:?}");
        // The rule's towel side comes from the cloud: a 0.1 m square.
        assert!((side_from_cloud(&obs) - 0.1).abs() < 1e-5);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let mut p = VisibleFfan::new(
            "test",
            Box::new(CentroidFlow),
            Box::<RulePicks>::default(),
            GoalCloud::Visible,
            VisibleFfanParams::default(),
        );
        let obs = grid(6, 0.0);
        assert!(matches!(p.plan(&[], &obs), Err(TaskError::Empty { .. })));
        assert!(matches!(p.plan(&obs, &[]), Err(TaskError::Empty { .. })));
        let mut nan = obs.clone();
        nan[5].y = f32::NAN;
        assert!(matches!(p.plan(&nan, &obs), Err(TaskError::NotFinite { index: 5, .. })));
        assert!(matches!(p.plan(&obs, &nan), Err(TaskError::NotFinite { index: 5, .. })));

        // CorrNet itself takes exactly its N and M points.
        let (net, config) = tiny_corrnet();
        let mut flow = CorrNetFlow::new(net, config);
        let (n, m) = (grid(7, 0.0)[..48].to_vec(), grid(7, 0.0)[..40].to_vec());
        assert_eq!(flow.flow(&n, &m).unwrap().len(), 48);
        let e = flow.flow(&n, &n).unwrap_err();
        assert!(matches!(e, TaskError::ParticleCountMismatch { expected: 40, got: 48, .. }), "{e}");
        assert!(flow.flow(&n[..20], &m).is_err());

        // A goal of another towel: the complete goal must hold this towel's particles.
        let suite = tiny_suite();
        let dir = models(false);
        // The preset asks for pick nets, which this folder lacks: an error naming the command.
        let m = policy("ffan-corrnet", dir.path()).err().unwrap().to_string();
        assert!(m.contains("picknet1_visible") && m.contains("train picknet-visible"), "{m}");
        let mut p = policy("ffan:flow=corrnet,picks=rule", dir.path()).unwrap();
        let mut case = suite.cases[0].clone();
        let other = TowelParams { rows: 8, cols: 8, spacing: 0.025, mass: 0.0054 }.mesh().unwrap();
        case.goal = ClothState::flat(&other, 0.0025);
        let e = run_episode(&suite, &case, &mut p, 1, 0, &EpisodeOptions::default()).unwrap_err();
        assert!(
            matches!(e, TaskError::ParticleCountMismatch { expected: 144, got: 64, .. }),
            "{e}"
        );
    }

    #[test]
    fn weights_missing_or_of_the_wrong_kind_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let m = policy("ffan:flow=corrnet,picks=rule", dir.path()).err().unwrap().to_string();
        assert!(m.contains(CORRNET_FILE) && m.contains("train corrnet"), "{m}");
        // A 3DFlowNet file given as CorrNet.
        let device = Device::default();
        let fc = FlowNet3dConfig::new().with_gat_head_channels(4);
        save_model(
            &fc.init_seeded(&device, 1).unwrap(),
            &fc,
            &dir.path().join("flownet.safetensors"),
        )
        .unwrap();
        let m =
            policy("ffan:flow=corrnet,picks=rule,corrnet-weights=flownet.safetensors", dir.path())
                .err()
                .unwrap()
                .to_string();
        assert!(
            m.contains("flownet.safetensors") && m.contains("CorrNet") && m.contains("FlowNet3d"),
            "{m}"
        );
        // A mesh-graph 3DPickNet given as a visible-cloud one.
        let dir = models(false);
        let pc = PickNet3dConfig::picknet1();
        let [p1, p2] = visible_picknet_paths(dir.path());
        save_model(&pc.init_seeded(&device, 1).unwrap(), &pc, &p1).unwrap();
        save_model(
            &pc.clone().with_in_channels(7).init_seeded(&device, 2).unwrap(),
            &pc.with_in_channels(7),
            &p2,
        )
        .unwrap();
        let m = policy("ffan:flow=corrnet,picks=net", dir.path()).err().unwrap().to_string();
        assert!(m.contains("picknet1_visible") && m.contains("PickNet3d"), "{m}");
        // The particle pipeline's builder refuses flow=corrnet, and this one every other flow.
        let c = FfanConfig::resolve("ffan-corrnet").unwrap();
        assert!(super::super::make_ffan_in(&c, dir.path()).is_err());
        assert!(make_visible_ffan_in(&FfanConfig::default(), dir.path()).is_err());
    }
}
