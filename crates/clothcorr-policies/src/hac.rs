//! HAC-Cloth (thesis ch. 5, on HACMan): hybrid actor-critic maps over the camera's visible cloud.
//!
//! The observation is the camera's visible cloud (back-projected depth pixels), resampled to
//! [`HacObserver::points`] points by farthest point sampling, in the world frame. Per point the
//! networks see its position and the goal input ([`HacInput`]). The policy's action is hybrid:
//! a point `i` of the observed cloud (the particle under it is grasped) and a motion
//! `a ∈ [−1, 1]³` per point ([`ActionMap`]). At evaluation the policy takes the point of the
//! highest `Q1(s, i, a_i)` with the actor's `a_i`.
//!
//! The training (TD3 with HACMan's hybrid update) is `clothcorr-rl`; this module holds what both
//! the trainer and the evaluated policy need, so that the two see the same inputs bit for bit.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::models::{ActorMap, CriticMap, HacMapConfig, PointNet2Index};
use clothcorr_nets::weights::load_model;
use clothcorr_sim::{ClothMesh, ClothState, PickPlace, SimParams};
use clothcorr_tasks::corr_data::{goal_cloud, observe_cloud};
use clothcorr_tasks::{CloudObservation, Decision, Observation, Policy, Privilege, TaskError};
use clothcorr_vision::PinholeCamera;
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::ffan::visible::{CloudFlow, CorrNetFlow};

/// Points of the observed cloud the policies see (thesis: 400).
pub const OBSERVED_POINTS: usize = 400;

/// What HAC-Cloth is trained to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HacTask {
    /// Reach a folded goal (single- or multi-step) from the flat towel.
    Fold,
    /// Reach the flat towel at the centre from a crumpled, folded or flipped start.
    Smooth,
}

impl HacTask {
    /// `fold` or `smooth`.
    pub fn name(self) -> &'static str {
        match self {
            HacTask::Fold => "fold",
            HacTask::Smooth => "smooth",
        }
    }
}

/// The goal input of HAC-Cloth's networks (thesis Tables 5.4 and 5.5), named as the presets
/// name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HacInput {
    /// Ground-truth correspondences: per observed point, its particle's goal position minus the
    /// point. **Privileged** (full state, ground-truth flow).
    Gt,
    /// CorrNet's flow from the observed cloud to the goal's complete cloud (no particle ids;
    /// **privileged**: the goal's complete cloud, as the thesis gives it).
    Estimated,
    /// The goal's complete cloud itself, appended to the observed points with a flag channel;
    /// no correspondences (**privileged**: the complete goal cloud).
    GoalPoints,
    /// No goal input: the goal is fixed (the flat towel at the centre, for smoothing).
    None,
}

impl HacInput {
    /// Every input, in the tables' order.
    pub const ALL: [HacInput; 4] =
        [HacInput::Gt, HacInput::Estimated, HacInput::GoalPoints, HacInput::None];

    /// `gt`, `estimated`, `goal-points` or `none`.
    pub fn name(self) -> &'static str {
        match self {
            HacInput::Gt => "gt",
            HacInput::Estimated => "estimated",
            HacInput::GoalPoints => "goal-points",
            HacInput::None => "none",
        }
    }

    /// Feature channels per point: the position and the input's own.
    pub fn channels(self) -> usize {
        match self {
            HacInput::Gt | HacInput::Estimated => 6,
            HacInput::GoalPoints => 4,
            HacInput::None => 3,
        }
    }

    /// The privileged information the input carries (the camera's view is not).
    pub fn privileges(self) -> Vec<Privilege> {
        match self {
            HacInput::Gt => vec![Privilege::FullState, Privilege::GroundTruthFlow],
            HacInput::Estimated | HacInput::GoalPoints => vec![Privilege::CompleteGoal],
            HacInput::None => vec![],
        }
    }
}

/// How a per-point motion `a ∈ [−1, 1]³` becomes the picker's motion: the place lies at
/// `pick + reach · (a_x, a_y)` in the table plane, so that one action reaches across the
/// towel's diagonal, at height `max_height · (a_z + 1) / 2` above the table (the simulator
/// carries the grasp at the higher of its lift height and the place height, and lowers it
/// towards the place height before the release). Components outside [−1, 1] are clamped, and
/// the place is clamped into the workspace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionMap {
    /// The planar displacement at `|a_x| = 1`, m.
    pub reach: f32,
    /// The place height at `a_z = 1`, m.
    pub max_height: f32,
}

impl ActionMap {
    /// For a towel of side `side` m: reach = its diagonal, place heights up to 0.15 m.
    pub fn for_towel(side: f32) -> Self {
        Self { reach: side * std::f32::consts::SQRT_2, max_height: 0.15 }
    }

    /// The one-arm pick-and-place of picking at `pick` and moving by `motion`. A non-finite
    /// motion or pick is an error naming the fix.
    pub fn pick_place(
        &self,
        pick: Point3<f32>,
        motion: [f32; 3],
        params: &SimParams,
    ) -> Result<PickPlace, TaskError> {
        if !motion.iter().all(|v| v.is_finite()) || !pick.coords.iter().all(|v| v.is_finite()) {
            return Err(PolicyError::BadAction {
                problem: format!("pick {pick:?} with motion {motion:?} is not finite"),
            }
            .at(NAME));
        }
        let a = motion.map(|v| v.clamp(-1.0, 1.0));
        let clamp =
            |v: f32, axis: usize| v.clamp(params.workspace_min[axis], params.workspace_max[axis]);
        let place = Point3::new(
            clamp(pick.x + self.reach * a[0], 0),
            clamp(pick.y + self.reach * a[1], 1),
            clamp(self.max_height * 0.5 * (a[2] + 1.0), 2),
        );
        let pick = Point3::new(clamp(pick.x, 0), clamp(pick.y, 1), clamp(pick.z, 2));
        Ok(PickPlace::one_arm(pick, place))
    }

    /// The motion that moves a pick at `pick` to `place` (the inverse of [`Self::pick_place`]
    /// inside its range; clamped to [−1, 1]³ outside): demonstrations become actions so.
    pub fn motion(&self, pick: Point3<f32>, place: Point3<f32>) -> [f32; 3] {
        let d = place - pick;
        [
            (d.x / self.reach).clamp(-1.0, 1.0),
            (d.y / self.reach).clamp(-1.0, 1.0),
            (2.0 * place.z / self.max_height - 1.0).clamp(-1.0, 1.0),
        ]
    }
}

/// One observation as HAC-Cloth's networks take it.
#[derive(Debug, Clone, PartialEq)]
pub struct HacObservation {
    /// Every point's position, world frame, m: the observed points first, then (for
    /// [`HacInput::GoalPoints`]) the goal's.
    pub positions: Vec<Point3<f32>>,
    /// `channels` features per point, row-major.
    pub features: Vec<f32>,
    /// The first `pickable` points are observed ones, the only ones a pick may take.
    pub pickable: usize,
    /// Features per point.
    pub channels: usize,
}

impl HacObservation {
    /// Points in all.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether it has no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Turns a state and a goal into a [`HacObservation`] for one goal input.
#[derive(Clone)]
pub struct HacObserver {
    input: HacInput,
    points: usize,
    corrnet: Option<CorrNetFlowCell>,
}

/// CorrNet behind a clone that reloads nothing (the model's tensors are shared).
#[derive(Clone)]
struct CorrNetFlowCell(std::sync::Arc<std::sync::Mutex<CorrNetFlow>>);

impl HacObserver {
    /// An observer of `points` observed points for `input`; [`HacInput::Estimated`] needs
    /// `corrnet` (CorrNet's weights file), whose N must equal `points`.
    pub fn new(input: HacInput, points: usize, corrnet: Option<&Path>) -> Result<Self, TaskError> {
        if points == 0 {
            return Err(TaskError::Empty { what: "HAC-Cloth observation (0 points asked for)" });
        }
        let corrnet = match (input, corrnet) {
            (HacInput::Estimated, Some(path)) => {
                let flow = CorrNetFlow::load(path)?;
                if flow.points() != points {
                    return Err(PolicyError::BadAction {
                        problem: format!(
                            "CorrNet {} takes {} observed points, this policy {points}; train a \
                             CorrNet with --points {points} or give the policy its N",
                            path.display(),
                            flow.points()
                        ),
                    }
                    .at(NAME));
                }
                Some(CorrNetFlowCell(std::sync::Arc::new(std::sync::Mutex::new(flow))))
            }
            (HacInput::Estimated, None) => {
                return Err(PolicyError::Missing {
                    what: "CorrNet weights for the `estimated` input",
                    path: PathBuf::new(),
                    fix: "pass corrnet-weights=FILE (models/corrnet_visible_400.safetensors)",
                }
                .at(NAME));
            }
            _ => None,
        };
        Ok(Self { input, points, corrnet })
    }

    /// Its goal input.
    pub fn input(&self) -> HacInput {
        self.input
    }

    /// Observed points per observation.
    pub fn points(&self) -> usize {
        self.points
    }

    /// Observes `state` through `camera` towards `goal` (the goal's full state: the `gt`
    /// input reads its particles, `estimated` and `goal-points` its complete cloud, `none`
    /// nothing). `seed` seeds the resampling of the goal cloud.
    pub fn observe(
        &self,
        camera: &PinholeCamera,
        mesh: &ClothMesh,
        state: &ClothState,
        goal: &ClothState,
        seed: u64,
    ) -> Result<HacObservation, TaskError> {
        let cloud = observe_cloud(camera, mesh, state, false, self.points, seed)?;
        if self.input != HacInput::Gt {
            return self.observe_resampled(cloud.points, &goal.positions, seed);
        }
        crate::ffan::visible::check_cloud("observed cloud", &cloud.points)?;
        if goal.positions.len() != state.positions.len() {
            return Err(TaskError::ParticleCountMismatch {
                what: "goal state",
                expected: state.positions.len(),
                got: goal.positions.len(),
            });
        }
        let flow: Vec<[f32; 3]> = cloud
            .points
            .iter()
            .zip(&cloud.particle)
            .map(|(p, &k)| {
                let f: Vector3<f32> = goal.positions[k as usize] - p;
                [f.x, f.y, f.z]
            })
            .collect();
        let n = cloud.points.len();
        Ok(HacObservation {
            features: with_extra(&cloud.points, &flow),
            positions: cloud.points,
            pickable: n,
            channels: 6,
        })
    }

    /// Observes a real camera's clouds (table frame): `observed`, the cloth's visible cloud
    /// (resampled here to the observer's N with `seed`, as [`HacObserver::observe`] resamples
    /// the camera's pixels), towards `goal`, the goal's cloud. The `gt` input needs the
    /// simulator's particle ids and is refused.
    pub fn observe_clouds(
        &self,
        observed: &[Point3<f32>],
        goal: &[Point3<f32>],
        seed: u64,
    ) -> Result<HacObservation, TaskError> {
        if self.input == HacInput::Gt {
            return Err(TaskError::NeedsSimulator {
                policy: format!("{NAME} (input=gt)"),
                needs: self
                    .input
                    .privileges()
                    .iter()
                    .map(|p| p.describe())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        crate::ffan::visible::check_cloud("observed cloud (the camera sees no cloth)", observed)?;
        crate::ffan::visible::check_cloud("goal cloud", goal)?;
        let points = crate::ffan::visible::resample(observed, self.points, seed)?;
        self.observe_resampled(points, goal, seed)
    }

    /// The observation of `points` (already resampled to N) towards the goal cloud `goal`, for
    /// every input but `gt`.
    fn observe_resampled(
        &self,
        points: Vec<Point3<f32>>,
        goal: &[Point3<f32>],
        seed: u64,
    ) -> Result<HacObservation, TaskError> {
        crate::ffan::visible::check_cloud("observed cloud", &points)?;
        let n = points.len();
        let xyz = |p: &Point3<f32>| [p.x, p.y, p.z];
        Ok(match self.input {
            HacInput::Gt => {
                return Err(PolicyError::BadAction {
                    problem: "the gt input is observed from the simulator's state".into(),
                }
                .at(NAME));
            }
            HacInput::Estimated => {
                let cell = self.corrnet.as_ref().ok_or_else(|| {
                    PolicyError::BadAction { problem: "no CorrNet loaded for `estimated`".into() }
                        .at(NAME)
                })?;
                let mut net = cell.0.lock().map_err(|_| {
                    PolicyError::BadAction { problem: "CorrNet's lock was poisoned".into() }
                        .at(NAME)
                })?;
                let goal_points = goal_cloud(goal, net.goal_points(), seed)?;
                let flow: Vec<[f32; 3]> =
                    net.flow(&points, &goal_points)?.iter().map(|f| [f.x, f.y, f.z]).collect();
                HacObservation {
                    features: with_extra(&points, &flow),
                    positions: points,
                    pickable: n,
                    channels: 6,
                }
            }
            HacInput::GoalPoints => {
                let goal_points = goal_cloud(goal, self.points, seed)?;
                let mut features: Vec<f32> =
                    points.iter().flat_map(|p| [p.x, p.y, p.z, 0.0]).collect();
                features.extend(goal_points.iter().flat_map(|p| [p.x, p.y, p.z, 1.0]));
                let mut positions = points;
                positions.extend(goal_points);
                HacObservation { features, positions, pickable: n, channels: 4 }
            }
            HacInput::None => HacObservation {
                features: points.iter().flat_map(xyz).collect(),
                positions: points,
                pickable: n,
                channels: 3,
            },
        })
    }
}

/// Each point's coordinates followed by its three extra channels, flattened.
fn with_extra(points: &[Point3<f32>], extra: &[[f32; 3]]) -> Vec<f32> {
    points.iter().zip(extra).flat_map(|(p, e)| [p.x, p.y, p.z].into_iter().chain(*e)).collect()
}

/// The batch tensors of `observations` (all of one size): features `[B, N, C]`, positions
/// `[B, N, 3]` and the backbone's index built with `seed`.
pub fn batch_inputs(
    config: &HacMapConfig,
    observations: &[&HacObservation],
    seed: u64,
    device: &Device,
) -> Result<(Tensor<3>, Tensor<3>, PointNet2Index), TaskError> {
    let first = observations.first().ok_or(TaskError::Empty { what: "HAC-Cloth batch" })?;
    let (n, c) = (first.len(), first.channels);
    if c != config.backbone.in_channels {
        return Err(PolicyError::BadAction {
            problem: format!(
                "the observation has {c} channels per point but the networks take {}; the \
                 policy was trained for another goal input",
                config.backbone.in_channels
            ),
        }
        .at(NAME));
    }
    if observations.iter().any(|o| o.len() != n || o.channels != c || o.features.len() != n * c) {
        return Err(TaskError::ParticleCountMismatch {
            what: "HAC-Cloth batch observation",
            expected: n,
            got: observations.iter().map(|o| o.len()).find(|&l| l != n).unwrap_or(n),
        });
    }
    let b = observations.len();
    let features: Vec<f32> = observations.iter().flat_map(|o| o.features.iter().copied()).collect();
    let positions: Vec<f32> = observations
        .iter()
        .flat_map(|o| o.positions.iter().flat_map(|p| [p.x, p.y, p.z]))
        .collect();
    let clouds: Vec<Vec<Point3<f32>>> = observations.iter().map(|o| o.positions.clone()).collect();
    let index =
        config.backbone.index(&clouds, seed, device).map_err(net_err("PointNet++ index"))?;
    Ok((
        Tensor::<3>::from_data(TensorData::new(features, [b, n, c]), device),
        Tensor::<3>::from_data(TensorData::new(positions, [b, n, 3]), device),
        index,
    ))
}

/// The greedy hybrid action of one observation: per point the actor's motion and `Q1` of it;
/// the chosen point is the pickable one of the highest `Q1`.
#[derive(Debug, Clone, PartialEq)]
pub struct GreedyAction {
    /// The chosen point (an index into the observation).
    pub point: usize,
    /// Its motion, in [−1, 1]³.
    pub motion: [f32; 3],
    /// `Q1` of every pickable point with its own motion.
    pub q: Vec<f32>,
    /// Every pickable point's motion.
    pub motions: Vec<[f32; 3]>,
}

/// The actor and the critic of one HAC-Cloth policy.
#[derive(Clone)]
pub struct HacNets {
    /// The actor map.
    pub actor: ActorMap,
    /// The twin critic map.
    pub critic: CriticMap,
    /// Their configuration.
    pub config: HacMapConfig,
}

impl HacNets {
    /// Per-point motions and `Q1` values of `obs` ([`GreedyAction`]).
    pub fn greedy(&self, obs: &HacObservation, device: &Device) -> Result<GreedyAction, TaskError> {
        let (features, positions, index) = batch_inputs(&self.config, &[obs], 0, device)?;
        let actions = self
            .actor
            .forward(features.clone(), positions.clone(), &index)
            .map_err(net_err("ActorMap"))?;
        let (q1, _) = self
            .critic
            .forward(features, positions, actions.clone(), &index)
            .map_err(net_err("CriticMap"))?;
        let read = |t: Tensor<2>| -> Result<Vec<f32>, TaskError> {
            t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|e| {
                PolicyError::Output { net: "CriticMap", problem: format!("{e:?}") }.at(NAME)
            })
        };
        let n = obs.len();
        let q = read(q1)?;
        let a = read(actions.reshape([1, n * 3]))?;
        let motions: Vec<[f32; 3]> =
            a.chunks_exact(3).take(obs.pickable).map(|c| [c[0], c[1], c[2]]).collect();
        let q: Vec<f32> = q.into_iter().take(obs.pickable).collect();
        let point = q
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .ok_or_else(|| {
                PolicyError::BadAction { problem: "the critic's values are all NaN".into() }
                    .at(NAME)
            })?;
        Ok(GreedyAction { point, motion: motions[point], q, motions })
    }
}

/// Where a policy's actor and critic files lie: `DIR/hac_{task}_{input}_actor.safetensors` and
/// `…_critic.safetensors`.
pub fn hac_paths(dir: &Path, task: HacTask, input: HacInput) -> [PathBuf; 2] {
    let stem = format!("hac_{}_{}", task.name(), input.name().replace('-', "_"));
    [dir.join(format!("{stem}_actor.safetensors")), dir.join(format!("{stem}_critic.safetensors"))]
}

/// Loads an actor and a critic and checks that they are one policy's, for `input`.
pub fn load_hac_nets(
    [actor_path, critic_path]: &[PathBuf; 2],
    input: HacInput,
    device: &Device,
) -> Result<HacNets, TaskError> {
    let fix = "train it with `clothcorr train hac --task TASK --input INPUT --out DIR` and pass \
               weights=DIR (or put it in models/)";
    for path in [actor_path, critic_path] {
        if !path.is_file() {
            return Err(PolicyError::Missing {
                what: "HAC-Cloth weights",
                path: path.clone(),
                fix,
            }
            .at(NAME));
        }
    }
    fn weights(path: &Path, fix: &'static str) -> impl Fn(clothcorr_nets::NetsError) -> TaskError {
        let path = path.to_owned();
        move |source| {
            PolicyError::Weights { what: "HAC-Cloth", path: path.clone(), source, fix }.at(NAME)
        }
    }
    let (actor, config) =
        load_model::<ActorMap>(actor_path, device).map_err(weights(actor_path, fix))?;
    let (critic, critic_config) =
        load_model::<CriticMap>(critic_path, device).map_err(weights(critic_path, fix))?;
    if critic_config != config {
        return Err(PolicyError::BadAction {
            problem: format!(
                "{} and {} were not trained together (their configurations differ)",
                actor_path.display(),
                critic_path.display()
            ),
        }
        .at(NAME));
    }
    if config.backbone.in_channels != input.channels() {
        return Err(PolicyError::BadAction {
            problem: format!(
                "{} takes {} channels per point, which is not the `{}` input's {}; load the \
                 policy trained for `{}` or set input= to the one it was trained for",
                actor_path.display(),
                config.backbone.in_channels,
                input.name(),
                input.channels(),
                input.name()
            ),
        }
        .at(NAME));
    }
    Ok(HacNets { actor, critic, config })
}

const NAME: &str = "hac";

fn net_err(net: &'static str) -> impl Fn(clothcorr_nets::NetsError) -> TaskError {
    move |source| PolicyError::Net { net, source }.at(NAME)
}

/// HAC-Cloth as a [`Policy`]: the greedy hybrid action on each observation.
pub struct HacPolicy {
    label: String,
    nets: HacNets,
    observer: HacObserver,
    map: Option<ActionMap>,
    device: Device,
}

impl HacPolicy {
    /// A policy from loaded networks and an observer of the same input.
    pub fn new(label: String, nets: HacNets, observer: HacObserver) -> Self {
        Self { label, nets, observer, map: None, device: Device::default() }
    }
}

impl Policy for HacPolicy {
    fn name(&self) -> &str {
        &self.label
    }

    fn reset(&mut self, _seed: u64) {}

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let p = &obs.privileged;
        let hac = self.observer.observe(obs.camera, p.mesh, p.state, p.goal, 0)?;
        let greedy = self.nets.greedy(&hac, &self.device)?;
        // A robot knows its towel's size; the reach is the towel's diagonal.
        let map =
            *self.map.get_or_insert_with(|| ActionMap::for_towel(crate::ffan::towel_side(p.mesh)));
        Ok(Decision::Act(map.pick_place(hac.positions[greedy.point], greedy.motion, obs.params)?))
    }

    fn privileges(&self) -> Vec<Privilege> {
        self.observer.input().privileges()
    }

    fn act_on_clouds(&mut self, obs: &CloudObservation<'_>) -> Result<Decision, TaskError> {
        let hac = self.observer.observe_clouds(obs.observed, obs.goal, 0)?;
        let greedy = self.nets.greedy(&hac, &self.device)?;
        let map = ActionMap::for_towel(obs.towel_side_m);
        Ok(Decision::Act(map.pick_place(hac.positions[greedy.point], greedy.motion, obs.params)?))
    }
}

/// The models folder's path for `name` (relative to it, or absolute; empty: the folder itself).
fn in_models(name: &str) -> PathBuf {
    let dir = crate::ffan::net::models_dir();
    if name.is_empty() { dir } else { dir.join(name) }
}

/// The policy `config` describes, called `label`.
pub fn make_hac(config: &crate::config::HacConfig, label: &str) -> Result<HacPolicy, TaskError> {
    let device = Device::default();
    let paths = hac_paths(&in_models(&config.weights), config.task, config.input);
    let nets = load_hac_nets(&paths, config.input, &device)?;
    let corrnet = in_models(&config.corrnet_weights);
    let observer = HacObserver::new(
        config.input,
        OBSERVED_POINTS,
        (config.input == HacInput::Estimated).then_some(corrnet.as_path()),
    )?;
    Ok(HacPolicy::new(label.to_owned(), nets, observer))
}
