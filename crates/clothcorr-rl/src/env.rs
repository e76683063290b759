//! The cloth environment: a simulated towel, a goal, a depth camera, one pick-and-place per
//! step; and [`VecEnv`], several of them stepped in parallel on rayon.
//!
//! Every episode is a pure function of its seed: [`ClothEnv::reset`] draws the start and the
//! goal from `(seed)` alone, and the simulator is deterministic, so the same seeds and actions
//! give the same bits whatever the thread count.
//!
//! The reward is the decrease of the task's mean particle distance to the goal over the action,
//! in cm (`fold`: the particle distance; `smooth`: its minimum over the towel's symmetries, as
//! the smoothing suites are judged). **Privileged**: it reads the simulator's full state, as
//! every simulated reward does; the policy's input does not.

use clothcorr_policies::hac::{HacObservation, HacObserver, HacTask};
use clothcorr_sim::{ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams, scene};
use clothcorr_tasks::metrics::{particle_distance_mm, particle_distance_sym_mm};
use clothcorr_tasks::{FoldGenerator, goals};
use clothcorr_vision::PinholeCamera;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::RlError;

/// What an environment's episodes are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// `fold` (flat start → a folded goal) or `smooth` (crumpled, folded or flipped start →
    /// the flat towel at the centre).
    pub task: HacTask,
    /// Actions per episode.
    pub horizon: usize,
    /// The fold generator of the folding goals (and of the folded smoothing starts).
    pub generator: FoldGenerator,
    /// Most folds in a folding goal (1: single-step goals; 2: up to two folds).
    pub max_goal_folds: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self { task: HacTask::Fold, horizon: 2, generator: FoldGenerator::Wide, max_goal_folds: 1 }
    }
}

/// One environment.
pub struct ClothEnv {
    config: EnvConfig,
    towel: TowelParams,
    params: SimParams,
    mesh: ClothMesh,
    camera: PinholeCamera,
    sim: Option<ClothSim>,
    start: ClothState,
    goal: ClothState,
    state: ClothState,
    step: usize,
    distance_mm: f32,
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The reward (cm of distance removed).
    pub reward: f32,
    /// The distance to the goal after the step, mm.
    pub distance_mm: f32,
    /// Whether the episode reached its horizon.
    pub truncated: bool,
}

impl ClothEnv {
    /// An environment on the default towel and simulator (the suites').
    pub fn new(config: EnvConfig) -> Result<Self, RlError> {
        let towel = TowelParams::default();
        let params = SimParams::default();
        let mesh = towel.mesh().map_err(|e| RlError::Task(e.into()))?;
        let flat = scene::flat(&mesh, &params);
        if config.horizon == 0 || config.max_goal_folds == 0 {
            return Err(RlError::Config(
                "an episode needs horizon ≥ 1 and max_goal_folds ≥ 1".into(),
            ));
        }
        Ok(Self {
            config,
            towel,
            params,
            mesh,
            camera: PinholeCamera::fabricflownet(),
            sim: None,
            start: flat.clone(),
            goal: flat.clone(),
            state: flat,
            step: 0,
            distance_mm: 0.0,
        })
    }

    /// Starts the episode of `seed`: draws its start and goal.
    pub fn reset(&mut self, seed: u64) -> Result<(), RlError> {
        let mut rng = goals::rng(seed, 0x4841_4331);
        let flat = scene::flat(&self.mesh, &self.params);
        let (start, goal) = match self.config.task {
            HacTask::Fold => {
                let folds = rng.random_range(1..=self.config.max_goal_folds);
                (flat.clone(), self.folded(&flat, folds, &mut rng)?)
            }
            HacTask::Smooth => {
                let start = match rng.random_range(0..3u32) {
                    0 => scene::crumple(&self.towel, &self.params, rng.random())
                        .map_err(|e| RlError::Task(e.into()))?,
                    1 => goals::flipped_start(&self.towel, &self.params, &mut rng)?,
                    _ => {
                        let folds = rng.random_range(1..=2);
                        self.folded(&flat, folds, &mut rng)?
                    }
                };
                (start, flat)
            }
        };
        let sim = ClothSim::new(self.mesh.clone(), self.towel.mass, self.params.clone(), &start)
            .map_err(|e| RlError::Task(e.into()))?;
        self.sim = Some(sim);
        self.state = start.clone();
        self.start = start;
        self.goal = goal;
        self.step = 0;
        self.distance_mm = self.distance(&self.state)?;
        Ok(())
    }

    /// `folds` fold actions of the generator from `from`, each kept only when it moves the
    /// towel by a mean of at least 10 mm (up to 8 tries, as the suites' goals).
    fn folded(
        &self,
        from: &ClothState,
        folds: usize,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<ClothState, RlError> {
        let mut state = from.clone();
        for _ in 0..folds {
            let mut next = None;
            for _ in 0..8 {
                let (action, _) =
                    self.config.generator.action(&self.mesh, &state, &self.params, rng);
                let after = goals::apply_actions(&self.towel, &self.params, &state, &[action])?;
                let moved = particle_distance_mm(&self.mesh, &after, &state)?;
                next = Some(after);
                if moved >= 10.0 {
                    break;
                }
            }
            state = next.unwrap_or(state);
        }
        Ok(state)
    }

    fn distance(&self, state: &ClothState) -> Result<f32, RlError> {
        Ok(match self.config.task {
            HacTask::Fold => particle_distance_mm(&self.mesh, state, &self.goal)?,
            HacTask::Smooth => particle_distance_sym_mm(&self.mesh, state, &self.goal)?,
        })
    }

    /// Observes the current state for `observer`.
    pub fn observe(&self, observer: &HacObserver, seed: u64) -> Result<HacObservation, RlError> {
        Ok(observer.observe(&self.camera, &self.mesh, &self.state, &self.goal, seed)?)
    }

    /// Takes `action`.
    pub fn step(&mut self, action: &PickPlace) -> Result<StepOutcome, RlError> {
        let sim = self
            .sim
            .as_mut()
            .ok_or_else(|| RlError::Config("step before reset: call reset(seed) first".into()))?;
        sim.pick_place(action).map_err(|e| RlError::Task(e.into()))?;
        self.state = sim.state();
        self.step += 1;
        let before = self.distance_mm;
        self.distance_mm = self.distance(&self.state)?;
        Ok(StepOutcome {
            reward: (before - self.distance_mm) / 10.0,
            distance_mm: self.distance_mm,
            truncated: self.step >= self.config.horizon,
        })
    }

    /// The distance to the goal now, mm.
    pub fn distance_mm(&self) -> f32 {
        self.distance_mm
    }

    /// The simulator's settings (workspace bounds).
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The towel.
    pub fn towel(&self) -> &TowelParams {
        &self.towel
    }

    /// The mesh (**privileged**; for demonstrations and metrics).
    pub fn mesh(&self) -> &ClothMesh {
        &self.mesh
    }

    /// The current full state (**privileged**).
    pub fn state(&self) -> &ClothState {
        &self.state
    }

    /// The episode's start state.
    pub fn start(&self) -> &ClothState {
        &self.start
    }

    /// The goal's full state (**privileged**).
    pub fn goal(&self) -> &ClothState {
        &self.goal
    }

    /// The camera.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }
}

/// Several environments stepped together, in parallel on rayon.
pub struct VecEnv {
    /// The environments.
    pub envs: Vec<ClothEnv>,
}

impl VecEnv {
    /// `count` environments of `config`.
    pub fn new(config: &EnvConfig, count: usize) -> Result<Self, RlError> {
        if count == 0 {
            return Err(RlError::Config("a vectorised environment needs at least one env".into()));
        }
        Ok(Self {
            envs: (0..count).map(|_| ClothEnv::new(config.clone())).collect::<Result<_, _>>()?,
        })
    }

    /// Resets environment `k` with `seeds[k]`, in parallel.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), RlError> {
        self.envs.par_iter_mut().zip(seeds).try_for_each(|(env, &seed)| env.reset(seed))
    }

    /// Observes every environment, in parallel.
    pub fn observe(
        &self,
        observer: &HacObserver,
        seed: u64,
    ) -> Result<Vec<HacObservation>, RlError> {
        self.envs.par_iter().map(|env| env.observe(observer, seed)).collect()
    }

    /// Takes `actions[k]` in environment `k`, in parallel.
    pub fn step(&mut self, actions: &[PickPlace]) -> Result<Vec<StepOutcome>, RlError> {
        if actions.len() != self.envs.len() {
            return Err(RlError::Config(format!(
                "{} actions for {} environments",
                actions.len(),
                self.envs.len()
            )));
        }
        self.envs.par_iter_mut().zip(actions).map(|(env, a)| env.step(a)).collect()
    }
}
