//! Training datasets of (observation, goal, action) samples, written in `.npz` shards that numpy
//! reads with `np.load`.
//!
//! Sample `i` is a pure function of (settings, seed, i), and shard `k` holds samples
//! `k·S .. min((k+1)·S, count)` (S = shard size) in a file `shard_KKKKK.npz` written
//! atomically; so an interrupted run resumes by skipping the shards that are complete, and the
//! result is the same bits as one uninterrupted run. A shard counts as complete only when every
//! entry's CRC-32 checks ([`clothcorr_io::verify_npz`]), its keys are those of its kind and its
//! `sample_index` is the shard's range; any other is regenerated with a warning naming it and
//! why. A resume also removes the temporary files a killed run's writes left in the folder
//! ([`clothcorr_io::remove_stale_temps`]). `manifest.json` records the settings; a folder made
//! with other settings is refused.
//!
//! Keys of a shard (B samples, N particles, E mesh edges):
//! - `obs_positions` (B,N,3) f32, m: the full observed state;
//! - `obs_visible` (B,N) bool: the particles the FabricFlowNet camera sees (vision's default
//!   rule: SoftGym's 0.01 m depth test, and the surface seen must be the particle's own);
//! - `goal_positions` (B,N,3) f32, m; `goal_visible` (B,N) bool;
//! - `pick_index` (B,2) i32: the picked particle of each arm, −1 for an unused arm;
//! - `pick_positions`, `place_positions` (B,2,3) f32, m (zeros for an unused arm);
//! - `arms` (B,) i32: arms used (1 or 2);
//! - `goal_rotation_deg` (B,) f32: how far the goal was turned about z after the action;
//! - `sample_index` (B,) i64; `edges` (E,2) i32 (the mesh edges); `rows`, `cols` i32 scalars.

use std::path::{Path, PathBuf};

use clothcorr_io::Cancel;
use clothcorr_sim::{ClothMesh, ClothSim, ClothState, SimParams, TowelParams, scene};
use clothcorr_vision::{PinholeCamera, VisibilityRule, render_depth, visible_particles};
use ndarray::{Array0, Array1, Array2, Array3};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::corr_data::{CorrSpec, make_pair, write_corr_shard};
use crate::{FoldGenerator, TaskError, goals};

/// What the observations are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// Observation: the flat towel (50 %) or the flat towel after one random fold (50 %); action:
    /// a random corner-biased fold ([`goals::random_fold_action`]); goal: its result.
    Fold,
    /// Observation: a crumpled towel (VCD's recipe, 50 %) or one with small random folds,
    /// displaced and turned (50 %); action: a random corner-biased fold; goal: its result.
    Smooth,
    /// Correspondence pairs for CorrNet ([`crate::corr_data`]): the camera's visible cloud, the
    /// complete goal cloud and per point its flow; settings in [`DatasetSpec::corr`].
    Corr,
}

/// The settings of a dataset; stored in `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    /// What the observations are.
    pub kind: DatasetKind,
    /// The number of samples, at least 1.
    pub count: usize,
    /// The seed every sample is derived from (with its index).
    pub seed: u64,
    /// Samples per shard file, at least 1 (the last shard may hold fewer).
    pub shard_size: usize,
    /// Share of samples whose goal is turned about z by U(0°, 360°) and moved by U(±0.05 m) in
    /// x and y after the action (unaligned pairs for the flow network).
    pub rotate_fraction: f32,
    /// The towel the samples are made with.
    pub towel: TowelParams,
    /// The simulator settings the samples are made with.
    pub params: SimParams,
    /// The fold generator of the actions and folded starts (manifests without it: `centre`).
    #[serde(default)]
    pub generator: FoldGenerator,
    /// The correspondence settings of a [`DatasetKind::Corr`] dataset (absent for the others).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corr: Option<CorrSpec>,
}

impl DatasetSpec {
    /// `count` samples of `kind` from `seed`, in shards of 256, no goals turned, the default
    /// towel and simulator settings.
    pub fn new(kind: DatasetKind, count: usize, seed: u64) -> Self {
        Self {
            kind,
            count,
            seed,
            shard_size: 256,
            rotate_fraction: 0.0,
            towel: TowelParams::default(),
            params: SimParams::default(),
            generator: FoldGenerator::Centre,
            corr: None,
        }
    }

    /// Number of shards.
    pub fn shards(&self) -> usize {
        self.count.div_ceil(self.shard_size.max(1))
    }

    /// The sample indices of shard `k`.
    pub fn shard_range(&self, k: usize) -> std::ops::Range<usize> {
        let a = k * self.shard_size;
        a.min(self.count)..((k + 1) * self.shard_size).min(self.count)
    }

    fn validate(&self) -> Result<(), TaskError> {
        let bad = |problem: &str| Err(TaskError::InvalidDataset { problem: problem.to_owned() });
        if self.count == 0 {
            return bad("--count must be at least 1");
        }
        if self.count > MAX_SAMPLES {
            return bad(&format!(
                "--count {} is more than {MAX_SAMPLES} samples (weeks of simulation and terabytes); \
                 make the dataset in parts with --shard I/K or ask for fewer",
                self.count
            ));
        }
        if self.shard_size == 0 {
            return bad("the shard size must be at least 1");
        }
        if self.shard_size > MAX_SHARD_SIZE {
            return bad(&format!(
                "--shard-size {} is more than {MAX_SHARD_SIZE} samples, which one shard file \
                 holds in memory while it is written; pass a smaller one",
                self.shard_size
            ));
        }
        if !(0.0..=1.0).contains(&self.rotate_fraction) {
            return bad("the rotate fraction must be between 0 and 1");
        }
        match (self.kind, self.corr) {
            (DatasetKind::Corr, None) => {
                return bad("a corr dataset needs its settings: pass --goals and --points");
            }
            (DatasetKind::Corr, Some(corr)) if corr.points == 0 => {
                return bad("--points must be at least 1 (the thesis uses 400 and 2000)");
            }
            (DatasetKind::Corr, Some(corr)) if corr.points > 100_000 => {
                return bad("--points must be at most 100000 (the image has 40000 pixels)");
            }
            (DatasetKind::Corr, Some(_)) => {}
            (_, Some(_)) => return bad("--goals, --points and --complete are for --kind corr"),
            (_, None) => {}
        }
        self.params.validate()?;
        self.towel.mesh()?;
        Ok(())
    }
}

/// The most samples one dataset may ask for (`--count`).
pub const MAX_SAMPLES: usize = 100_000_000;

/// The most samples one shard may hold (`--shard-size`).
pub const MAX_SHARD_SIZE: usize = 65_536;

/// One (observation, goal, action) sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The observed state (full, hidden particles too).
    pub obs: ClothState,
    /// Per particle, whether the FabricFlowNet camera sees it in `obs`.
    pub obs_visible: Vec<bool>,
    /// The state the action led to (turned and moved if the sample is rotated).
    pub goal: ClothState,
    /// Per particle, whether the FabricFlowNet camera sees it in `goal`.
    pub goal_visible: Vec<bool>,
    /// The picked particle of each arm, −1 for an unused arm.
    pub pick_index: [i32; 2],
    /// Each arm's pick point, metres (zeros for an unused arm).
    pub pick_positions: [[f32; 3]; 2],
    /// Each arm's place point, metres (zeros for an unused arm).
    pub place_positions: [[f32; 3]; 2],
    /// Arms used, 1 or 2.
    pub arms: i32,
    /// How far the goal was turned about z after the action, degrees in [0, 360) (0: not
    /// turned).
    pub goal_rotation_deg: f32,
}

fn visible(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    state: &ClothState,
) -> Result<Vec<bool>, TaskError> {
    let depth = render_depth(camera, mesh, state)?;
    Ok(visible_particles(camera, &depth, mesh, state, VisibilityRule::default())?)
}

/// Sample `index` of `spec`: a pure function of the two.
pub fn make_sample(spec: &DatasetSpec, index: usize) -> Result<Sample, TaskError> {
    let towel = &spec.towel;
    let params = &spec.params;
    let mesh = towel.mesh()?;
    let mut rng = goals::rng(spec.seed, index as u64);
    let obs = match spec.kind {
        DatasetKind::Fold => spec.generator.start(towel, params, &mut rng)?,
        DatasetKind::Smooth if rng.random_bool(0.5) => scene::crumple(towel, params, rng.random())?,
        DatasetKind::Smooth => goals::align_start(towel, params, &mut rng)?,
        DatasetKind::Corr => {
            return Err(TaskError::InvalidDataset {
                problem: "a corr dataset's pairs are made by corr_data::make_pair".into(),
            });
        }
    };
    let (action, picked) = spec.generator.action(&mesh, &obs, params, &mut rng);
    let mut sim = ClothSim::new(mesh.clone(), towel.mass, params.clone(), &obs)?;
    sim.pick_place(&action)?;
    let mut goal = sim.state();
    let mut goal_rotation_deg = 0.0;
    if spec.rotate_fraction > 0.0 && rng.random::<f32>() < spec.rotate_fraction {
        goal_rotation_deg = rng.random_range(0.0..360.0f32);
        let offset = nalgebra::Vector3::new(
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
            0.0,
        );
        goal =
            scene::translate(&scene::rotate_about_z(&goal, goal_rotation_deg.to_radians()), offset);
    }
    let camera = PinholeCamera::fabricflownet();
    let mut s = Sample {
        obs_visible: visible(&camera, &mesh, &obs)?,
        goal_visible: visible(&camera, &mesh, &goal)?,
        obs,
        goal,
        pick_index: [-1; 2],
        pick_positions: [[0.0; 3]; 2],
        place_positions: [[0.0; 3]; 2],
        arms: action.arms.len() as i32,
        goal_rotation_deg,
    };
    for (k, (arm, &p)) in action.arms.iter().zip(&picked).enumerate() {
        s.pick_index[k] = p as i32;
        s.pick_positions[k] = [arm.pick.x, arm.pick.y, arm.pick.z];
        s.place_positions[k] = [arm.place.x, arm.place.y, arm.place.z];
    }
    Ok(s)
}

/// The path of shard `k` in `dir`.
pub fn shard_path(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("shard_{k:05}.npz"))
}

/// The `shard_*.npz` files of `dir`, sorted.
pub(crate) fn shard_files(dir: &Path) -> Result<Vec<PathBuf>, TaskError> {
    let mut shards: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| TaskError::Data { path: dir.to_owned(), problem: e.to_string() })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("shard_") && n.ends_with(".npz"))
        })
        .collect();
    shards.sort();
    Ok(shards)
}

/// Writes samples `first ..` of `samples` as a shard file, atomically.
fn write_shard(
    path: &Path,
    mesh: &ClothMesh,
    first: usize,
    samples: &[Sample],
) -> Result<(), TaskError> {
    let (b, n) = (samples.len(), mesh.len());
    let vec3 = |f: &dyn Fn(&Sample) -> &ClothState| {
        Array3::from_shape_fn((b, n, 3), |(s, i, a)| f(&samples[s]).positions[i][a])
    };
    let obs = vec3(&|s| &s.obs);
    let goal = vec3(&|s| &s.goal);
    let mask =
        |f: &dyn Fn(&Sample) -> &[bool]| Array2::from_shape_fn((b, n), |(s, i)| f(&samples[s])[i]);
    let obs_visible = mask(&|s| &s.obs_visible);
    let goal_visible = mask(&|s| &s.goal_visible);
    let pick_index = Array2::from_shape_fn((b, 2), |(s, k)| samples[s].pick_index[k]);
    let picks = Array3::from_shape_fn((b, 2, 3), |(s, k, a)| samples[s].pick_positions[k][a]);
    let places = Array3::from_shape_fn((b, 2, 3), |(s, k, a)| samples[s].place_positions[k][a]);
    let arms: Array1<i32> = samples.iter().map(|s| s.arms).collect();
    let rot: Array1<f32> = samples.iter().map(|s| s.goal_rotation_deg).collect();
    let index: Array1<i64> = (first..first + b).map(|i| i as i64).collect();
    let edges = Array2::from_shape_fn((mesh.edges.len(), 2), |(e, a)| mesh.edges[e][a] as i32);
    clothcorr_io::write_npz_atomic(path, |npz| {
        npz.add("obs_positions", &obs)?;
        npz.add("obs_visible", &obs_visible)?;
        npz.add("goal_positions", &goal)?;
        npz.add("goal_visible", &goal_visible)?;
        npz.add("pick_index", &pick_index)?;
        npz.add("pick_positions", &picks)?;
        npz.add("place_positions", &places)?;
        npz.add("arms", &arms)?;
        npz.add("goal_rotation_deg", &rot)?;
        npz.add("sample_index", &index)?;
        npz.add("edges", &edges)?;
        npz.add("rows", &Array0::from_elem((), mesh.rows as i32))?;
        npz.add("cols", &Array0::from_elem((), mesh.cols as i32))
    })
    .map_err(|e| TaskError::io("write", path, e))
}

/// The keys of a fold or smooth shard, as [`write_shard`] writes them.
const SAMPLE_KEYS: [&str; 13] = [
    "obs_positions",
    "obs_visible",
    "goal_positions",
    "goal_visible",
    "pick_index",
    "pick_positions",
    "place_positions",
    "arms",
    "goal_rotation_deg",
    "sample_index",
    "edges",
    "rows",
    "cols",
];

/// Whether shard `path` of `spec` holding samples `range` can be skipped by a resume: `Ok(())`
/// when it is complete, else why not (`None`: there is no file; `Some(reason)`: a file that is
/// corrupt or not the shard's).
fn check_shard(
    path: &Path,
    kind: DatasetKind,
    range: std::ops::Range<usize>,
) -> Result<(), Option<String>> {
    if !path.exists() {
        return Err(None);
    }
    let names = clothcorr_io::verify_npz(path).map_err(|e| Some(e.to_string()))?;
    let mut keys: Vec<&str> = names.iter().map(|n| n.strip_suffix(".npy").unwrap_or(n)).collect();
    keys.sort_unstable();
    let mut want: Vec<&str> = match kind {
        DatasetKind::Corr => crate::corr_data::PAIR_KEYS.to_vec(),
        _ => SAMPLE_KEYS.to_vec(),
    };
    want.sort_unstable();
    if keys != want {
        return Err(Some(format!("its keys {keys:?} are not a {kind:?} shard's {want:?}")));
    }
    let expected: Vec<i64> = range.clone().map(|i| i as i64).collect();
    match read_shard_indices(path) {
        Some(found) if found == expected => Ok(()),
        Some(found) => Err(Some(format!(
            "it holds samples {:?}..{:?}, not {}..{}",
            found.first(),
            found.last(),
            range.start,
            range.end
        ))),
        None => Err(Some("its sample_index cannot be read".into())),
    }
}

/// The sample indices stored in a shard file (`None` if it is missing or unreadable).
pub fn read_shard_indices(path: &Path) -> Option<Vec<i64>> {
    let mut npz = clothcorr_io::open_npz(path).ok()?;
    let a: Array1<i64> = npz.by_name("sample_index").ok()?;
    Some(a.to_vec())
}

/// What [`generate_dataset`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenReport {
    /// Shards written by this run.
    pub shards_written: usize,
    /// Shards found complete and skipped.
    pub shards_skipped: usize,
    /// Shards found corrupt or not the shard's (and so written again; each logged as a
    /// warning with the reason).
    pub shards_regenerated: usize,
    /// Temporary files of killed writes removed from the folder.
    pub temps_removed: usize,
    /// Samples made by this run.
    pub samples_made: usize,
    /// Wall-clock time of the run, seconds.
    pub seconds: f64,
}

/// Which shards this process makes: `index` of `of` (shard k is ours when k % of == index).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSelection {
    /// This process's index, `0 <= index < of`.
    pub index: usize,
    /// The number of processes sharing the dataset, at least 1.
    pub of: usize,
}

impl Default for ShardSelection {
    fn default() -> Self {
        Self { index: 0, of: 1 }
    }
}

/// Writes the dataset `spec` into `dir`: the manifest, then this process's shards that are not
/// complete yet, each shard's samples made in parallel. `max_shards` stops after writing that
/// many (to simulate an interruption in tests); `on_sample` is called once per sample made.
/// [`generate_dataset_until`] without a stop request.
pub fn generate_dataset(
    dir: &Path,
    spec: &DatasetSpec,
    selection: ShardSelection,
    max_shards: Option<usize>,
    on_sample: &(dyn Fn() + Sync),
) -> Result<GenReport, TaskError> {
    generate_dataset_until(dir, spec, selection, max_shards, on_sample, &Cancel::never())
}

/// [`generate_dataset`] that stops when `cancel` is set: before each sample, so the shard being
/// made is abandoned (no file of it is written) and [`TaskError::Cancelled`] returned; every
/// shard written before is complete, and a rerun resumes from them.
pub fn generate_dataset_until(
    dir: &Path,
    spec: &DatasetSpec,
    selection: ShardSelection,
    max_shards: Option<usize>,
    on_sample: &(dyn Fn() + Sync),
    cancel: &Cancel,
) -> Result<GenReport, TaskError> {
    spec.validate()?;
    if selection.of == 0 || selection.index >= selection.of {
        return Err(TaskError::InvalidDataset {
            problem: format!(
                "--shard {}/{}: pass I/K with 0 <= I < K",
                selection.index, selection.of
            ),
        });
    }
    let t = std::time::Instant::now();
    let manifest = dir.join("manifest.json");
    let text = serde_json::to_string_pretty(spec)
        .map_err(|e| TaskError::InvalidDataset { problem: e.to_string() })?;
    match std::fs::read_to_string(&manifest) {
        Ok(old) => {
            let old: DatasetSpec = serde_json::from_str(&old).map_err(|e| {
                TaskError::Malformed { path: manifest.clone(), problem: e.to_string() }
            })?;
            if &old != spec {
                return Err(TaskError::DatasetMismatch {
                    dir: dir.to_owned(),
                    problem: format!("{:?} count {} seed {} there", old.kind, old.count, old.seed),
                });
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            clothcorr_io::write_atomic(&manifest, |f| {
                std::io::Write::write_all(f, text.as_bytes())
            })
            .map_err(|e| TaskError::io("write", &manifest, e))?;
        }
        Err(e) => return Err(TaskError::io("read", &manifest, e)),
    }
    // A killed run's write leaves its temporary file beside the shards; only ours (by name)
    // of writers that are gone are removed, so a live `--shard I/K` process keeps its own.
    let removed =
        clothcorr_io::remove_stale_temps(dir).map_err(|e| TaskError::io("clean", dir, e))?;
    for path in &removed {
        tracing::warn!("removed {}, the temporary file of a write cut short", path.display());
    }
    let mesh = spec.towel.mesh()?;
    let mut report = GenReport {
        shards_written: 0,
        shards_skipped: 0,
        shards_regenerated: 0,
        samples_made: 0,
        temps_removed: removed.len(),
        seconds: 0.0,
    };
    for k in (0..spec.shards()).filter(|k| k % selection.of == selection.index) {
        cancel.check()?;
        let range = spec.shard_range(k);
        let path = shard_path(dir, k);
        let corrupt = match check_shard(&path, spec.kind, range.clone()) {
            Ok(()) => {
                report.shards_skipped += 1;
                continue;
            }
            Err(why) => why,
        };
        if max_shards.is_some_and(|m| report.shards_written >= m) {
            break;
        }
        if let Some(why) = &corrupt {
            tracing::warn!("{} is not a complete shard ({why}); regenerating it", path.display());
            report.shards_regenerated += 1;
        }
        fn make_all<S: Send>(
            range: std::ops::Range<usize>,
            make: impl Fn(usize) -> Result<S, TaskError> + Sync,
            on_sample: &(dyn Fn() + Sync),
            cancel: &Cancel,
        ) -> Result<Vec<S>, TaskError> {
            range
                .into_par_iter()
                .map(|i| {
                    // Checked per sample so a stop request abandons the shard within a sample's
                    // time; the error short-cuts the other threads' remaining samples.
                    cancel.check()?;
                    let s = make(i);
                    on_sample();
                    s
                })
                .collect()
        }
        let made = if spec.kind == DatasetKind::Corr {
            let pairs = make_all(range.clone(), |i| make_pair(spec, i), on_sample, cancel)?;
            cancel.check()?;
            write_corr_shard(&path, &mesh, range.start, &pairs)?;
            pairs.len()
        } else {
            let samples = make_all(range.clone(), |i| make_sample(spec, i), on_sample, cancel)?;
            cancel.check()?;
            write_shard(&path, &mesh, range.start, &samples)?;
            samples.len()
        };
        report.shards_written += 1;
        report.samples_made += made;
    }
    report.seconds = t.elapsed().as_secs_f64();
    Ok(report)
}
