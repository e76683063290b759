//! Named benchmark suites, generated deterministically from fixed seeds and cached on disk.
//!
//! On disk a suite is a folder (by default `data/suites/NAME/`): `index.json` (the suite's name,
//! fingerprint, towel and simulator parameters, and per case its id, files, goal actions and goal
//! rotation) and per case `ID_start.npz` / `ID_goal.npz` (the simulator's state files:
//! `positions`, `velocities` (N,3) f32 in m and m/s, `faces`, `rows`, `cols`). `index.json` is
//! written last, so a folder without it is incomplete; its fingerprint hashes the generator
//! version, the suite spec, the parameters and the bits of a small probe simulation, so a cache
//! made by an older generator or simulator is regenerated instead of being used.

use std::path::{Path, PathBuf};

use clothcorr_sim::{
    ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams,
    load_state_npz_with_spacing, save_state_npz, scene,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::TaskError;
use crate::canonical::{CANONICAL_FOLDS, canonical_fold_goal};
use crate::goals::{self, NAMED_MULTISTEP};
use crate::metrics::{JudgedOn, covered_fraction};

/// Bumped whenever a generator changes what it makes (a spec's fields are fingerprinted too, so a
/// change of one suite's spec invalidates that suite's cache alone).
pub const GENERATOR_VERSION: u32 = 1;

/// What a suite's cases are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SuiteKind {
    /// Single-step goals from the flat towel: one random corner-biased pick-and-place.
    FoldAligned,
    /// `fold-aligned`'s goals rotated about z by U(`min_deg`, `max_deg`) (seeded); flat start.
    FoldRotated {
        /// The smallest rotation, degrees.
        min_deg: f32,
        /// The largest rotation (exclusive), degrees.
        max_deg: f32,
    },
    /// `fold-val`'s goals rotated the same way: validation for the turned suites.
    ValRotated {
        /// The smallest rotation, degrees.
        min_deg: f32,
        /// The largest rotation (exclusive), degrees.
        max_deg: f32,
    },
    /// The named multi-step goals ([`NAMED_MULTISTEP`]), 2–4 actions each.
    FoldMultistep,
    /// The named single-step folds of the flat towel ([`CANONICAL_FOLDS`]); flat start.
    FoldCanonical,
    /// VCD's crumpled starts; goal: the flat towel at the centre.
    SmoothCrumpled,
    /// Folded and turned over (folds underneath); goal: the flat towel at the centre.
    SmoothFlipped,
    /// Small folds, the towel displaced and rotated; goal: the flat towel at the centre.
    SmoothAlign,
}

/// A named suite: what it holds, how many cases, its seed, the episode horizon it is run with
/// by default and the distance it is judged on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SuiteSpec {
    /// The name `--suite` takes, e.g. `fold-aligned`.
    pub name: &'static str,
    /// What its cases are.
    pub kind: SuiteKind,
    /// The number of cases.
    pub count: usize,
    /// The seed its cases are generated from.
    pub seed: u64,
    /// The most actions per episode when `eval` is given no `--horizon`.
    pub horizon: usize,
    /// The particle distance its success rates are judged on.
    pub judged_on: JudgedOn,
    /// One line on what it holds, for `clothcorr suite list`.
    pub description: &'static str,
    /// For smoothing suites: the most a start may cover of the flat towel's area
    /// ([`covered_fraction`], A₀ / A_max); a start above it is redrawn from the case's generator,
    /// at most [`MAX_START_DRAWS`] times, so that the normalized improvement has room,
    /// A_max − A₀ ≥ (1 − ceiling) · A_max. `None`: every start is kept. Serialized (and so
    /// fingerprinted) only when set, so the suites without a ceiling keep their caches.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_start_coverage: Option<f32>,
}

/// The start-coverage ceiling of `smooth-align` and `smooth-flipped` (see
/// [`SuiteSpec::max_start_coverage`]): at least 15 % of the flat towel's area left to recover.
pub const SMOOTH_START_CEILING: f32 = 0.85;

/// The most starts a smoothing case draws to find one under its suite's ceiling.
pub const MAX_START_DRAWS: usize = 64;

/// Every named suite.
pub const SUITES: [SuiteSpec; 12] = [
    SuiteSpec {
        name: "fold-aligned",
        kind: SuiteKind::FoldAligned,
        count: 40,
        seed: 4_000,
        horizon: 1,
        judged_on: JudgedOn::ParticleDistance,
        description: "40 single-step folding goals from the flat towel, same pose (FabricFlowNet's test set)",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-easy",
        kind: SuiteKind::FoldRotated { min_deg: -5.0, max_deg: 5.0 },
        count: 40,
        seed: 4_001,
        horizon: 1,
        judged_on: JudgedOn::Aligned,
        description: "fold-aligned's goals rotated about z by U(-5, 5) degrees",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-medium",
        kind: SuiteKind::FoldRotated { min_deg: -45.0, max_deg: 45.0 },
        count: 40,
        seed: 4_002,
        horizon: 1,
        judged_on: JudgedOn::Aligned,
        description: "fold-aligned's goals rotated about z by U(-45, 45) degrees",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-hard",
        kind: SuiteKind::FoldRotated { min_deg: 0.0, max_deg: 360.0 },
        count: 40,
        seed: 4_003,
        horizon: 1,
        judged_on: JudgedOn::Aligned,
        description: "fold-aligned's goals rotated about z by U(0, 360) degrees",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-multistep",
        kind: SuiteKind::FoldMultistep,
        count: NAMED_MULTISTEP.len(),
        seed: 4_004,
        horizon: 5,
        judged_on: JudgedOn::ParticleDistance,
        description: "the named multi-step goals (2-4 actions each), reached without subgoals",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-canonical",
        kind: SuiteKind::FoldCanonical,
        count: CANONICAL_FOLDS.len(),
        seed: 4_008,
        horizon: 1,
        judged_on: JudgedOn::ParticleDistance,
        description: "40 named single-step folds from the flat towel (corners in, diagonals, halves, thirds, edges in), same pose",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "smooth-crumpled",
        kind: SuiteKind::SmoothCrumpled,
        count: 20,
        seed: 4_005,
        horizon: 5,
        judged_on: JudgedOn::Symmetric,
        description: "VCD's crumpled starts (lift a particle, drop); goal: flat at the centre",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "smooth-flipped",
        kind: SuiteKind::SmoothFlipped,
        count: 20,
        seed: 4_006,
        horizon: 5,
        judged_on: JudgedOn::Symmetric,
        description: "random folds turned over, folds underneath, covering at most 85 % of the flat towel's area; goal: flat at the centre",
        max_start_coverage: Some(SMOOTH_START_CEILING),
    },
    SuiteSpec {
        name: "smooth-align",
        kind: SuiteKind::SmoothAlign,
        count: 20,
        seed: 4_007,
        horizon: 5,
        judged_on: JudgedOn::Symmetric,
        description: "small random folds, towel displaced and rotated, covering at most 85 % of the flat towel's area; goal: flat at the centre",
        max_start_coverage: Some(SMOOTH_START_CEILING),
    },
    SuiteSpec {
        name: "fold-val",
        kind: SuiteKind::FoldAligned,
        count: 200,
        seed: 4_100,
        horizon: 1,
        judged_on: JudgedOn::ParticleDistance,
        description: "200 more goals like fold-aligned's (another seed): a validation set to choose variants on, leaving the test suites alone",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-val-medium",
        kind: SuiteKind::ValRotated { min_deg: -45.0, max_deg: 45.0 },
        count: 200,
        seed: 4_101,
        horizon: 1,
        judged_on: JudgedOn::Aligned,
        description: "fold-val's goals rotated about z by U(-45, 45) degrees: validation for the turned suites",
        max_start_coverage: None,
    },
    SuiteSpec {
        name: "fold-val-hard",
        kind: SuiteKind::ValRotated { min_deg: 0.0, max_deg: 360.0 },
        count: 200,
        seed: 4_102,
        horizon: 1,
        judged_on: JudgedOn::Aligned,
        description: "fold-val's goals rotated about z by U(0, 360) degrees: validation for the turned suites",
        max_start_coverage: None,
    },
];

/// The spec of the suite called `name`.
pub fn suite_spec(name: &str) -> Result<&'static SuiteSpec, TaskError> {
    SUITES.iter().find(|s| s.name == name).ok_or_else(|| TaskError::UnknownSuite {
        name: name.to_owned(),
        known: SUITES.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
    })
}

/// One benchmark case: start, goal, and for folding goals the actions that made the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    /// The case's id within its suite: its index as three digits (`007`), or the goal's name in
    /// `fold-multistep` and `fold-canonical`.
    pub id: String,
    /// The state the episode starts from.
    pub start: ClothState,
    /// The state to reach.
    pub goal: ClothState,
    /// The pick-and-place actions that made the goal from the start (before any goal rotation);
    /// empty for smoothing cases.
    pub goal_actions: Vec<PickPlace>,
    /// How far the goal was turned about z after those actions, degrees (0: not turned).
    pub goal_rotation_deg: f32,
}

/// A generated (or loaded) suite.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    /// Which suite it is.
    pub spec: SuiteSpec,
    /// The towel its cases were made with.
    pub towel: TowelParams,
    /// The simulator settings its cases were made with (and are run with).
    pub params: SimParams,
    /// The towel's mesh.
    pub mesh: ClothMesh,
    /// The cases, in order.
    pub cases: Vec<Case>,
}

fn flat_goal(mesh: &ClothMesh, params: &SimParams) -> ClothState {
    scene::flat(mesh, params)
}

/// A single-step folding goal: the first random fold action (from `rng(seed, index)`) that
/// moves the towel by a mean of at least 10 mm (a "goal" that leaves the towel as it is would
/// measure nothing).
pub fn fold_goal(
    towel: &TowelParams,
    params: &SimParams,
    seed: u64,
    index: u64,
) -> Result<(PickPlace, ClothState), TaskError> {
    let mesh = towel.mesh()?;
    let start = scene::flat(&mesh, params);
    let mut rng = goals::rng(seed, index);
    let mut last = None;
    for _ in 0..8 {
        let action = goals::random_fold_action(&mesh, &start, params, &mut rng);
        let goal = goals::apply_actions(towel, params, &start, std::slice::from_ref(&action))?;
        let moved = crate::metrics::particle_distance_mm(&mesh, &goal, &start)?;
        last = Some((action, goal));
        if moved >= 10.0 {
            break;
        }
    }
    last.ok_or(TaskError::Empty { what: "fold goal" })
}

/// The suite whose goals a rotated suite turns.
fn base_of(spec: &SuiteSpec) -> &'static str {
    match spec.kind {
        SuiteKind::ValRotated { .. } => "fold-val",
        _ => "fold-aligned",
    }
}

/// Generates the suite `spec` for `towel` and `params` (deterministic: same inputs, same bits).
/// Rotated suites take the goals of `aligned` (`fold-aligned`, or `fold-val` for the
/// validation ones, of the same towel), made here when it is `None`.
pub fn generate_suite(
    spec: &SuiteSpec,
    towel: &TowelParams,
    params: &SimParams,
    aligned: Option<&Suite>,
) -> Result<Suite, TaskError> {
    let mesh = towel.mesh()?;
    let flat = flat_goal(&mesh, params);
    let id = |k: usize| format!("{:03}", k);
    let cases: Vec<Case> = match spec.kind {
        SuiteKind::FoldAligned => (0..spec.count)
            .into_par_iter()
            .map(|k| {
                let (action, goal) = fold_goal(towel, params, spec.seed, k as u64)?;
                Ok(Case {
                    id: id(k),
                    start: flat.clone(),
                    goal,
                    goal_actions: vec![action],
                    goal_rotation_deg: 0.0,
                })
            })
            .collect::<Result<_, TaskError>>()?,
        SuiteKind::FoldRotated { min_deg, max_deg }
        | SuiteKind::ValRotated { min_deg, max_deg } => {
            let made;
            let base = match aligned {
                Some(s) => s,
                None => {
                    made = generate_suite(suite_spec(base_of(spec))?, towel, params, None)?;
                    &made
                }
            };
            let mut rng = goals::rng(spec.seed, 0);
            base.cases
                .iter()
                .take(spec.count)
                .map(|c| {
                    let deg: f32 = rng.random_range(min_deg..max_deg);
                    Case {
                        id: c.id.clone(),
                        start: flat.clone(),
                        goal: scene::rotate_about_z(&c.goal, deg.to_radians()),
                        goal_actions: c.goal_actions.clone(),
                        goal_rotation_deg: deg,
                    }
                })
                .collect()
        }
        SuiteKind::FoldMultistep => NAMED_MULTISTEP
            .par_iter()
            .take(spec.count)
            .map(|&name| {
                let (actions, goal) = goals::named_multistep_goal(name, towel, params)?
                    .ok_or(TaskError::Empty { what: "named goal" })?;
                Ok(Case {
                    id: name.to_owned(),
                    start: flat.clone(),
                    goal,
                    goal_actions: actions,
                    goal_rotation_deg: 0.0,
                })
            })
            .collect::<Result<_, TaskError>>()?,
        SuiteKind::FoldCanonical => CANONICAL_FOLDS
            .par_iter()
            .take(spec.count)
            .map(|&name| {
                let (action, goal) = canonical_fold_goal(name, towel, params)?
                    .ok_or(TaskError::Empty { what: "canonical fold" })?;
                Ok(Case {
                    id: name.to_owned(),
                    start: flat.clone(),
                    goal,
                    goal_actions: vec![action],
                    goal_rotation_deg: 0.0,
                })
            })
            .collect::<Result<_, TaskError>>()?,
        SuiteKind::SmoothCrumpled | SuiteKind::SmoothFlipped | SuiteKind::SmoothAlign => (0..spec
            .count)
            .into_par_iter()
            .map(|k| {
                let mut rng = goals::rng(spec.seed, k as u64);
                let draw = |rng: &mut ChaCha8Rng| match spec.kind {
                    SuiteKind::SmoothCrumpled => {
                        let seed = rng.random::<u64>();
                        Ok(scene::crumple(towel, params, seed)?)
                    }
                    SuiteKind::SmoothFlipped => goals::flipped_start(towel, params, rng),
                    _ => goals::align_start(towel, params, rng),
                };
                let start = smoothing_start(spec, &mesh, &mut rng, &id(k), draw)?;
                Ok(Case {
                    id: id(k),
                    start,
                    goal: flat.clone(),
                    goal_actions: Vec::new(),
                    goal_rotation_deg: 0.0,
                })
            })
            .collect::<Result<_, TaskError>>()?,
    };
    Ok(Suite { spec: *spec, towel: *towel, params: params.clone(), mesh, cases })
}

/// A smoothing case's start: drawn from `rng` by `draw` (the suite's recipe), and redrawn from
/// the same `rng` while it covers more than the suite's [`SuiteSpec::max_start_coverage`].
fn smoothing_start(
    spec: &SuiteSpec,
    mesh: &ClothMesh,
    rng: &mut ChaCha8Rng,
    case: &str,
    draw: impl Fn(&mut ChaCha8Rng) -> Result<ClothState, TaskError>,
) -> Result<ClothState, TaskError> {
    let mut lowest = f32::INFINITY;
    for _ in 0..MAX_START_DRAWS {
        let start = draw(rng)?;
        let Some(ceiling) = spec.max_start_coverage else {
            return Ok(start);
        };
        let coverage = covered_fraction(mesh, &start)?;
        if coverage <= ceiling {
            return Ok(start);
        }
        lowest = lowest.min(coverage);
    }
    Err(TaskError::StartTooFlat {
        suite: spec.name,
        case: case.to_owned(),
        draws: MAX_START_DRAWS,
        lowest,
        ceiling: spec.max_start_coverage.unwrap_or(f32::INFINITY),
    })
}

fn fnv1a(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash ^= b as u64;
        *hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
}

/// The fingerprint of a suite made by this build: generator version, spec, parameters, and the
/// bits of a probe simulation (a fold of a small towel), so that a change of the simulator's code
/// invalidates old caches too.
pub fn fingerprint(
    spec: &SuiteSpec,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<String, TaskError> {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    fnv1a(&mut h, &GENERATOR_VERSION.to_le_bytes());
    fnv1a(&mut h, json(spec).as_bytes());
    fnv1a(&mut h, json(towel).as_bytes());
    fnv1a(&mut h, json(params).as_bytes());
    let probe_towel = TowelParams { rows: 8, cols: 8, ..*towel };
    let mut sim = ClothSim::flat(&probe_towel, params.clone())?;
    let s = sim.state();
    let (a, b) = (s.positions[0], s.positions[63]);
    sim.pick_place(&PickPlace::one_arm(a, nalgebra::Point3::new(b.x, b.y, 0.0)))?;
    for p in sim.state().positions {
        for c in p.coords.iter() {
            fnv1a(&mut h, &c.to_le_bytes());
        }
    }
    Ok(format!("{h:016x}"))
}

fn json<T: Serialize>(value: &T) -> String {
    // These types serialize infallibly (plain structs of numbers and strings).
    serde_json::to_string(value).unwrap_or_default()
}

#[derive(Serialize, Deserialize)]
struct IndexCase {
    id: String,
    start: String,
    goal: String,
    goal_actions: Vec<PickPlace>,
    goal_rotation_deg: f32,
}

#[derive(Serialize, Deserialize)]
struct Index {
    name: String,
    fingerprint: String,
    towel: TowelParams,
    params: SimParams,
    cases: Vec<IndexCase>,
}

/// Writes `suite` into `dir` (the state files, then `index.json`), atomically file by file.
pub fn save_suite(dir: &Path, suite: &Suite) -> Result<(), TaskError> {
    let mut cases = Vec::with_capacity(suite.cases.len());
    for c in &suite.cases {
        let (start, goal) = (format!("{}_start.npz", c.id), format!("{}_goal.npz", c.id));
        save_state_npz(&dir.join(&start), &suite.mesh, &c.start)?;
        save_state_npz(&dir.join(&goal), &suite.mesh, &c.goal)?;
        cases.push(IndexCase {
            id: c.id.clone(),
            start,
            goal,
            goal_actions: c.goal_actions.clone(),
            goal_rotation_deg: c.goal_rotation_deg,
        });
    }
    let index = Index {
        name: suite.spec.name.to_owned(),
        fingerprint: fingerprint(&suite.spec, &suite.towel, &suite.params)?,
        towel: suite.towel,
        params: suite.params.clone(),
        cases,
    };
    let path = dir.join("index.json");
    let text = serde_json::to_string_pretty(&index)
        .map_err(|e| TaskError::Malformed { path: path.clone(), problem: e.to_string() })?;
    clothcorr_io::write_atomic(&path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(|e| TaskError::io("write", &path, e))
}

/// Reads the suite `spec` from `dir`; `Ok(None)` when the folder holds no suite or one made with
/// another fingerprint (a stale cache), an error when its files are malformed.
pub fn load_suite(
    dir: &Path,
    spec: &SuiteSpec,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<Option<Suite>, TaskError> {
    let path = dir.join("index.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TaskError::io("read", &path, e)),
    };
    let index: Index = serde_json::from_str(&text)
        .map_err(|e| TaskError::Malformed { path: path.clone(), problem: e.to_string() })?;
    if index.name != spec.name || index.fingerprint != fingerprint(spec, towel, params)? {
        return Ok(None);
    }
    let mesh = towel.mesh()?;
    let cases = index
        .cases
        .into_iter()
        .map(|c| {
            let (_, start) = load_state_npz_with_spacing(&dir.join(&c.start), towel.spacing)?;
            let (_, goal) = load_state_npz_with_spacing(&dir.join(&c.goal), towel.spacing)?;
            start.validate(&mesh)?;
            goal.validate(&mesh)?;
            Ok(Case {
                id: c.id,
                start,
                goal,
                goal_actions: c.goal_actions,
                goal_rotation_deg: c.goal_rotation_deg,
            })
        })
        .collect::<Result<Vec<_>, TaskError>>()?;
    if cases.len() != spec.count {
        return Err(TaskError::Malformed {
            path,
            problem: format!("{} cases, the suite has {}", cases.len(), spec.count),
        });
    }
    Ok(Some(Suite { spec: *spec, towel: *towel, params: params.clone(), mesh, cases }))
}

/// Whether [`load_or_generate`] found the suite on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CacheStatus {
    /// A current copy was read from disk.
    Loaded,
    /// No current copy was there; the suite was generated and written.
    Generated,
}

/// The default cache root, relative to the working directory.
pub fn default_suite_root() -> PathBuf {
    PathBuf::from("data/suites")
}

/// The suite `name` with the default towel and simulator parameters, from `root/NAME/` if a
/// current copy is there, else generated and written there.
pub fn load_or_generate(root: &Path, name: &str) -> Result<(Suite, CacheStatus), TaskError> {
    load_or_generate_with(root, name, &TowelParams::default(), &SimParams::default())
}

/// [`load_or_generate`] for a given towel and parameters.
pub fn load_or_generate_with(
    root: &Path,
    name: &str,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<(Suite, CacheStatus), TaskError> {
    let spec = suite_spec(name)?;
    let dir = root.join(name);
    match load_suite(&dir, spec, towel, params) {
        Ok(Some(s)) => return Ok((s, CacheStatus::Loaded)),
        Ok(None) | Err(TaskError::Malformed { .. }) | Err(TaskError::Sim(_)) => {}
        Err(e) => return Err(e),
    }
    let aligned = match spec.kind {
        SuiteKind::FoldRotated { .. } | SuiteKind::ValRotated { .. } => {
            Some(load_or_generate_with(root, base_of(spec), towel, params)?.0)
        }
        _ => None,
    };
    let suite = generate_suite(spec, towel, params, aligned.as_ref())?;
    save_suite(&dir, &suite)?;
    Ok((suite, CacheStatus::Generated))
}
