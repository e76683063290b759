//! A folder of your own cases, evaluated like a named suite (`clothcorr eval --goals DIR`), and
//! a named suite written in that layout (`clothcorr suite export NAME --out DIR`).
//!
//! The layout:
//!
//! ```text
//! DIR/
//!   goals.toml        optional: horizon, judged_on, towel, params, cases (see GoalsFile)
//!   ID_start.npz      a clothcorr state file: the cloth before the first action
//!   ID_goal.npz       a state file of the same towel: where it should end up
//!   ID_subgoal_1.npz  optional, and _2, _3, …: states to reach on the way (shown to the policy
//!                     as its goal at actions 1, 2, 3, …; the episode is judged on ID_goal)
//! ```
//!
//! Case ids are 1–64 letters, digits, `-` or `_`. Without a `cases` list in `goals.toml`, the
//! cases are every `ID_start.npz` with its `ID_goal.npz`, in the order of their ids.

use std::path::Path;

use clothcorr_sim::{PickPlace, SimParams, TowelParams, load_state_npz_with_spacing};
use serde::{Deserialize, Serialize};

use crate::TaskError;
use crate::metrics::JudgedOn;
use crate::suite::{Case, Suite, SuiteKind, SuiteSpec, valid_case_id};

/// The description file of a goals folder.
pub const GOALS_FILE: &str = "goals.toml";

/// The most cases a goals folder may hold.
pub const MAX_FOLDER_CASES: usize = 10_000;

/// The longest horizon `goals.toml` may ask for.
pub const MAX_FOLDER_HORIZON: usize = 1000;

/// The name [`load_goals_dir`]'s suites go by (the `suite` of their evaluations).
pub const FOLDER_SUITE_NAME: &str = "goals";

/// `goals.toml`: how to evaluate a folder's cases. Every key is optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalsFile {
    /// Most actions per episode when `eval` is given no `--horizon`.
    pub horizon: usize,
    /// The particle distance success is judged on.
    pub judged_on: JudgedOn,
    /// Where the cases came from (`suite export` writes the suite's name); informative.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// The towel of every state file (its rows × cols must match theirs).
    pub towel: TowelParams,
    /// The simulator the episodes run in.
    pub params: SimParams,
    /// The cases, in order; empty: every `ID_start.npz` with an `ID_goal.npz`, by id.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cases: Vec<GoalsCase>,
}

impl Default for GoalsFile {
    /// One action per episode, judged on the plain particle distance, the suites' towel and
    /// simulator.
    fn default() -> Self {
        Self {
            horizon: 1,
            judged_on: JudgedOn::ParticleDistance,
            source: None,
            towel: TowelParams::default(),
            params: SimParams::default(),
            cases: Vec::new(),
        }
    }
}

/// One case of `goals.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalsCase {
    /// Its id: the files are `ID_start.npz` and `ID_goal.npz`.
    pub id: String,
    /// The actions that made the goal, if known (`oracle-replay` replays them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goal_actions: Vec<PickPlace>,
    /// How far the goal was turned about z, degrees (informative).
    #[serde(default)]
    pub goal_rotation_deg: f32,
}

fn malformed(path: &Path, problem: impl Into<String>) -> TaskError {
    TaskError::Malformed { path: path.to_owned(), problem: problem.into() }
}

/// Reads the goals folder `dir` as a suite named [`FOLDER_SUITE_NAME`].
///
/// Errors: no such folder, a malformed `goals.toml`, a case id that is no plain name, a start
/// without its goal (or a listed case without its files), state files of another towel, or no
/// case at all; each names the file and the fix.
pub fn load_goals_dir(dir: &Path) -> Result<Suite, TaskError> {
    let meta = std::fs::metadata(dir).map_err(|e| TaskError::io("read", dir, e))?;
    if !meta.is_dir() {
        return Err(malformed(
            dir,
            "is not a folder; --goals takes a folder of ID_start.npz / ID_goal.npz",
        ));
    }
    let file_path = dir.join(GOALS_FILE);
    let file: GoalsFile = match std::fs::read_to_string(&file_path) {
        Ok(text) => toml::from_str(&text).map_err(|e| malformed(&file_path, e.to_string()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => GoalsFile::default(),
        Err(e) => return Err(TaskError::io("read", &file_path, e)),
    };
    if !(1..=MAX_FOLDER_HORIZON).contains(&file.horizon) {
        return Err(malformed(
            &file_path,
            format!("horizon = {}; pass 1 to {} actions", file.horizon, MAX_FOLDER_HORIZON),
        ));
    }
    let listed = if file.cases.is_empty() { discover(dir)? } else { file.cases.clone() };
    if listed.is_empty() {
        return Err(malformed(
            dir,
            "holds no case; put ID_start.npz and ID_goal.npz state files in it (`clothcorr suite \
             export fold-aligned --out DIR` writes an example)",
        ));
    }
    if listed.len() > MAX_FOLDER_CASES {
        return Err(malformed(dir, format!("{} cases (at most {MAX_FOLDER_CASES})", listed.len())));
    }
    let mesh = file.towel.mesh()?;
    let mut cases = Vec::with_capacity(listed.len());
    let mut seen = std::collections::BTreeSet::new();
    for c in listed {
        if !valid_case_id(&c.id) {
            return Err(malformed(
                &file_path,
                format!("case id {:?} is not 1–64 letters, digits, - or _", c.id),
            ));
        }
        if !seen.insert(c.id.clone()) {
            return Err(malformed(&file_path, format!("case {} is listed twice", c.id)));
        }
        let read = |suffix: &str| {
            let path = dir.join(format!("{}_{suffix}.npz", c.id));
            if !path.is_file() {
                return Err(malformed(&path, format!("case {}'s {suffix} state is missing", c.id)));
            }
            let (_, state) = load_state_npz_with_spacing(&path, file.towel.spacing)
                .map_err(|e| malformed(&path, e.to_string()))?;
            state.validate(&mesh).map_err(|e| {
                malformed(
                    &path,
                    format!(
                        "{e}; the folder's towel is {} × {} particles (set [towel] in {GOALS_FILE})",
                        file.towel.rows, file.towel.cols
                    ),
                )
            })?;
            Ok(state)
        };
        let mut subgoals = Vec::new();
        while dir.join(format!("{}_subgoal_{}.npz", c.id, subgoals.len() + 1)).is_file() {
            if subgoals.len() >= crate::goals_dir::MAX_FOLDER_HORIZON {
                return Err(malformed(
                    dir,
                    format!("case {} has over {MAX_FOLDER_HORIZON} subgoals", c.id),
                ));
            }
            subgoals.push(read(&format!("subgoal_{}", subgoals.len() + 1))?);
        }
        cases.push(Case {
            start: read("start")?,
            goal: read("goal")?,
            subgoals,
            id: c.id,
            goal_actions: c.goal_actions,
            goal_rotation_deg: c.goal_rotation_deg,
        });
    }
    let spec = SuiteSpec {
        name: FOLDER_SUITE_NAME,
        kind: SuiteKind::Folder,
        count: cases.len(),
        seed: 0,
        horizon: file.horizon,
        judged_on: file.judged_on,
        description: "a folder of your own cases (clothcorr eval --goals DIR)",
        max_start_coverage: None,
    };
    Ok(Suite { spec, towel: file.towel, params: file.params, mesh, cases })
}

/// Every `ID_start.npz` in `dir` with a valid id, in id order; a start without its goal is an
/// error.
fn discover(dir: &Path) -> Result<Vec<GoalsCase>, TaskError> {
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| TaskError::io("read", dir, e))? {
        let entry = entry.map_err(|e| TaskError::io("read", dir, e))?;
        let name = entry.file_name();
        let Some(id) = name.to_str().and_then(|n| n.strip_suffix("_start.npz")) else { continue };
        if !valid_case_id(id) {
            continue;
        }
        if !dir.join(format!("{id}_goal.npz")).is_file() {
            return Err(malformed(
                &entry.path(),
                format!("has no {id}_goal.npz beside it; every start needs its goal"),
            ));
        }
        ids.push(id.to_owned());
        if ids.len() > MAX_FOLDER_CASES {
            return Err(malformed(dir, format!("more than {MAX_FOLDER_CASES} cases")));
        }
    }
    ids.sort();
    Ok(ids
        .into_iter()
        .map(|id| GoalsCase { id, goal_actions: Vec::new(), goal_rotation_deg: 0.0 })
        .collect())
}

/// Writes `suite` into `dir` in the goals-folder layout: its state files and a `goals.toml`
/// with its horizon, judged distance, towel, simulator and cases, so that `eval --goals DIR`
/// gives the same results as `eval --suite NAME`. Refuses a folder that already holds a
/// `goals.toml` or case files, so nobody's cases are overwritten.
pub fn export_goals_dir(suite: &Suite, dir: &Path) -> Result<(), TaskError> {
    if dir.join(GOALS_FILE).exists() {
        return Err(malformed(
            dir,
            format!("already holds a {GOALS_FILE}; export into a new folder"),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| TaskError::io("create", dir, e))?;
    for c in &suite.cases {
        let named = [("start".to_owned(), &c.start), ("goal".to_owned(), &c.goal)];
        let subgoals =
            c.subgoals.iter().enumerate().map(|(k, s)| (format!("subgoal_{}", k + 1), s));
        for (suffix, state) in named.into_iter().chain(subgoals) {
            let path = dir.join(format!("{}_{suffix}.npz", c.id));
            if path.exists() {
                return Err(malformed(&path, "already exists; export into a new folder"));
            }
            clothcorr_sim::save_state_npz(&path, &suite.mesh, state)?;
        }
    }
    let file = GoalsFile {
        horizon: suite.spec.horizon,
        judged_on: suite.spec.judged_on,
        source: Some(suite.spec.name.to_owned()),
        towel: suite.towel,
        params: suite.params.clone(),
        cases: suite
            .cases
            .iter()
            .map(|c| GoalsCase {
                id: c.id.clone(),
                goal_actions: c.goal_actions.clone(),
                goal_rotation_deg: c.goal_rotation_deg,
            })
            .collect(),
    };
    let path = dir.join(GOALS_FILE);
    let text = toml::to_string(&file).map_err(|e| malformed(&path, e.to_string()))?;
    let text = format!(
        "# A clothcorr goals folder: `clothcorr eval --goals {}` (docs/tasks.md#your-own-goals).\n{text}",
        dir.display()
    );
    clothcorr_io::write_atomic(&path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(|e| TaskError::io("write", &path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_sim::{ClothState, save_state_npz, scene};

    fn small() -> (TowelParams, SimParams) {
        (TowelParams { rows: 8, cols: 8, spacing: 0.02, mass: 0.001 }, SimParams::default())
    }

    #[test]
    fn a_folder_without_goals_toml_is_every_start_with_its_goal() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = TowelParams::default().mesh().unwrap();
        let flat = scene::flat(&mesh, &SimParams::default());
        let mut moved = flat.clone();
        moved.positions[0].x += 0.05;
        for id in ["b", "a"] {
            save_state_npz(&dir.path().join(format!("{id}_start.npz")), &mesh, &flat).unwrap();
            save_state_npz(&dir.path().join(format!("{id}_goal.npz")), &mesh, &moved).unwrap();
        }
        std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
        let suite = load_goals_dir(dir.path()).unwrap();
        let ids: Vec<&str> = suite.cases.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids, ["a", "b"]);
        assert_eq!((suite.spec.name, suite.spec.horizon), (FOLDER_SUITE_NAME, 1));
        assert_eq!(suite.cases[0].goal, moved);
        std::fs::remove_file(dir.path().join("a_goal.npz")).unwrap();
        let e = load_goals_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a_start.npz") && e.contains("goal"), "{e}");
    }

    #[test]
    fn an_export_reads_back_as_the_same_suite() {
        let (towel, params) = small();
        let mesh = towel.mesh().unwrap();
        let flat: ClothState = scene::flat(&mesh, &params);
        let mut goal = flat.clone();
        goal.positions[3].y -= 0.01;
        let action = PickPlace::one_arm(flat.positions[0], goal.positions[3]);
        let suite = Suite {
            spec: SuiteSpec {
                name: "toy",
                kind: SuiteKind::FoldAligned,
                count: 1,
                seed: 0,
                horizon: 2,
                judged_on: JudgedOn::Symmetric,
                description: "",
                max_start_coverage: None,
            },
            towel,
            params: params.clone(),
            mesh,
            cases: vec![Case {
                id: "c-1".into(),
                start: flat.clone(),
                goal,
                goal_actions: vec![action],
                goal_rotation_deg: 12.5,
                subgoals: vec![flat],
            }],
        };
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("toy");
        export_goals_dir(&suite, &out).unwrap();
        let back = load_goals_dir(&out).unwrap();
        assert_eq!(back.cases, suite.cases);
        assert_eq!((back.towel, &back.params), (suite.towel, &suite.params));
        assert_eq!((back.spec.horizon, back.spec.judged_on), (2, JudgedOn::Symmetric));
        assert!(export_goals_dir(&suite, &out).unwrap_err().to_string().contains("new folder"));
    }

    /// Records the first particle of the goal it is shown at each action, and moves nothing
    /// (picks and places a corner where it lies).
    struct GoalRecorder(std::sync::Arc<std::sync::Mutex<Vec<f32>>>);

    impl crate::Policy for GoalRecorder {
        fn name(&self) -> &str {
            "recorder"
        }
        fn reset(&mut self, _seed: u64) {}
        fn act(&mut self, obs: &crate::Observation<'_>) -> Result<crate::Decision, TaskError> {
            self.0.lock().unwrap().push(obs.privileged.goal.positions[0].x);
            let p = obs.privileged.state.positions[0];
            Ok(crate::Decision::Act(PickPlace::one_arm(p, p)))
        }
        fn privileges(&self) -> Vec<crate::Privilege> {
            vec![crate::Privilege::FullState]
        }
    }

    #[test]
    fn subgoals_are_shown_in_turn_then_the_goal() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = TowelParams::default().mesh().unwrap();
        let flat = scene::flat(&mesh, &SimParams::default());
        let moved = |dx: f32| {
            let mut s = flat.clone();
            s.positions[0].x += dx;
            s
        };
        save_state_npz(&dir.path().join("a_start.npz"), &mesh, &flat).unwrap();
        save_state_npz(&dir.path().join("a_subgoal_1.npz"), &mesh, &moved(0.01)).unwrap();
        save_state_npz(&dir.path().join("a_subgoal_2.npz"), &mesh, &moved(0.02)).unwrap();
        // A gap in the numbering ends the subgoals: _4 is not read.
        save_state_npz(&dir.path().join("a_subgoal_4.npz"), &mesh, &moved(0.04)).unwrap();
        save_state_npz(&dir.path().join("a_goal.npz"), &mesh, &moved(0.03)).unwrap();
        let suite = load_goals_dir(dir.path()).unwrap();
        assert_eq!(suite.cases[0].subgoals.len(), 2);
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut policy = GoalRecorder(seen.clone());
        let options = crate::EpisodeOptions::default();
        crate::run_episode(&suite, &suite.cases[0], &mut policy, 4, 0, &options).unwrap();
        let x0 = flat.positions[0].x;
        let shown: Vec<f32> =
            seen.lock().unwrap().iter().map(|x| ((x - x0) * 100.0).round()).collect();
        assert_eq!(shown, [1.0, 2.0, 3.0, 3.0]);
    }

    #[test]
    fn bad_folders_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = load_goals_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("holds no case") && e.contains("suite export"), "{e}");
        std::fs::write(dir.path().join(GOALS_FILE), "horizon = 0\n").unwrap();
        assert!(load_goals_dir(dir.path()).unwrap_err().to_string().contains("horizon = 0"));
        std::fs::write(dir.path().join(GOALS_FILE), "horizn = 2\n").unwrap();
        assert!(load_goals_dir(dir.path()).unwrap_err().to_string().contains("horizn"));
        std::fs::write(dir.path().join(GOALS_FILE), "[[cases]]\nid = \"../x\"\n").unwrap();
        assert!(load_goals_dir(dir.path()).unwrap_err().to_string().contains("letters"));
        std::fs::write(dir.path().join(GOALS_FILE), "[[cases]]\nid = \"x\"\n").unwrap();
        assert!(load_goals_dir(dir.path()).unwrap_err().to_string().contains("missing"));
        // A state of another towel.
        let (towel, params) = small();
        let mesh = towel.mesh().unwrap();
        let flat = scene::flat(&mesh, &params);
        save_state_npz(&dir.path().join("x_start.npz"), &mesh, &flat).unwrap();
        save_state_npz(&dir.path().join("x_goal.npz"), &mesh, &flat).unwrap();
        let e = load_goals_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("48 × 48") && e.contains("[towel]"), "{e}");
        assert!(load_goals_dir(&dir.path().join("nope")).is_err());
    }
}
