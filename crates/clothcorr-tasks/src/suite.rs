//! Named benchmark suites, generated deterministically from fixed seeds and cached on disk.
//!
//! On disk a suite is a folder (by default `data/suites/NAME/`): `index.json` (the suite's name,
//! fingerprint, towel and simulator parameters, and per case its id, files, goal actions and goal
//! rotation) and per case `ID_start.npz` / `ID_goal.npz` (the simulator's state files:
//! `positions`, `velocities` (N,3) f32 in m and m/s, `faces`, `rows`, `cols`). `index.json` is
//! written last, so a folder without it is incomplete; its fingerprint hashes the generator
//! version, the suite spec, the parameters and the bits of a small probe simulation, so a cache
//! made by an older generator or simulator is regenerated instead of being used. The index also
//! holds each case file's SHA-256, and case files are always the suite's own names in its own
//! folder, so a changed, foreign or out-of-folder file is refused rather than evaluated.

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
    /// A folder of the user's own cases ([`crate::goals_dir`]): read, never generated.
    Folder,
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
    /// States to reach on the way (a goals folder's `ID_subgoal_K.npz`): the policy is shown
    /// subgoal k as its goal at action k, and the final goal after the last; the episode is
    /// judged on the final goal. Empty for the named suites (their goals are reached without).
    pub subgoals: Vec<ClothState>,
}

impl Case {
    /// The goal the policy is shown at action `step`: the subgoal of that step while there is
    /// one, the final goal after.
    pub fn goal_at(&self, step: usize) -> &ClothState {
        self.subgoals.get(step).unwrap_or(&self.goal)
    }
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
                    subgoals: Vec::new(),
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
                        subgoals: Vec::new(),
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
                    subgoals: Vec::new(),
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
                    subgoals: Vec::new(),
                })
            })
            .collect::<Result<_, TaskError>>()?,
        SuiteKind::Folder => {
            return Err(TaskError::Malformed {
                path: std::path::PathBuf::from(spec.name),
                problem: "a goals folder is read (eval --goals DIR), not generated".into(),
            });
        }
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
                    subgoals: Vec::new(),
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
    // The probe simulation costs milliseconds and its result is fixed for a build: remember it
    // per (spec, towel, params), so that reading a cache (or fuzzing its reader) does not rerun it.
    static MEMO: std::sync::Mutex<Vec<(String, String)>> = std::sync::Mutex::new(Vec::new());
    let key = format!("{}|{}|{}", json(spec), json(towel), json(params));
    let memo = |m: &std::sync::Mutex<Vec<(String, String)>>| {
        m.lock().ok().and_then(|v| v.iter().find(|(k, _)| *k == key).map(|(_, f)| f.clone()))
    };
    if let Some(f) = memo(&MEMO) {
        return Ok(f);
    }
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
    let f = format!("{h:016x}");
    if let Ok(mut v) = MEMO.lock() {
        // A handful of distinct settings per process; bounded anyway.
        if v.len() < 256 {
            v.push((key, f.clone()));
        }
    }
    Ok(f)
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
    /// SHA-256 of the start state file, hex: a case file changed after it was written (by hand,
    /// by a bad disk) is refused instead of being evaluated without notice.
    start_sha256: String,
    goal_sha256: String,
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

/// The most cases an index may list; far above any suite's, so that a tampered index cannot make
/// the loader open millions of files.
const MAX_INDEX_CASES: usize = 10_000;

/// Whether `id` can name a case: 1 to 64 ASCII letters, digits, `-` or `_`. Case ids become
/// parts of file names (state files here, pictures in `suite render`), so anything that could
/// leave a folder (`..`, `/`, a drive letter) is refused.
pub fn valid_case_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

fn case_file_names(id: &str) -> (String, String) {
    (format!("{id}_start.npz"), format!("{id}_goal.npz"))
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `suite` into `dir` (the state files, then `index.json`), atomically file by file.
pub fn save_suite(dir: &Path, suite: &Suite) -> Result<(), TaskError> {
    let mut cases = Vec::with_capacity(suite.cases.len());
    for c in &suite.cases {
        if !valid_case_id(&c.id) {
            return Err(TaskError::Malformed {
                path: dir.to_owned(),
                problem: format!("case id {:?} is not 1–64 letters, digits, - or _", c.id),
            });
        }
        let (start, goal) = case_file_names(&c.id);
        let start_sha256 = sha256_hex(&write_state(&dir.join(&start), &suite.mesh, &c.start)?);
        let goal_sha256 = sha256_hex(&write_state(&dir.join(&goal), &suite.mesh, &c.goal)?);
        cases.push(IndexCase {
            id: c.id.clone(),
            start,
            goal,
            start_sha256,
            goal_sha256,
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

/// Writes a state file and returns the bytes written (read back, so the checksum is of what is
/// on disk).
fn write_state(path: &Path, mesh: &ClothMesh, state: &ClothState) -> Result<Vec<u8>, TaskError> {
    save_state_npz(path, mesh, state)?;
    std::fs::read(path).map_err(|e| TaskError::io("read", path, e))
}

/// What a suite folder holds, as [`read_suite`] found it.
#[derive(Debug)]
pub enum SuiteOnDisk {
    /// A current, intact copy.
    Current(Box<Suite>),
    /// No `index.json`: nothing there, or a generation that did not finish.
    Absent,
    /// A copy made by another generator, simulator or parameters (or by a build that did not
    /// checksum its case files).
    Stale {
        /// Why it is not current.
        why: String,
    },
}

/// Reads the suite `spec` from `dir`; `Ok(None)` when the folder holds no suite or a stale one
/// (see [`read_suite`]), an error when its files are malformed, missing or changed.
pub fn load_suite(
    dir: &Path,
    spec: &SuiteSpec,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<Option<Suite>, TaskError> {
    Ok(match read_suite(dir, spec, towel, params)? {
        SuiteOnDisk::Current(s) => Some(*s),
        SuiteOnDisk::Absent | SuiteOnDisk::Stale { .. } => None,
    })
}

fn damaged(dir: &Path, problem: String) -> TaskError {
    TaskError::SuiteDamaged { dir: dir.to_owned(), problem }
}

/// Reads the suite `spec` from `dir`, telling an absent or stale copy from a current one. A
/// current index whose case files are missing, changed since they were written (checksums),
/// malformed, or named outside the folder (`..`, absolute paths, symbolic links) is
/// [`TaskError::SuiteDamaged`]: nothing is regenerated over files that may be someone's.
pub fn read_suite(
    dir: &Path,
    spec: &SuiteSpec,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<SuiteOnDisk, TaskError> {
    let path = dir.join("index.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(SuiteOnDisk::Absent),
        Err(e) => return Err(TaskError::io("read", &path, e)),
    };
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| damaged(dir, format!("index.json is not JSON ({e})")))?;
    let found = value.get("fingerprint").and_then(|f| f.as_str()).unwrap_or("none").to_owned();
    let current = fingerprint(spec, towel, params)?;
    if value.get("name").and_then(|n| n.as_str()) != Some(spec.name) {
        return Ok(SuiteOnDisk::Stale { why: format!("index.json is not of suite {}", spec.name) });
    }
    if found != current {
        return Ok(SuiteOnDisk::Stale {
            why: format!(
                "its fingerprint {found} is not this build's {current} (another generator, \
                 simulator or parameters)"
            ),
        });
    }
    let checksummed = value["cases"]
        .as_array()
        .is_some_and(|cases| cases.iter().all(|c| c.get("start_sha256").is_some()));
    if !checksummed {
        // A current fingerprint in the index format of a build without case checksums.
        return Ok(SuiteOnDisk::Stale {
            why: "its index has no case checksums (an older format)".to_owned(),
        });
    }
    let index: Index =
        serde_json::from_value(value).map_err(|e| damaged(dir, format!("index.json: {e}")))?;
    if index.cases.len() != spec.count || index.cases.len() > MAX_INDEX_CASES {
        return Err(damaged(
            dir,
            format!("index.json lists {} cases, the suite has {}", index.cases.len(), spec.count),
        ));
    }
    let mesh = towel.mesh()?;
    let mut cases = Vec::with_capacity(index.cases.len());
    for c in index.cases {
        if !valid_case_id(&c.id) {
            return Err(damaged(dir, format!("case id {:?} is not a plain name", c.id)));
        }
        let names = case_file_names(&c.id);
        if (c.start.as_str(), c.goal.as_str()) != (names.0.as_str(), names.1.as_str()) {
            return Err(damaged(
                dir,
                format!(
                    "case {} names files {:?} and {:?}; a suite's case files are {} and {} in \
                     its own folder",
                    c.id, c.start, c.goal, names.0, names.1
                ),
            ));
        }
        let start = read_case_state(dir, &c.start, &c.start_sha256, towel, &mesh)?;
        let goal = read_case_state(dir, &c.goal, &c.goal_sha256, towel, &mesh)?;
        cases.push(Case {
            id: c.id,
            start,
            goal,
            goal_actions: c.goal_actions,
            goal_rotation_deg: c.goal_rotation_deg,
            subgoals: Vec::new(),
        });
    }
    Ok(SuiteOnDisk::Current(Box::new(Suite {
        spec: *spec,
        towel: *towel,
        params: params.clone(),
        mesh,
        cases,
    })))
}

fn read_case_state(
    dir: &Path,
    name: &str,
    sha256: &str,
    towel: &TowelParams,
    mesh: &ClothMesh,
) -> Result<ClothState, TaskError> {
    let path = dir.join(name);
    match std::fs::symlink_metadata(&path) {
        Ok(m) if m.file_type().is_file() => {}
        Ok(_) => return Err(damaged(dir, format!("{name} is not a regular file (a link?)"))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(damaged(dir, format!("case file {name} is missing")));
        }
        Err(e) => return Err(TaskError::io("read", &path, e)),
    }
    let bytes = std::fs::read(&path).map_err(|e| TaskError::io("read", &path, e))?;
    if sha256_hex(&bytes) != sha256 {
        return Err(damaged(dir, format!("{name} changed since the suite was written (checksum)")));
    }
    let loaded = load_state_npz_with_spacing(&path, towel.spacing)
        .and_then(|(_, state)| state.validate(mesh).map(|()| state));
    loaded.map_err(|e| damaged(dir, format!("{name}: {e}")))
}

/// Why [`load_or_generate`] generated a suite instead of reading it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CacheStatus {
    /// A current copy was read from disk.
    Loaded,
    /// No current copy was there; the suite was generated and written. The reason says why
    /// (none there, or a stale copy and what made it stale).
    Generated(String),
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
///
/// Processes sharing `root` take turns on a suite (an advisory lock on `root/.NAME.lock`), so
/// two evaluations generating the same suite at once write it once and read it once. A
/// regenerated suite is built in a fresh folder and swapped in; a folder holding files that are
/// not a suite's own (names other than `index.json` and `ID_start.npz`/`ID_goal.npz`) is left
/// alone and reported instead.
pub fn load_or_generate_with(
    root: &Path,
    name: &str,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<(Suite, CacheStatus), TaskError> {
    let spec = suite_spec(name)?;
    let dir = root.join(name);
    let _lock = SuiteLock::take(root, name)?;
    let why = match read_suite(&dir, spec, towel, params)? {
        SuiteOnDisk::Current(s) => return Ok((*s, CacheStatus::Loaded)),
        SuiteOnDisk::Absent => format!("no copy in {}", dir.display()),
        SuiteOnDisk::Stale { why } => format!("the copy in {} is stale: {why}", dir.display()),
    };
    let aligned = match spec.kind {
        SuiteKind::FoldRotated { .. } | SuiteKind::ValRotated { .. } => {
            Some(load_or_generate_with(root, base_of(spec), towel, params)?.0)
        }
        _ => None,
    };
    let suite = generate_suite(spec, towel, params, aligned.as_ref())?;
    replace_suite_folder(root, name, &suite)?;
    Ok((suite, CacheStatus::Generated(why)))
}

/// An advisory lock on one suite's cache, released when dropped (or when the process dies).
struct SuiteLock(Option<std::fs::File>);

impl SuiteLock {
    fn take(root: &Path, name: &str) -> Result<Self, TaskError> {
        let path = root.join(format!(".{name}.lock"));
        if let Err(e) = std::fs::create_dir_all(root) {
            return Err(TaskError::io("create", root, e));
        }
        let file = match std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
        {
            Ok(f) => f,
            // A read-only cache can still be read; only one that needs writing needs the lock.
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => return Ok(Self(None)),
            Err(e) => return Err(TaskError::io("open", &path, e)),
        };
        file.lock().map_err(|e| TaskError::io("lock", &path, e))?;
        Ok(Self(Some(file)))
    }
}

impl Drop for SuiteLock {
    fn drop(&mut self) {
        if let Some(f) = &self.0 {
            // Closing the file releases the lock as well; this only makes it prompt.
            let _ = f.unlock();
        }
    }
}

/// Whether a file in a suite folder is one that clothcorr writes there.
fn is_suite_file(name: &str) -> bool {
    name == "index.json"
        || (name.starts_with(".clothcorr-") && name.ends_with(".tmp"))
        || ["_start.npz", "_goal.npz"]
            .iter()
            .any(|s| name.strip_suffix(s).is_some_and(valid_case_id))
}

/// Writes `suite` into a fresh folder beside `root/NAME` and swaps it in, so a half-written
/// regeneration never mixes with an old copy.
fn replace_suite_folder(root: &Path, name: &str, suite: &Suite) -> Result<(), TaskError> {
    let dir = root.join(name);
    let foreign: Vec<String> = match std::fs::read_dir(&dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !is_suite_file(n))
            .collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(TaskError::io("read", &dir, e)),
    };
    if !foreign.is_empty() {
        return Err(damaged(
            &dir,
            format!(
                "the suite must be regenerated, but the folder holds files that are not a \
                 suite's ({}); move them away or give another --data folder",
                foreign.join(", ")
            ),
        ));
    }
    let pid = std::process::id();
    let fresh = root.join(format!(".{name}.new-{pid}"));
    let old = root.join(format!(".{name}.old-{pid}"));
    for leftover in [&fresh, &old] {
        if leftover.exists() {
            std::fs::remove_dir_all(leftover).map_err(|e| TaskError::io("remove", leftover, e))?;
        }
    }
    save_suite(&fresh, suite)?;
    if dir.exists() {
        std::fs::rename(&dir, &old).map_err(|e| TaskError::io("move", &dir, e))?;
    }
    std::fs::rename(&fresh, &dir).map_err(|e| TaskError::io("move", &fresh, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| TaskError::io("remove", &old, e))?;
    }
    Ok(())
}
