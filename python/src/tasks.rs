//! Suites, policies and evaluation from Python: `load_suite`, `Policy.from_preset`,
//! `evaluate` (what `clothcorr eval --json` writes, as JSON text the Python side decodes).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use clothcorr_policies::PolicyConfig;
use clothcorr_policies::config::{FlowSource, presets, resolve};
use clothcorr_tasks::{
    CloudObservation, Decision, EpisodeOptions, Observation, Policy as RustPolicy, Privilege,
    SUITES, Suite as RustSuite, TaskError, evaluate as rust_evaluate, load_or_generate,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::points;
use crate::{bad, message, py_err};

/// A benchmark suite: its cases' start and goal states (**privileged**: full states).
#[pyclass(module = "clothcorr._clothcorr", frozen)]
pub struct Suite {
    suite: Arc<RustSuite>,
    /// The folder it was loaded from (pickling loads it again from there).
    data: PathBuf,
}

#[pymethods]
impl Suite {
    /// Its name (`fold-aligned`, …).
    #[getter]
    fn name(&self) -> &'static str {
        self.suite.spec.name
    }

    /// One line on what it is.
    #[getter]
    fn description(&self) -> &'static str {
        self.suite.spec.description
    }

    /// Its default horizon (most actions per episode).
    #[getter]
    fn horizon(&self) -> usize {
        self.suite.spec.horizon
    }

    /// The distance its success rates are judged on.
    #[getter]
    fn judged_on(&self) -> String {
        format!("{:?}", self.suite.spec.judged_on)
    }

    /// The case ids, in order.
    #[getter]
    fn case_ids(&self) -> Vec<String> {
        self.suite.cases.iter().map(|c| c.id.clone()).collect()
    }

    /// Particle rows and columns of its towel.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.suite.mesh.rows, self.suite.mesh.cols)
    }

    fn __len__(&self) -> usize {
        self.suite.cases.len()
    }

    /// Case `k`: `id`, `start` and `goal` positions (`(P, 3)` float32, m), `goal_actions`
    /// (`(A, arms, 2, 3)` lists: pick, place per arm) and `goal_rotation_deg`.
    fn case<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bound<'py, PyDict>> {
        let c = self.suite.cases.get(k).ok_or_else(|| {
            bad(format!("case {k}: suite {} has {} cases", self.name(), self.suite.cases.len()))
        })?;
        let d = PyDict::new(py);
        d.set_item("id", &c.id)?;
        d.set_item("start", points(py, &c.start.positions)?)?;
        d.set_item("goal", points(py, &c.goal.positions)?)?;
        let actions: Vec<Vec<[[f32; 3]; 2]>> = c
            .goal_actions
            .iter()
            .map(|a| {
                a.arms
                    .iter()
                    .map(|arm| {
                        [
                            [arm.pick.x, arm.pick.y, arm.pick.z],
                            [arm.place.x, arm.place.y, arm.place.z],
                        ]
                    })
                    .collect()
            })
            .collect();
        d.set_item("goal_actions", actions)?;
        d.set_item("goal_rotation_deg", c.goal_rotation_deg)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!("Suite({:?}, {} cases)", self.name(), self.suite.cases.len())
    }

    /// Pickled as its name and folder: unpickling loads it again (Ray ships it so).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (String, PathBuf))> {
        let load = py.import("clothcorr._clothcorr")?.getattr("load_suite")?;
        Ok((load, (self.name().to_owned(), self.data.clone())))
    }
}

/// Loads suite `name` from `data/NAME` (generating and caching it there first when missing
/// or stale), as `clothcorr eval --suite NAME --data DATA` does.
#[pyfunction]
#[pyo3(signature = (name, data = PathBuf::from("data/suites")))]
fn load_suite(py: Python<'_>, name: &str, data: PathBuf) -> PyResult<Suite> {
    // Absolute, so that a pickled suite loads from the same folder in another process.
    let data = std::path::absolute(&data)
        .map_err(|e| bad(format!("suites folder {}: {e}", data.display())))?;
    let (suite, _) = py.detach(|| load_or_generate(&data, name)).map_err(|e| {
        bad(format!("loading suite {name} from {}: {}", data.display(), message(&e)))
    })?;
    Ok(Suite { suite: Arc::new(suite), data })
}

/// The suites' names, in `clothcorr suite list`'s order.
#[pyfunction]
fn suite_names() -> Vec<&'static str> {
    SUITES.iter().map(|s| s.name).collect()
}

/// The presets' names and descriptions (`clothcorr policy list`).
#[pyfunction]
fn policy_presets() -> PyResult<Vec<(String, String)>> {
    Ok(presets().map_err(py_err)?.into_iter().map(|p| (p.name, p.description)).collect())
}

/// A policy's checked configuration and the folder its weights are read from, with the
/// instance `act` runs (built on first use, reset at each episode's first action).
#[pyclass(module = "clothcorr._clothcorr", frozen)]
pub struct Policy {
    config: PolicyConfig,
    models_dir: PathBuf,
    /// What `from_preset` was given (pickling builds the policy again from it).
    source: (String, Vec<String>),
    instance: Mutex<Option<Box<dyn RustPolicy>>>,
}

impl Policy {
    /// Runs `f` on the policy's instance with the GIL released, building it first if need
    /// be and resetting it with `seed` when `first` (the episode's first action).
    pub(crate) fn with_instance<T: Send>(
        &self,
        py: Python<'_>,
        seed: u64,
        first: bool,
        f: impl FnOnce(&mut dyn RustPolicy) -> Result<T, TaskError> + Send,
    ) -> PyResult<T> {
        let mut guard = self
            .instance
            .try_lock()
            .map_err(|_| bad("the policy is in use by another thread; give each its own"))?;
        let slot: &mut Option<Box<dyn RustPolicy>> = &mut guard;
        let (config, dir) = (&self.config, &self.models_dir);
        py.detach(|| {
            if slot.is_none() {
                *slot = Some(make_in(config, dir)?);
            }
            let policy = slot.as_mut().ok_or(TaskError::Empty { what: "policy" })?;
            if first {
                policy.reset(seed);
            }
            f(policy.as_mut())
        })
        .map_err(|e| bad(format!("policy {}: {}", config.label(), message(&e))))
    }
}

/// A policy built with its weights from `dir`, called by its configuration's label.
fn make_in(config: &PolicyConfig, dir: &Path) -> Result<Box<dyn RustPolicy>, TaskError> {
    use clothcorr_policies::ffan;
    let policy: Box<dyn RustPolicy> = match config {
        PolicyConfig::Ffan(c) if c.flow == FlowSource::Corrnet => {
            Box::new(ffan::visible::make_visible_ffan_in(c, dir)?)
        }
        PolicyConfig::Ffan(c) => Box::new(ffan::make_ffan_in(c, dir)?),
        PolicyConfig::Hac(c) => {
            // HAC-Cloth's files are relative to the models folder or absolute: anchor them.
            let mut c = c.clone();
            c.weights = dir.join(&c.weights).display().to_string();
            c.corrnet_weights = dir.join(&c.corrnet_weights).display().to_string();
            clothcorr_policies::make_policy(&PolicyConfig::Hac(c))?
        }
        other => clothcorr_policies::make_policy(other)?,
    };
    let label = config.label();
    Ok(if policy.name() == label { policy } else { Box::new(Labelled { label, inner: policy }) })
}

/// A policy called by its configuration's label (as `clothcorr eval` calls it).
struct Labelled {
    label: String,
    inner: Box<dyn RustPolicy>,
}

impl RustPolicy for Labelled {
    fn name(&self) -> &str {
        &self.label
    }

    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed);
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        self.inner.act(obs)
    }

    fn privileges(&self) -> Vec<Privilege> {
        self.inner.privileges()
    }

    fn act_on_clouds(&mut self, obs: &CloudObservation<'_>) -> Result<Decision, TaskError> {
        self.inner.act_on_clouds(obs)
    }
}

/// The models folder: `models_dir`, else `$CLOTHCORR_MODELS`, else `models` (as the CLI),
/// made absolute now: HAC-Cloth's loader joins a relative folder onto the models folder, and
/// a later change of the working directory must not move it.
fn models_dir(given: Option<PathBuf>) -> PyResult<PathBuf> {
    let dir = given.unwrap_or_else(clothcorr_policies::ffan::net::models_dir);
    std::path::absolute(&dir).map_err(|e| bad(format!("models folder {}: {e}", dir.display())))
}

#[pymethods]
impl Policy {
    /// A preset (`clothcorr policy list`), a TOML file or a compact label (`ffan:snap=50`)
    /// with `overrides` (`"key=value"`, as `--set`), its weights read from `models_dir`
    /// (default `$CLOTHCORR_MODELS`, else `models` in the working directory). The weights
    /// are loaded once here, so that a missing file is reported now.
    #[staticmethod]
    #[pyo3(signature = (name, overrides = Vec::new(), models_dir = None))]
    fn from_preset(
        py: Python<'_>,
        name: &str,
        overrides: Vec<String>,
        models_dir: Option<PathBuf>,
    ) -> PyResult<Self> {
        let config = resolve(name, &overrides).map_err(|e| bad(format!("policy {name}: {e}")))?;
        let dir = self::models_dir(models_dir)?;
        let built = py.detach(|| make_in(&config.config, &dir)).map_err(|e| {
            bad(format!("making policy {}: {}", config.config.label(), message(&e)))
        })?;
        Ok(Self {
            config: config.config,
            models_dir: dir,
            source: (name.to_owned(), overrides),
            instance: Mutex::new(Some(built)),
        })
    }

    /// The compact label (what tables and JSON call it).
    #[getter]
    fn label(&self) -> String {
        self.config.label()
    }

    /// The kind: `ffan`, `hac`, `oracle-flow`, `oracle-replay` or `random`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.config.kind()
    }

    /// The privileged information it reads (empty: only what a depth camera gives).
    #[getter]
    fn privileges(&self) -> Vec<&'static str> {
        self.config.privileges().iter().map(|p| p.describe()).collect()
    }

    /// The whole configuration as TOML (`clothcorr policy show`).
    fn to_toml(&self) -> String {
        self.config.to_toml()
    }

    /// The action it takes in `env` (a `ClothEnv`, or a `VectorEnv` with `k` the environment)
    /// now: `(arms, 2, 3)` float32 (pick, place per arm; m), which `env.step` takes, or `None`
    /// when it considers the goal reached.
    #[pyo3(signature = (env, k = 0))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        env: &Bound<'py, PyAny>,
        k: usize,
    ) -> PyResult<Option<Bound<'py, numpy::PyArrayDyn<f32>>>> {
        let env = env.getattr("unwrapped").unwrap_or_else(|_| env.clone());
        let core = env.getattr("_core").unwrap_or(env);
        let core: PyRef<'_, crate::env::CoreEnv> = core
            .extract()
            .map_err(|_| bad("act(env): pass a clothcorr.ClothEnv or clothcorr.VectorEnv"))?;
        core.act(py, self, k)
    }

    /// The folder its weights come from.
    #[getter]
    fn models_dir(&self) -> PathBuf {
        self.models_dir.clone()
    }

    fn __repr__(&self) -> String {
        format!("Policy({:?})", self.config.label())
    }

    /// Pickled as what `from_preset` was given: unpickling builds the policy again (its
    /// weights read again from the models folder, as an absolute path).
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, (String, Vec<String>, PathBuf))> {
        let build = py.get_type::<Policy>().getattr("from_preset")?;
        Ok((build, (self.source.0.clone(), self.source.1.clone(), self.models_dir.clone())))
    }
}

/// Evaluates `policy` on `suite` as `clothcorr eval --json` does (cases in parallel, the GIL
/// released); returns that JSON's text.
#[pyfunction]
#[pyo3(signature = (policy, suite, horizon = None, cases = None, seed = 0))]
fn evaluate_json(
    py: Python<'_>,
    policy: &Policy,
    suite: &Suite,
    horizon: Option<usize>,
    cases: Option<usize>,
    seed: u64,
) -> PyResult<String> {
    if cases == Some(0) {
        return Err(bad("cases=0 evaluates nothing; pass 1 or more, or None for every case"));
    }
    if let Some(h) = horizon
        && !(1..=1000).contains(&h)
    {
        return Err(bad(format!("horizon={h}: pass 1 to 1000 actions per episode")));
    }
    let options = EpisodeOptions { horizon, seed, ..Default::default() };
    let (config, dir, suite_ref) = (&policy.config, &policy.models_dir, &suite.suite);
    let mut eval = py
        .detach(|| {
            let make = || make_in(config, dir);
            rust_evaluate(suite_ref, &make, &options, cases)
        })
        .map_err(|e| {
            bad(format!("evaluating {} on {}: {}", config.label(), suite.name(), message(&e)))
        })?;
    eval.policy_config =
        Some(serde_json::to_value(config.to_table()).map_err(|e| bad(e.to_string()))?);
    serde_json::to_string(&eval).map_err(|e| bad(e.to_string()))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Suite>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(load_suite, m)?)?;
    m.add_function(wrap_pyfunction!(suite_names, m)?)?;
    m.add_function(wrap_pyfunction!(policy_presets, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    Ok(())
}
