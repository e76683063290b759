//! The [`Policy`] trait (observation → pick-and-place), episodes with a horizon, and the
//! evaluation of a policy on a whole suite (cases in parallel with rayon).

use std::cell::OnceCell;
use std::time::Instant;

use clothcorr_sim::{ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams};
use clothcorr_vision::{ObserveOptions, PinholeCamera};
use rayon::prelude::*;
use serde::Serialize;

use crate::TaskError;
use crate::metrics::{EpisodeMetrics, JudgedOn, SUCCESS_THRESHOLDS_MM, Stats};
use crate::suite::{Case, Suite};

/// Everything a policy may look at before one action. The full states are privileged
/// (simulator) information; a policy that claims to work from a camera uses only [`view`] and
/// [`goal_view`] (computed on first use).
///
/// [`view`]: Observation::view
/// [`goal_view`]: Observation::goal_view
pub struct Observation<'a> {
    pub mesh: &'a ClothMesh,
    pub towel: &'a TowelParams,
    pub params: &'a SimParams,
    pub camera: &'a PinholeCamera,
    /// The current full cloth state (privileged).
    pub state: &'a ClothState,
    /// The goal's full state (privileged; FFAN and the oracles use its particles).
    pub goal: &'a ClothState,
    /// Actions taken so far in this episode.
    pub history: &'a [PickPlace],
    /// The actions that made the goal from the start (privileged; `oracle-replay` only; empty
    /// for smoothing cases).
    pub goal_actions: &'a [PickPlace],
    /// This is action number `step` (0-based) of at most `horizon`.
    pub step: usize,
    pub horizon: usize,
    view: OnceCell<clothcorr_vision::Observation>,
    goal_view: OnceCell<clothcorr_vision::Observation>,
}

impl<'a> Observation<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        mesh: &'a ClothMesh,
        towel: &'a TowelParams,
        params: &'a SimParams,
        camera: &'a PinholeCamera,
        state: &'a ClothState,
        goal: &'a ClothState,
        history: &'a [PickPlace],
        goal_actions: &'a [PickPlace],
        step: usize,
        horizon: usize,
    ) -> Self {
        Self {
            mesh,
            towel,
            params,
            camera,
            state,
            goal,
            history,
            goal_actions,
            step,
            horizon,
            view: OnceCell::new(),
            goal_view: OnceCell::new(),
        }
    }

    fn observe(&self, state: &ClothState) -> Result<clothcorr_vision::Observation, TaskError> {
        Ok(clothcorr_vision::observe(self.camera, self.mesh, state, &ObserveOptions::default())?)
    }

    /// The camera's view of the current state: depth image, visibility mask over particles and
    /// the visible point cloud (back-projected depth pixels).
    pub fn view(&self) -> Result<&clothcorr_vision::Observation, TaskError> {
        if let Some(v) = self.view.get() {
            return Ok(v);
        }
        let v = self.observe(self.state)?;
        Ok(self.view.get_or_init(|| v))
    }

    /// The camera's view of the goal.
    pub fn goal_view(&self) -> Result<&clothcorr_vision::Observation, TaskError> {
        if let Some(v) = self.goal_view.get() {
            return Ok(v);
        }
        let v = self.observe(self.goal)?;
        Ok(self.goal_view.get_or_init(|| v))
    }
}

/// What a policy decides.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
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
}

/// How to run episodes.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Most actions per episode (`None`: the suite's default).
    pub horizon: Option<usize>,
    /// Base seed; case k's policy is reset with a seed derived from (seed, k).
    pub seed: u64,
    pub camera: PinholeCamera,
    /// Keep the state after every action (for pictures and GIFs).
    pub keep_states: bool,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self { horizon: None, seed: 0, camera: PinholeCamera::fabricflownet(), keep_states: false }
    }
}

/// One finished episode.
#[derive(Debug, Clone)]
pub struct Episode {
    pub metrics: EpisodeMetrics,
    pub actions: Vec<PickPlace>,
    /// Time spent in the policy, ms.
    pub policy_ms: f64,
    /// Time spent simulating, ms.
    pub sim_ms: f64,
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
            &suite.mesh,
            &suite.towel,
            &suite.params,
            &options.camera,
            &state,
            &case.goal,
            &actions,
            &case.goal_actions,
            step,
            horizon,
        );
        let t = Instant::now();
        let decision = policy.act(&obs)?;
        policy_ms += t.elapsed().as_secs_f64() * 1e3;
        let Decision::Act(action) = decision else { break };
        let t = Instant::now();
        sim.pick_place(&action).map_err(|e| TaskError::Policy {
            policy: policy.name().to_owned(),
            problem: format!("its action {} on case {} was rejected: {e}", step, case.id),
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
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub id: String,
    pub particle_distance_mm: f32,
    pub particle_distance_sym_mm: f32,
    pub particle_distance_aligned_mm: f32,
    /// The aligned distance up to the towel's symmetry (`metrics::particle_distance_aligned_sym_mm`).
    pub particle_distance_aligned_sym_mm: f32,
    pub ni: f32,
    pub coverage: f32,
    /// Number of actions taken.
    pub actions: usize,
    pub policy_ms: f64,
    pub sim_ms: f64,
    pub covered_area_m2: f32,
    pub goal_rotation_deg: f32,
    /// The actions themselves.
    pub action_list: Vec<PickPlace>,
}

/// Success rates on the suite's judged distance.
#[derive(Debug, Clone, Serialize)]
pub struct SuccessRates {
    pub judged_on: JudgedOn,
    pub at_5mm: f64,
    pub at_10mm: f64,
    pub at_20mm: f64,
}

/// Mean, std and median of each metric over the cases.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub particle_distance_mm: Stats,
    pub particle_distance_sym_mm: Stats,
    pub particle_distance_aligned_mm: Stats,
    pub particle_distance_aligned_sym_mm: Stats,
    pub ni: Stats,
    pub coverage: Stats,
    pub actions: Stats,
    pub policy_ms: Stats,
    pub sim_ms: Stats,
    pub success: SuccessRates,
}

/// A policy's results on a suite (what `clothcorr eval --json` writes).
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    pub suite: String,
    pub policy: String,
    pub horizon: usize,
    pub cases: Vec<CaseResult>,
    pub summary: Summary,
    /// Wall-clock time of the whole evaluation, s.
    pub wall_s: f64,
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
    let name = make_policy()?.name().to_owned();
    let episodes = suite.cases[..n]
        .par_iter()
        .enumerate()
        .map(|(k, case)| {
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
        })
        .collect();
    let summary = Summary::of(&results, suite.spec.judged_on);
    Ok(Evaluation {
        suite: suite.spec.name.to_owned(),
        policy: name,
        horizon,
        cases: results,
        summary,
        wall_s: t.elapsed().as_secs_f64(),
        episodes,
    })
}
