//! The [`Policy`] trait (observation → pick-and-place), episodes with a horizon, and the
//! evaluation of a policy on a whole suite (cases in parallel with rayon).

use std::cell::OnceCell;
use std::time::Instant;

use clothcorr_sim::{ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams};
use clothcorr_vision::{CameraView, ObserveOptions, PinholeCamera};
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::TaskError;
use crate::metrics::{EpisodeMetrics, JudgedOn, SUCCESS_THRESHOLDS_MM, Stats};
use crate::suite::{Case, Suite};

/// Information a real robot with a depth camera does not have, which a policy may be given in
/// simulation. Every results table says which rows use which.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Privilege {
    /// The simulator's full particle state (every particle's position, hidden ones too, and
    /// particle ids that match between the observation and the goal).
    FullState,
    /// The simulator's mesh graph (which particles are neighbours in the cloth).
    MeshGraph,
    /// The ground-truth flow `goal − current` per particle.
    GroundTruthFlow,
    /// Simulated lookahead: candidate actions tried in the true dynamics.
    SimulatorLookahead,
    /// The actions that made the goal.
    GoalActions,
    /// The goal's complete cloud: every particle's position, hidden ones too, as an unordered
    /// cloud without particle ids (the thesis gives its goal so). A camera sees only the goal's
    /// top surface.
    CompleteGoal,
}

impl Privilege {
    /// What it is, in words.
    pub fn describe(self) -> &'static str {
        match self {
            Privilege::FullState => "the simulator's full particle state",
            Privilege::MeshGraph => "the simulator's mesh graph",
            Privilege::GroundTruthFlow => "ground-truth flow",
            Privilege::SimulatorLookahead => "simulated lookahead",
            Privilege::GoalActions => "the goal's actions",
            Privilege::CompleteGoal => "the goal's complete cloud (no particle ids)",
        }
    }
}

/// Everything a policy may look at before one action. What a robot's depth camera gives is the
/// [`view`] of the current state and the [`goal_view`] (computed on first use); what only a
/// simulator knows is behind [`Observation::privileged`], and a policy that reads it says so in
/// [`Policy::privileges`].
///
/// [`view`]: Observation::view
/// [`goal_view`]: Observation::goal_view
pub struct Observation<'a> {
    /// The depth camera (its intrinsics and pose are known to a robot).
    pub camera: &'a PinholeCamera,
    /// The simulator's settings; a policy may read the workspace bounds (a robot knows its
    /// reach), the rest only as privileged information (e.g. for simulated lookahead).
    pub params: &'a SimParams,
    /// Actions taken so far in this episode.
    pub history: &'a [PickPlace],
    /// This is action number `step` (0-based) of at most `horizon`.
    pub step: usize,
    /// Most actions in this episode.
    pub horizon: usize,
    /// What only a simulator knows.
    pub privileged: PrivilegedState<'a>,
    view: OnceCell<CameraView>,
    goal_view: OnceCell<CameraView>,
}

/// The simulator's side of an [`Observation`]: privileged information.
pub struct PrivilegedState<'a> {
    /// The cloth's mesh ([`Privilege::MeshGraph`]).
    pub mesh: &'a ClothMesh,
    /// The towel's size and mass.
    pub towel: &'a TowelParams,
    /// The current full cloth state ([`Privilege::FullState`]).
    pub state: &'a ClothState,
    /// The goal's full state ([`Privilege::FullState`]): the case's subgoal for this action
    /// where it has one, else its final goal.
    pub goal: &'a ClothState,
    /// The actions that made the goal from the start ([`Privilege::GoalActions`]; empty for
    /// smoothing cases).
    pub goal_actions: &'a [PickPlace],
}

impl<'a> Observation<'a> {
    /// What a policy sees before action `step` of at most `horizon`, `history` taken so far:
    /// the episode runner's, and any other loop's that steps a simulator itself (the Python
    /// environment's).
    pub fn new(
        camera: &'a PinholeCamera,
        params: &'a SimParams,
        history: &'a [PickPlace],
        step: usize,
        horizon: usize,
        privileged: PrivilegedState<'a>,
    ) -> Self {
        Self {
            camera,
            params,
            history,
            step,
            horizon,
            privileged,
            view: OnceCell::new(),
            goal_view: OnceCell::new(),
        }
    }

    fn observe(&self, state: &ClothState) -> Result<CameraView, TaskError> {
        Ok(clothcorr_vision::observe(
            self.camera,
            self.privileged.mesh,
            state,
            &ObserveOptions::default(),
        )?)
    }

    /// The camera's view of the current state: depth image, visibility mask over particles and
    /// the visible point cloud (back-projected depth pixels).
    pub fn view(&self) -> Result<&CameraView, TaskError> {
        if let Some(v) = self.view.get() {
            return Ok(v);
        }
        let v = self.observe(self.privileged.state)?;
        Ok(self.view.get_or_init(|| v))
    }

    /// The camera's view of the goal.
    pub fn goal_view(&self) -> Result<&CameraView, TaskError> {
        if let Some(v) = self.goal_view.get() {
            return Ok(v);
        }
        let v = self.observe(self.privileged.goal)?;
        Ok(self.goal_view.get_or_init(|| v))
    }
}

/// What a robot's depth camera gives, with no simulator behind it: the cloth's clouds in the
/// table frame (z up, the table at z = 0, metres), e.g. from `clothcorr plan`.
#[derive(Debug, Clone, Copy)]
pub struct CloudObservation<'a> {
    /// The cloth as the camera sees it now: its back-projected depth pixels.
    pub observed: &'a [Point3<f32>],
    /// The goal's cloud: its complete cloud where one is known (the thesis' goal input), else
    /// what a camera saw of it.
    pub goal: &'a [Point3<f32>],
    /// The workspace bounds (a robot knows its reach); actions stay inside them.
    pub params: &'a SimParams,
    /// The towel's side, m (a robot knows its towel).
    pub towel_side_m: f32,
}

/// What a policy decides.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Take this pick-and-place action.
    Act(PickPlace),
    /// The policy considers the goal reached; the episode ends.
    Done,
}

/// A goal-conditioned policy. `eval` builds one per case (from a factory) and runs cases in
/// parallel, hence `Send`; [`reset`](Policy::reset) starts each episode with its own seed, so a
/// seeded policy gives the same actions every run.
pub trait Policy: Send {
    /// The name `clothcorr eval --policy` knows it by.
    fn name(&self) -> &str;
    /// Starts an episode.
    fn reset(&mut self, seed: u64);
    /// The next action for `obs`.
    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError>;
    /// The privileged information it reads (empty: only what a depth camera gives).
    fn privileges(&self) -> Vec<Privilege>;
    /// The next action from clouds alone ([`CloudObservation`]), for a policy that needs no
    /// simulator state; the default refuses with [`TaskError::NeedsSimulator`].
    fn act_on_clouds(&mut self, obs: &CloudObservation<'_>) -> Result<Decision, TaskError> {
        let _ = obs;
        let needs: Vec<&str> = self.privileges().iter().map(|p| p.describe()).collect();
        Err(TaskError::NeedsSimulator {
            policy: self.name().to_owned(),
            needs: if needs.is_empty() {
                "the simulator's observation".to_owned()
            } else {
                needs.join(", ")
            },
        })
    }
}

/// How to run episodes.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Most actions per episode (`None`: the suite's default).
    pub horizon: Option<usize>,
    /// Base seed; case k's policy is reset with a seed derived from (seed, k).
    pub seed: u64,
    /// The depth camera the policies observe through (default: FabricFlowNet's).
    pub camera: PinholeCamera,
    /// Keep the state after every action (for pictures and GIFs).
    pub keep_states: bool,
    /// A stop request [`evaluate`] checks before each case: once set, the cases not yet begun
    /// are skipped and it returns [`TaskError::Cancelled`] (default: never).
    pub cancel: clothcorr_io::Cancel,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self {
            horizon: None,
            seed: 0,
            camera: PinholeCamera::fabricflownet(),
            keep_states: false,
            cancel: clothcorr_io::Cancel::never(),
        }
    }
}

/// One finished episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The end state measured against the goal.
    pub metrics: EpisodeMetrics,
    /// The actions taken, in order.
    pub actions: Vec<PickPlace>,
    /// Time spent in the policy, ms.
    pub policy_ms: f64,
    /// Time spent simulating, ms.
    pub sim_ms: f64,
    /// The state after the last action.
    pub achieved: ClothState,
    /// The start and the state after each action, if [`EpisodeOptions::keep_states`].
    pub states: Vec<ClothState>,
}

/// Runs `policy` on `case` of `suite` for at most `horizon` actions.
pub fn run_episode(
    suite: &Suite,
    case: &Case,
    policy: &mut dyn Policy,
    horizon: usize,
    seed: u64,
    options: &EpisodeOptions,
) -> Result<Episode, TaskError> {
    // Built exactly as the goal generators build theirs, so a replay is bit-identical.
    let mut sim =
        ClothSim::new(suite.mesh.clone(), suite.towel.mass, suite.params.clone(), &case.start)?;
    policy.reset(seed);
    let (mut policy_ms, mut sim_ms) = (0.0, 0.0);
    let mut actions = Vec::new();
    let mut state = case.start.clone();
    let mut states = if options.keep_states { vec![state.clone()] } else { Vec::new() };
    for step in 0..horizon {
        let obs = Observation::new(
            &options.camera,
            &suite.params,
            &actions,
            step,
            horizon,
            PrivilegedState {
                mesh: &suite.mesh,
                towel: &suite.towel,
                state: &state,
                goal: case.goal_at(step),
                goal_actions: &case.goal_actions,
            },
        );
        let t = Instant::now();
        let decision = policy.act(&obs)?;
        policy_ms += t.elapsed().as_secs_f64() * 1e3;
        let Decision::Act(action) = decision else { break };
        let t = Instant::now();
        sim.pick_place(&action).map_err(|source| TaskError::ActionRejected {
            policy: policy.name().to_owned(),
            step,
            case: case.id.clone(),
            source,
        })?;
        state = sim.state();
        sim_ms += t.elapsed().as_secs_f64() * 1e3;
        if options.keep_states {
            states.push(state.clone());
        }
        actions.push(action);
    }
    let metrics = EpisodeMetrics::measure(&suite.mesh, &case.start, &state, &case.goal)?;
    Ok(Episode { metrics, actions, policy_ms, sim_ms, achieved: state, states })
}

/// One case's row of an evaluation (the JSON contract of `clothcorr eval --json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CaseResult {
    /// The case's id.
    pub id: String,
    /// Mean particle distance to the goal, mm (`metrics::particle_distance_mm`).
    pub particle_distance_mm: f32,
    /// Its minimum over the towel's symmetries, mm (`metrics::particle_distance_sym_mm`).
    pub particle_distance_sym_mm: f32,
    /// The distance after the best rigid motion in the table plane, mm
    /// (`metrics::particle_distance_aligned_mm`).
    pub particle_distance_aligned_mm: f32,
    /// The aligned distance up to the towel's symmetry (`metrics::particle_distance_aligned_sym_mm`).
    pub particle_distance_aligned_sym_mm: f32,
    /// Normalized improvement of the covered area, ≤ 1.
    pub ni: f32,
    /// Normalized coverage, ≤ 1.
    pub coverage: f32,
    /// Number of actions taken.
    pub actions: usize,
    /// Time spent in the policy, ms.
    pub policy_ms: f64,
    /// Time spent simulating, ms.
    pub sim_ms: f64,
    /// SoftGym's covered area of the achieved state, m².
    pub covered_area_m2: f32,
    /// How far the case's goal was turned about z, degrees (0: not turned).
    pub goal_rotation_deg: f32,
    /// The actions themselves.
    pub action_list: Vec<PickPlace>,
    /// Subgoals the policy was shown on the way (a goals folder's; 0 for the named suites).
    #[serde(default)]
    pub subgoals: usize,
}

/// Success rates on the suite's judged distance.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuccessRates {
    /// The distance success is judged on.
    pub judged_on: JudgedOn,
    /// Share of cases (0 to 1) within 5 mm.
    pub at_5mm: f64,
    /// Share of cases (0 to 1) within 10 mm.
    pub at_10mm: f64,
    /// Share of cases (0 to 1) within 20 mm.
    pub at_20mm: f64,
}

/// Mean, std and median of each metric over the cases.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// Of [`CaseResult::particle_distance_mm`], mm.
    pub particle_distance_mm: Stats,
    /// Of [`CaseResult::particle_distance_sym_mm`], mm.
    pub particle_distance_sym_mm: Stats,
    /// Of [`CaseResult::particle_distance_aligned_mm`], mm.
    pub particle_distance_aligned_mm: Stats,
    /// Of [`CaseResult::particle_distance_aligned_sym_mm`], mm.
    pub particle_distance_aligned_sym_mm: Stats,
    /// Of [`CaseResult::ni`].
    pub ni: Stats,
    /// Of [`CaseResult::coverage`].
    pub coverage: Stats,
    /// Of [`CaseResult::actions`].
    pub actions: Stats,
    /// Of [`CaseResult::policy_ms`], ms.
    pub policy_ms: Stats,
    /// Of [`CaseResult::sim_ms`], ms.
    pub sim_ms: Stats,
    /// Success rates on the suite's judged distance.
    pub success: SuccessRates,
}

/// A policy's results on a suite (what `clothcorr eval --json` writes, and `clothcorr report`
/// reads back).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// The suite's name (`goals` for a folder of one's own cases).
    pub suite: String,
    /// The goals folder the cases came from (`eval --goals DIR`), where they did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goals_dir: Option<String>,
    /// The policy's compact label.
    pub policy: String,
    /// Whether the policy reads anything a depth camera does not give.
    pub privileged: bool,
    /// What privileged information it reads.
    pub privileged_info: Vec<Privilege>,
    /// The policy's whole configuration, where the caller gives it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_config: Option<serde_json::Value>,
    /// The most actions per episode it was run with.
    pub horizon: usize,
    /// One row per case, in the suite's order.
    pub cases: Vec<CaseResult>,
    /// The statistics over `cases`.
    pub summary: Summary,
    /// Wall-clock time of the whole evaluation, s.
    pub wall_s: f64,
    /// The episodes themselves, in the order of `cases` (not written to JSON).
    #[serde(skip)]
    pub episodes: Vec<Episode>,
}

impl Summary {
    /// Summarises `cases`, success judged on `judged_on`.
    pub fn of(cases: &[CaseResult], judged_on: JudgedOn) -> Self {
        let col =
            |f: &dyn Fn(&CaseResult) -> f64| Stats::of(&cases.iter().map(f).collect::<Vec<_>>());
        let judged = |c: &CaseResult| match judged_on {
            JudgedOn::ParticleDistance => c.particle_distance_mm,
            JudgedOn::Aligned => c.particle_distance_aligned_mm,
            JudgedOn::Symmetric => c.particle_distance_sym_mm,
        };
        let rate = |mm: f32| {
            cases.iter().filter(|c| judged(c) <= mm).count() as f64 / cases.len().max(1) as f64
        };
        let [a, b, c] = SUCCESS_THRESHOLDS_MM;
        Self {
            particle_distance_mm: col(&|c| c.particle_distance_mm as f64),
            particle_distance_sym_mm: col(&|c| c.particle_distance_sym_mm as f64),
            particle_distance_aligned_mm: col(&|c| c.particle_distance_aligned_mm as f64),
            particle_distance_aligned_sym_mm: col(&|c| c.particle_distance_aligned_sym_mm as f64),
            ni: col(&|c| c.ni as f64),
            coverage: col(&|c| c.coverage as f64),
            actions: col(&|c| c.actions as f64),
            policy_ms: col(&|c| c.policy_ms),
            sim_ms: col(&|c| c.sim_ms),
            success: SuccessRates {
                judged_on,
                at_5mm: rate(a),
                at_10mm: rate(b),
                at_20mm: rate(c),
            },
        }
    }
}

/// The seed policy `k` of an evaluation with base seed `seed` is reset with.
pub fn case_seed(seed: u64, k: usize) -> u64 {
    seed ^ (k as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Runs a fresh policy from `make_policy` on every case of `suite` (in parallel) and
/// summarises. `cases` limits the run to the first n cases.
pub fn evaluate(
    suite: &Suite,
    make_policy: &(dyn Fn() -> Result<Box<dyn Policy>, TaskError> + Sync),
    options: &EpisodeOptions,
    cases: Option<usize>,
) -> Result<Evaluation, TaskError> {
    let t = Instant::now();
    let horizon = options.horizon.unwrap_or(suite.spec.horizon);
    let n = cases.unwrap_or(suite.cases.len()).min(suite.cases.len());
    let (name, privileged_info) = {
        let p = make_policy()?;
        (p.name().to_owned(), p.privileges())
    };
    let episodes = suite.cases[..n]
        .par_iter()
        .enumerate()
        .map(|(k, case)| {
            options.cancel.check()?;
            let mut policy = make_policy()?;
            run_episode(suite, case, policy.as_mut(), horizon, case_seed(options.seed, k), options)
        })
        .collect::<Result<Vec<_>, TaskError>>()?;
    let results: Vec<CaseResult> = suite.cases[..n]
        .iter()
        .zip(&episodes)
        .map(|(case, e)| CaseResult {
            id: case.id.clone(),
            particle_distance_mm: e.metrics.particle_distance_mm,
            particle_distance_sym_mm: e.metrics.particle_distance_sym_mm,
            particle_distance_aligned_mm: e.metrics.particle_distance_aligned_mm,
            particle_distance_aligned_sym_mm: e.metrics.particle_distance_aligned_sym_mm,
            ni: e.metrics.ni,
            coverage: e.metrics.coverage,
            actions: e.actions.len(),
            policy_ms: e.policy_ms,
            sim_ms: e.sim_ms,
            covered_area_m2: e.metrics.covered_area_m2,
            goal_rotation_deg: case.goal_rotation_deg,
            action_list: e.actions.clone(),
            subgoals: case.subgoals.len(),
        })
        .collect();
    let summary = Summary::of(&results, suite.spec.judged_on);
    Ok(Evaluation {
        suite: suite.spec.name.to_owned(),
        goals_dir: None,
        policy: name,
        privileged: !privileged_info.is_empty(),
        privileged_info,
        policy_config: None,
        horizon,
        cases: results,
        summary,
        wall_s: t.elapsed().as_secs_f64(),
        episodes,
    })
}
