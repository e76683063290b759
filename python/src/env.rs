//! The environment core: `count` Rust [`ClothEnv`]s, each with its observer, reset and stepped
//! together (in parallel on rayon when there are several) with the GIL released.
//!
//! `clothcorr.ClothEnv` holds a core of one environment, `clothcorr.VectorEnv` one of
//! several; both hand batched numpy arrays back (`(count, …)`), which the single environment
//! unbatches. Every action is checked before any environment moves, so a bad action leaves
//! every environment as it was.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clothcorr_policies::ffan::towel_side;
use clothcorr_policies::hac::{ActionMap, HacInput, HacObserver};
use clothcorr_rl::{ClothEnv, EnvConfig, RlError, StepOutcome};
use clothcorr_sim::{Arm, PickPlace};
use clothcorr_tasks::{Decision, Observation, PrivilegedState, TaskError};
use clothcorr_vision::ObserveOptions;
use nalgebra::Point3;
use numpy::{PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use serde::Deserialize;

use crate::arrays::{array, points, read_exact};
use crate::{bad, message};

/// What `clothcorr.ClothEnv(...)` was given, as JSON from the Python side.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoreConfig {
    /// The episodes (the Rust environment's own configuration).
    #[serde(default)]
    pub env: EnvConfig,
    /// Points of the observed cloud.
    pub points: usize,
    /// The goal input: `gt` (the true flow), `estimated` (CorrNet's flow), `goal-points` (the
    /// goal's complete cloud) or `none`.
    pub goal: HacInput,
    /// Also observe the depth image.
    pub depth: bool,
    /// CorrNet's weights for `goal = "estimated"`.
    #[serde(default)]
    pub corrnet_weights: Option<PathBuf>,
}

/// The observation key of a goal input's array.
fn goal_key(input: HacInput) -> Option<&'static str> {
    match input {
        HacInput::Gt | HacInput::Estimated => Some("flow"),
        HacInput::GoalPoints => Some("goal_cloud"),
        HacInput::None => None,
    }
}

/// One observation, flat row-major arrays.
struct Obs {
    cloud: Vec<Point3<f32>>,
    goal: Option<Vec<f32>>,
    depth: Option<Vec<f32>>,
}

/// One environment with its observer and the cloud it last observed (hybrid actions pick one
/// of its points).
struct Slot {
    env: ClothEnv,
    observer: HacObserver,
    depth: bool,
    map: ActionMap,
    seed: u64,
    steps: usize,
    cloud: Vec<Point3<f32>>,
    /// The actions of this episode (what a policy's observation lists).
    history: Vec<PickPlace>,
}

/// What one environment does on a step.
enum Plan {
    Step(PickPlace),
    Reset(u64),
}

impl Slot {
    fn reset(&mut self, seed: u64) -> Result<Obs, String> {
        self.env.reset(seed).map_err(|e| message(&e))?;
        self.seed = seed;
        self.steps = 0;
        self.history.clear();
        self.observe()?
            .ok_or_else(|| format!("episode {seed} starts where the camera sees no cloth"))
    }

    /// Observes the current state; the resampling seed follows from the episode's seed and
    /// the step, so that a replayed episode observes the same bits. `None` when the camera
    /// sees no cloth (an action threw the towel out of its view).
    fn observe(&mut self) -> Result<Option<Obs>, String> {
        let seed = clothcorr_tasks::case_seed(self.seed, self.steps);
        let o = match self.env.observe(&self.observer, seed) {
            Ok(o) => o,
            Err(RlError::Task(TaskError::Empty { .. })) => {
                self.cloud.clear();
                return Ok(None);
            }
            Err(e) => return Err(message(&e)),
        };
        let n = o.pickable;
        let goal = match self.observer.input() {
            HacInput::Gt | HacInput::Estimated => {
                Some(o.features.chunks_exact(o.channels).flat_map(|c| [c[3], c[4], c[5]]).collect())
            }
            HacInput::GoalPoints => {
                Some(o.positions[n..].iter().flat_map(|p| [p.x, p.y, p.z]).collect())
            }
            HacInput::None => None,
        };
        let depth = if self.depth {
            let view = clothcorr_vision::observe(
                self.env.camera(),
                self.env.mesh(),
                self.env.state(),
                &ObserveOptions::default(),
            )
            .map_err(|e| message(&e))?;
            Some(view.depth.depth().to_vec())
        } else {
            None
        };
        self.cloud = o.positions[..n].to_vec();
        Ok(Some(Obs { cloud: self.cloud.clone(), goal, depth }))
    }

    /// The observation of a towel the camera does not see: every array zero (the depth
    /// image's background).
    fn unseen(&self) -> Obs {
        let n = self.observer.points();
        let camera = self.env.camera();
        Obs {
            cloud: vec![Point3::origin(); n],
            goal: (self.observer.input() != HacInput::None).then(|| vec![0.0; 3 * n]),
            depth: self.depth.then(|| vec![0.0; camera.width() * camera.height()]),
        }
    }

    /// Takes `action`; the episode terminates when the camera no longer sees the towel.
    fn step(&mut self, action: &PickPlace) -> Result<(Obs, StepOutcome, bool), String> {
        let outcome = self.env.step(action).map_err(|e| message(&e))?;
        self.steps += 1;
        self.history.push(action.clone());
        Ok(match self.observe()? {
            Some(obs) => (obs, outcome, false),
            None => (self.unseen(), outcome, true),
        })
    }

    fn run(&mut self, plan: &Plan) -> Result<(Obs, StepOutcome, bool), String> {
        match plan {
            Plan::Step(action) => self.step(action),
            Plan::Reset(seed) => {
                let obs = self.reset(*seed)?;
                let distance_mm = self.env.distance_mm();
                Ok((obs, StepOutcome { reward: 0.0, distance_mm, truncated: false }, false))
            }
        }
    }
}

/// A step's observation dict, rewards, terminated (the towel left the camera's view),
/// truncated (the horizon reached) and distances to the goal (mm).
type StepResult<'py> = (
    Bound<'py, PyDict>,
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArrayDyn<bool>>,
    Bound<'py, PyArrayDyn<bool>>,
    Bound<'py, PyArrayDyn<f32>>,
);

/// `count` cloth environments of one configuration (`clothcorr.ClothEnv`'s and
/// `clothcorr.VectorEnv`'s core).
#[pyclass(module = "clothcorr._clothcorr")]
pub struct CoreEnv {
    // A mutex makes the core shareable between Python threads; it is only ever tried, never
    // waited for, since a thread waiting while holding the GIL would deadlock the one stepping.
    slots: Mutex<Vec<Slot>>,
    config: CoreConfig,
    count: usize,
    /// Time spent in the Rust environments (with the GIL released) over every reset and
    /// step, ns: what the Python overhead is measured against.
    rust_ns: AtomicU64,
}

impl CoreEnv {
    fn slots(&self) -> PyResult<std::sync::MutexGuard<'_, Vec<Slot>>> {
        self.slots.try_lock().map_err(|e| match e {
            std::sync::TryLockError::WouldBlock => {
                bad("the environment is in use by another thread; give each thread its own")
            }
            std::sync::TryLockError::Poisoned(_) => {
                bad("the environment failed in an earlier call; make a new one")
            }
        })
    }

    /// The batch of `obs` as the observation dict.
    fn obs_dict<'py>(&self, py: Python<'py>, obs: &[Obs]) -> PyResult<Bound<'py, PyDict>> {
        let n = self.config.points;
        let dict = PyDict::new(py);
        let cloud: Vec<f32> =
            obs.iter().flat_map(|o| o.cloud.iter().flat_map(|p| [p.x, p.y, p.z])).collect();
        dict.set_item("cloud", array(py, &[obs.len(), n, 3], cloud)?)?;
        if let Some(key) = goal_key(self.config.goal) {
            let goal: Vec<f32> =
                obs.iter().flat_map(|o| o.goal.iter().flatten().copied()).collect();
            dict.set_item(key, array(py, &[obs.len(), n, 3], goal)?)?;
        }
        if self.config.depth {
            let camera = clothcorr_vision::PinholeCamera::fabricflownet();
            let (w, h) = (camera.width(), camera.height());
            let depth: Vec<f32> =
                obs.iter().flat_map(|o| o.depth.iter().flatten().copied()).collect();
            dict.set_item("depth", array(py, &[obs.len(), h, w], depth)?)?;
        }
        Ok(dict)
    }

    /// Runs `plans` (one per environment) with the GIL released.
    fn run<'py>(&self, py: Python<'py>, plans: Vec<Plan>) -> PyResult<StepResult<'py>> {
        let mut guard = self.slots()?;
        let slots: &mut Vec<Slot> = &mut guard;
        let (results, took) = py.detach(|| {
            // Timed inside: the GIL's release and return count as the binding's overhead.
            let t0 = Instant::now();
            let results = if slots.len() == 1 {
                // One environment steps on the calling thread: no pool hand-over.
                vec![slots[0].run(&plans[0])]
            } else {
                slots.par_iter_mut().zip(&plans).map(|(s, p)| s.run(p)).collect::<Vec<_>>()
            };
            (results, t0.elapsed())
        });
        let ns = u64::try_from(took.as_nanos()).unwrap_or(u64::MAX);
        self.rust_ns.fetch_add(ns, Ordering::Relaxed);
        drop(guard);
        let mut obs = Vec::with_capacity(results.len());
        let mut outcomes = Vec::with_capacity(results.len());
        let mut unseen = Vec::with_capacity(results.len());
        for (k, r) in results.into_iter().enumerate() {
            let (o, out, end) = r.map_err(|e| bad(self.which(k, e)))?;
            obs.push(o);
            outcomes.push(out);
            unseen.push(end);
        }
        let n = outcomes.len();
        Ok((
            self.obs_dict(py, &obs)?,
            array(py, &[n], outcomes.iter().map(|o| o.reward).collect())?,
            array(py, &[n], unseen)?,
            array(py, &[n], outcomes.iter().map(|o| o.truncated).collect())?,
            array(py, &[n], outcomes.iter().map(|o| o.distance_mm).collect())?,
        ))
    }

    /// `text` prefixed with the environment's index when there are several.
    fn which(&self, k: usize, text: String) -> String {
        if self.count == 1 { text } else { format!("environment {k}: {text}") }
    }

    /// Every environment's plan: reset where `resets[k]` holds a seed, else `action(k)`.
    fn plans(
        &self,
        resets: &[Option<u64>],
        action: impl Fn(usize, &Slot) -> Result<PickPlace, String>,
    ) -> PyResult<Vec<Plan>> {
        if resets.len() != self.count {
            return Err(bad(format!("{} resets for {} environments", resets.len(), self.count)));
        }
        let slots = self.slots()?;
        let mut plans = Vec::with_capacity(self.count);
        for (k, (slot, reset)) in slots.iter().zip(resets).enumerate() {
            plans.push(match reset {
                Some(seed) => Plan::Reset(*seed),
                None => {
                    let a = action(k, slot).map_err(|e| bad(self.which(k, e)))?;
                    // The simulator checks too; checking all first moves no environment when
                    // one action is bad.
                    a.validate(slot.env.params()).map_err(|e| bad(self.which(k, message(&e))))?;
                    Plan::Step(a)
                }
            });
        }
        Ok(plans)
    }

    fn slot_index(&self, k: usize) -> PyResult<usize> {
        if k < self.count {
            Ok(k)
        } else {
            Err(bad(format!("environment {k}: there are {} environments", self.count)))
        }
    }
}

#[pymethods]
impl CoreEnv {
    /// `count` environments of `config` (JSON of [`CoreConfig`]).
    #[new]
    fn new(py: Python<'_>, config: &str, count: usize) -> PyResult<Self> {
        let config: CoreConfig =
            serde_json::from_str(config).map_err(|e| bad(format!("environment config: {e}")))?;
        if count == 0 {
            return Err(bad("a vector environment needs at least one environment"));
        }
        if !(1..=clothcorr_vision::MAX_RESAMPLED_POINTS).contains(&config.points) {
            return Err(bad(format!(
                "points={}: observe 1 to {} points",
                config.points,
                clothcorr_vision::MAX_RESAMPLED_POINTS
            )));
        }
        let slots = py.detach(|| -> Result<Vec<Slot>, String> {
            let observer =
                HacObserver::new(config.goal, config.points, config.corrnet_weights.as_deref())
                    .map_err(|e| message(&e))?;
            (0..count)
                .map(|_| {
                    let env = ClothEnv::new(config.env.clone()).map_err(|e| message(&e))?;
                    let map = ActionMap::for_towel(towel_side(env.mesh()));
                    Ok(Slot {
                        env,
                        observer: observer.clone(),
                        depth: config.depth,
                        map,
                        seed: 0,
                        steps: 0,
                        cloud: Vec::new(),
                        history: Vec::new(),
                    })
                })
                .collect()
        });
        let slots = slots.map_err(bad)?;
        Ok(Self { slots: Mutex::new(slots), config, count, rust_ns: AtomicU64::new(0) })
    }

    /// What the spaces are built from: points, image size, workspace bounds (m), horizon, the
    /// goal's observation key, the hybrid action's map.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let slots = self.slots()?;
        let env = &slots[0].env;
        let d = PyDict::new(py);
        d.set_item("points", self.config.points)?;
        d.set_item("width", env.camera().width())?;
        d.set_item("height", env.camera().height())?;
        d.set_item("workspace_min", env.params().workspace_min.to_vec())?;
        d.set_item("workspace_max", env.params().workspace_max.to_vec())?;
        d.set_item("horizon", self.config.env.horizon)?;
        d.set_item("goal_key", goal_key(self.config.goal))?;
        d.set_item("depth", self.config.depth)?;
        d.set_item("particles", env.mesh().len())?;
        d.set_item("reach", slots[0].map.reach)?;
        d.set_item("max_height", slots[0].map.max_height)?;
        let k = env.camera().intrinsics();
        d.set_item(
            "intrinsics",
            (0..3).map(|r| (0..3).map(|c| k[(r, c)]).collect()).collect::<Vec<Vec<f32>>>(),
        )?;
        let w = env.camera().world_from_camera_matrix();
        d.set_item(
            "world_from_camera",
            (0..4).map(|r| (0..4).map(|c| w[(r, c)]).collect()).collect::<Vec<Vec<f32>>>(),
        )?;
        Ok(d)
    }

    /// Seconds spent in the Rust environments so far (resets and steps, the GIL released).
    #[getter]
    fn rust_seconds(&self) -> f64 {
        self.rust_ns.load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// Environments in this core.
    #[getter]
    fn count(&self) -> usize {
        self.count
    }

    /// Resets environment `k` with `seeds[k]`; returns the observation dict.
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyDict>> {
        if seeds.len() != self.count {
            return Err(bad(format!("{} seeds for {} environments", seeds.len(), self.count)));
        }
        let (obs, ..) = self.run(py, seeds.into_iter().map(Plan::Reset).collect())?;
        Ok(obs)
    }

    /// Steps environment `k` with the pick-and-place `actions[k]` (`(count, 2, 3)` float32:
    /// pick, place; world frame, m; `(count, arms, 2, 3)` for several arms at once), or resets
    /// it where `resets[k]` holds a seed.
    fn step_pick_place<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f32>,
        resets: Vec<Option<u64>>,
    ) -> PyResult<StepResult<'py>> {
        // `(count, 2, 3)`, or `(count, arms, 2, 3)` for several arms at once.
        let arms = match actions.shape() {
            [_, 2, 3] => 1,
            [_, a, 2, 3] => *a,
            _ => 0,
        };
        let mut shape = vec![self.count, arms, 2, 3];
        if actions.shape().len() == 3 {
            shape.remove(1);
        }
        let values = read_exact(&actions, "action", &shape)?;
        let plans = self.plans(&resets, |k, _| {
            let v = &values[6 * arms * k..6 * arms * (k + 1)];
            let arms = v.chunks_exact(6).map(|a| Arm {
                pick: Point3::new(a[0], a[1], a[2]),
                place: Point3::new(a[3], a[4], a[5]),
            });
            Ok(PickPlace { arms: arms.collect() })
        })?;
        self.run(py, plans)
    }

    /// Steps environment `k` with HAC-Cloth's hybrid action: grasp the particle under observed
    /// point `point[k]` of its last observation and move it by `motion[k]` (`(count, 3)`
    /// float32 in [−1, 1]³, clamped), or resets it where `resets[k]` holds a seed.
    fn step_hybrid<'py>(
        &self,
        py: Python<'py>,
        point: Vec<i64>,
        motion: PyReadonlyArrayDyn<'py, f32>,
        resets: Vec<Option<u64>>,
    ) -> PyResult<StepResult<'py>> {
        if point.len() != self.count {
            return Err(bad(format!("{} points for {} environments", point.len(), self.count)));
        }
        let motion = read_exact(&motion, "motion", &[self.count, 3])?;
        let plans = self.plans(&resets, |k, slot| {
            let i = point[k];
            if slot.cloud.is_empty() {
                return Err("no observed points to pick: call reset(seed) first (before the \
                            first episode, or after the towel left the camera's view)"
                    .into());
            }
            let Some(&pick) = usize::try_from(i).ok().and_then(|i| slot.cloud.get(i)) else {
                return Err(format!(
                    "point {i} is not an observed point (0 to {})",
                    slot.cloud.len() - 1
                ));
            };
            let m = [motion[3 * k], motion[3 * k + 1], motion[3 * k + 2]];
            slot.map.pick_place(pick, m, slot.env.params()).map_err(|e| message(&e))
        })?;
        self.run(py, plans)
    }

    /// The action `policy` takes in environment `k` now: `(arms, 2, 3)` float32 (pick, place
    /// per arm; m), or `None` when the policy considers the goal reached. The policy sees what
    /// `clothcorr eval` shows it (the camera, the workspace, and the privileged state it says
    /// it reads); it is reset with the episode's seed at the episode's first action.
    pub(crate) fn act<'py>(
        &self,
        py: Python<'py>,
        policy: &crate::tasks::Policy,
        k: usize,
    ) -> PyResult<Option<Bound<'py, PyArrayDyn<f32>>>> {
        let k = self.slot_index(k)?;
        let mut guard = self.slots()?;
        let slot: &mut Slot = &mut guard[k];
        if slot.cloud.is_empty() && slot.history.is_empty() {
            return Err(bad(self.which(k, "act before reset: call reset(seed) first".into())));
        }
        let horizon = self.config.env.horizon;
        let decision = policy.with_instance(py, slot.seed, slot.steps == 0, |p| {
            let env = &slot.env;
            let obs = Observation::new(
                env.camera(),
                env.params(),
                &slot.history,
                slot.steps,
                horizon,
                PrivilegedState {
                    mesh: env.mesh(),
                    towel: env.towel(),
                    state: env.state(),
                    goal: env.goal(),
                    goal_actions: &[],
                },
            );
            p.act(&obs)
        })?;
        match decision {
            Decision::Done => Ok(None),
            Decision::Act(a) => {
                let v: Vec<f32> = a
                    .arms
                    .iter()
                    .flat_map(|arm| [arm.pick, arm.place])
                    .flat_map(|p| [p.x, p.y, p.z])
                    .collect();
                Ok(Some(array(py, &[a.arms.len(), 2, 3], v)?))
            }
        }
    }

    /// Environment `k`'s picture (`(H, W, 3)` uint8, the camera's view, shaded).
    fn render<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
        let k = self.slot_index(k)?;
        let slots = self.slots()?;
        let env = &slots[k].env;
        let img = py
            .detach(|| clothcorr_vision::render_rgb(env.camera(), env.mesh(), env.state()))
            .map_err(crate::py_err)?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        array(py, &[h, w, 3], img.into_raw())
    }

    /// Environment `k`'s full state (**privileged**): `positions`, `velocities` (`(P, 3)`,
    /// m and m/s), and the goal's and start's positions.
    fn state<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bound<'py, PyDict>> {
        let k = self.slot_index(k)?;
        let slots = self.slots()?;
        let env = &slots[k].env;
        let d = PyDict::new(py);
        d.set_item("positions", points(py, &env.state().positions)?)?;
        let v: Vec<f32> = env.state().velocities.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
        d.set_item("velocities", array(py, &[v.len() / 3, 3], v)?)?;
        d.set_item("goal", points(py, &env.goal().positions)?)?;
        d.set_item("start", points(py, &env.start().positions)?)?;
        d.set_item("distance_mm", env.distance_mm())?;
        d.set_item("episode_seed", slots[k].seed)?;
        d.set_item("steps", slots[k].steps)?;
        Ok(d)
    }

    /// Writes environment `k`'s current state (or its goal, with `goal`) as a state file
    /// (`.npz`, as `clothcorr sim pick-place --out`).
    #[pyo3(signature = (k, path, goal = false))]
    fn save_state(&self, py: Python<'_>, k: usize, path: PathBuf, goal: bool) -> PyResult<()> {
        let k = self.slot_index(k)?;
        let slots = self.slots()?;
        let env = &slots[k].env;
        let state = if goal { env.goal() } else { env.state() };
        py.detach(|| clothcorr_sim::save_state_npz(&path, env.mesh(), state)).map_err(crate::py_err)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CoreEnv>()
}
