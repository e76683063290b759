//! Correspondence pairs for CorrNet (thesis §5.2.3): what the depth camera sees of a towel, the
//! complete goal cloud, and per seen point its ground-truth flow. Written by `clothcorr gen
//! --kind corr` in shards like the fold data ([`crate::dataset`]); read back by [`CorrData`].
//!
//! Keys of a shard (B pairs, N points, P particles):
//! - `obs_points` (B,N,3) f32, m: the observation, world frame. Visible (default): the FabricFlowNet
//!   camera's depth pixels back-projected (`clothcorr_vision::VisiblePointCloud::from_depth`),
//!   resampled to N. Complete (`--complete`): every particle, resampled to N.
//! - `obs_particle` (B,N) i32: the particle each point belongs to (for a pixel, the vertex of the
//!   triangle seen there nearest to the point). **Privileged**: it defines the labels and must
//!   not be a network's input.
//! - `flow` (B,N,3) f32, m: the label, `goal_positions[obs_particle[i]] − obs_points[i]`.
//! - `goal_points` (B,P,3) f32, m: the complete goal cloud, every particle (as the thesis); the
//!   networks see a resampling of it ([`goal_cloud`]).
//! - `obs_positions` (B,P,3) f32, m: the full observed state (**privileged**: pictures, checks).
//! - `family` (B,) i32: 0 single-step fold, 1 crumpled.
//! - `pick_index` (B,2) i32 (−1: no arm) and `place_positions` (B,2,3) f32, m: the action that
//!   made a single-step goal (−1 and zeros for crumpled pairs).
//! - `sample_index` (B,) i64; `rows`, `cols`, `points` i32 scalars.
//!
//! Resampling to N: farthest point sampling when the cloud has more than N points (its start
//! drawn from the pair's seed), every point plus N − len uniform repeats when it has fewer.
//!
//! Symmetry: a label follows the particle, never the shape. When the observed towel is symmetric
//! (the flat towel is a square: four turns and four mirrors map it onto itself), the cloud alone
//! cannot say which corner is which, but the world frame can: the towel is never turned between
//! observation and goal in these pairs, so the label of a point is its own particle's motion and
//! a network can learn it from the points' positions.

use std::path::{Path, PathBuf};

use clothcorr_sim::{ClothMesh, ClothSim, ClothState, PickPlace, SimParams, scene};
use clothcorr_vision::{CloudSource, ObserveOptions, PinholeCamera, VisiblePointCloud, observe};
use nalgebra::{Point3, Vector3};
use ndarray::{Array0, Array1, Array2, Array3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::{DatasetKind, DatasetSpec};
use crate::{TaskError, goals};

/// The goal families of `clothcorr gen --kind corr --goals …` (names are a contract).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CorrGoals {
    /// A fold from the dataset's generator ([`crate::FoldGenerator`]) from a flat or folded start.
    SingleStep,
    /// 50 % single-step, 50 % crumpled, drawn per pair.
    Mixed,
    /// A crumpled start → a different crumpled state of the same towel ([`crumpled_goal`]).
    Crumpled,
}

impl CorrGoals {
    /// The name `--goals` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::SingleStep => "single-step",
            Self::Mixed => "mixed",
            Self::Crumpled => "crumpled",
        }
    }
}

/// The correspondence settings of a `corr` dataset (in its manifest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CorrSpec {
    /// The goal family.
    pub goals: CorrGoals,
    /// Observe every particle instead of what the camera sees (Table 5.6's first row).
    pub complete: bool,
    /// Points per observation, N (thesis: 400 and 2000).
    pub points: usize,
}

/// Which family a pair was drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairFamily {
    /// A single-step fold.
    SingleStep,
    /// Crumpled to crumpled.
    Crumpled,
}

/// One correspondence pair.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrPair {
    /// The observed state (every particle; privileged).
    pub obs_state: ClothState,
    /// The goal state (every particle): the complete goal cloud.
    pub goal_state: ClothState,
    /// The observation's N points, m.
    pub points: Vec<Point3<f32>>,
    /// The particle of each point (privileged: labels only).
    pub particle: Vec<u32>,
    /// Per point, `goal[particle] − point`, m.
    pub flow: Vec<Vector3<f32>>,
    /// The family it was drawn from.
    pub family: PairFamily,
    /// The picked particle of each arm of a single-step goal's action, −1 for none.
    pub pick_index: [i32; 2],
    /// Each arm's place point, m (zeros for none).
    pub place_positions: [[f32; 3]; 2],
}

/// The seed of pair `index`'s resampling (its own stream, so the action draws stay as they are).
fn resample_seed(seed: u64, index: usize) -> u64 {
    seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xC0AA
}

/// A drop: the particle `k` lifted straight up to `height` above the table, held until the towel
/// hangs still (at most 150 steps), released, and left until still again (at most 200). Shorter
/// than the crumpled start's settling (300 + 300): the towel falls from lower, and pairs are
/// three times cheaper.
fn drop_from(sim: &mut ClothSim, k: usize, height: f32) -> Result<(), TaskError> {
    let p = sim.state().positions[k];
    sim.set_picker_position(0, p)?;
    sim.grasp_particles(0, &[k])?;
    sim.set_picker_position(0, Point3::new(p.x, p.y, height))?;
    goals::settle(sim, 150);
    sim.release(0)?;
    goals::settle(sim, 200);
    Ok(())
}

/// A crumpled goal of `start`: one or two further actions, each (50 / 50) a random
/// pick-and-place of a random particle moved U(0.05, 0.5) of the towel's side in a random
/// direction, or a drop of a random particle from U(0.1, 0.4) m.
pub fn crumpled_goal(
    mesh: &ClothMesh,
    towel_mass: f32,
    params: &SimParams,
    start: &ClothState,
    rng: &mut ChaCha8Rng,
) -> Result<ClothState, TaskError> {
    let mut sim = ClothSim::new(mesh.clone(), towel_mass, params.clone(), start)?;
    let side = (mesh.cols.max(mesh.rows) - 1) as f32 * mesh.spacing;
    for _ in 0..rng.random_range(1..=2) {
        let state = sim.state();
        let k = rng.random_range(0..mesh.len());
        if rng.random_bool(0.5) {
            let height = rng.random_range(0.1..0.4);
            drop_from(&mut sim, k, height)?;
        } else {
            let p = state.positions[k];
            let angle: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let len = rng.random_range(0.05..0.5) * side;
            let place = Point3::new(p.x + len * angle.cos(), p.y + len * angle.sin(), 0.0);
            let a = PickPlace::one_arm(
                goals::clamp_to_workspace(p, params),
                goals::clamp_to_workspace(place, params),
            );
            sim.pick_place(&a)?;
        }
    }
    Ok(sim.state())
}

/// The observation of `state` as a `corr` dataset sees it: the camera's visible cloud (or every
/// particle when `complete`), resampled to `n` points with `seed`.
pub fn observe_cloud(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    state: &ClothState,
    complete: bool,
    n: usize,
    seed: u64,
) -> Result<VisiblePointCloud, TaskError> {
    let cloud = if complete {
        VisiblePointCloud::from_particles(&state.positions, &vec![true; state.positions.len()])?
    } else {
        let options = ObserveOptions { source: CloudSource::Pixels, ..ObserveOptions::default() };
        observe(camera, mesh, state, &options)?.cloud
    };
    if cloud.is_empty() {
        return Err(TaskError::Empty { what: "visible cloud (the camera sees no cloth)" });
    }
    Ok(cloud.resample(n, seed)?)
}

/// The goal cloud a network is given: `m` of the goal's particles by farthest point sampling
/// (every particle, repeated as needed, when `m` is at least their number).
pub fn goal_cloud(
    goal: &[Point3<f32>],
    m: usize,
    seed: u64,
) -> Result<Vec<Point3<f32>>, TaskError> {
    let all = VisiblePointCloud::from_particles(goal, &vec![true; goal.len()])?;
    if all.is_empty() {
        return Err(TaskError::Empty { what: "goal cloud" });
    }
    Ok(all.resample(m, seed)?.points)
}

/// Pair `index` of a `corr` dataset: a pure function of the spec and the index.
pub fn make_pair(spec: &DatasetSpec, index: usize) -> Result<CorrPair, TaskError> {
    let corr = spec.corr.ok_or_else(|| TaskError::InvalidDataset {
        problem: "a corr dataset needs its correspondence settings (goals, points)".into(),
    })?;
    let towel = &spec.towel;
    let params = &spec.params;
    let mesh = towel.mesh()?;
    let mut rng = goals::rng(spec.seed, index as u64);
    let family = match corr.goals {
        CorrGoals::SingleStep => PairFamily::SingleStep,
        CorrGoals::Crumpled => PairFamily::Crumpled,
        CorrGoals::Mixed if rng.random_bool(0.5) => PairFamily::SingleStep,
        CorrGoals::Mixed => PairFamily::Crumpled,
    };
    let mut pick_index = [-1; 2];
    let mut place_positions = [[0.0; 3]; 2];
    let (obs_state, goal_state) = match family {
        PairFamily::SingleStep => {
            let start = spec.generator.start(towel, params, &mut rng)?;
            let (action, picked) = spec.generator.action(&mesh, &start, params, &mut rng);
            for (k, (arm, &p)) in action.arms.iter().zip(&picked).enumerate() {
                pick_index[k] = p as i32;
                place_positions[k] = [arm.place.x, arm.place.y, arm.place.z];
            }
            let goal = goals::apply_actions(towel, params, &start, &[action])?;
            (start, goal)
        }
        PairFamily::Crumpled => {
            let start = scene::crumple(towel, params, rng.random())?;
            let goal = crumpled_goal(&mesh, towel.mass, params, &start, &mut rng)?;
            (start, goal)
        }
    };
    let camera = PinholeCamera::fabricflownet();
    let seed = resample_seed(spec.seed, index);
    let cloud = observe_cloud(&camera, &mesh, &obs_state, corr.complete, corr.points, seed)?;
    let flow = cloud
        .particle
        .iter()
        .zip(&cloud.points)
        .map(|(&k, p)| goal_state.positions[k as usize] - p)
        .collect();
    Ok(CorrPair {
        obs_state,
        goal_state,
        points: cloud.points,
        particle: cloud.particle,
        flow,
        family,
        pick_index,
        place_positions,
    })
}

/// The keys of a corr shard, as [`write_corr_shard`] writes them.
pub(crate) const PAIR_KEYS: [&str; 12] = [
    "obs_points",
    "obs_particle",
    "flow",
    "goal_points",
    "obs_positions",
    "family",
    "pick_index",
    "place_positions",
    "sample_index",
    "rows",
    "cols",
    "points",
];

/// Writes pairs `first ..` as a shard file, atomically.
pub(crate) fn write_corr_shard(
    path: &Path,
    mesh: &ClothMesh,
    first: usize,
    pairs: &[CorrPair],
) -> Result<(), TaskError> {
    let b = pairs.len();
    let n = pairs.first().map_or(0, |p| p.points.len());
    let p = mesh.len();
    let obs_points = Array3::from_shape_fn((b, n, 3), |(s, i, a)| pairs[s].points[i][a]);
    let particle = Array2::from_shape_fn((b, n), |(s, i)| pairs[s].particle[i] as i32);
    let flow = Array3::from_shape_fn((b, n, 3), |(s, i, a)| pairs[s].flow[i][a]);
    let goal = Array3::from_shape_fn((b, p, 3), |(s, i, a)| pairs[s].goal_state.positions[i][a]);
    let obs = Array3::from_shape_fn((b, p, 3), |(s, i, a)| pairs[s].obs_state.positions[i][a]);
    let family: Array1<i32> =
        pairs.iter().map(|q| i32::from(q.family == PairFamily::Crumpled)).collect();
    let picks = Array2::from_shape_fn((b, 2), |(s, k)| pairs[s].pick_index[k]);
    let places = Array3::from_shape_fn((b, 2, 3), |(s, k, a)| pairs[s].place_positions[k][a]);
    let index: Array1<i64> = (first..first + b).map(|i| i as i64).collect();
    let scalar = |v: usize| Array0::from_elem((), v as i32);
    clothcorr_io::write_npz_atomic(path, |npz| {
        npz.add("obs_points", &obs_points)?;
        npz.add("obs_particle", &particle)?;
        npz.add("flow", &flow)?;
        npz.add("goal_points", &goal)?;
        npz.add("obs_positions", &obs)?;
        npz.add("family", &family)?;
        npz.add("pick_index", &picks)?;
        npz.add("place_positions", &places)?;
        npz.add("sample_index", &index)?;
        npz.add("rows", &scalar(mesh.rows))?;
        npz.add("cols", &scalar(mesh.cols))?;
        npz.add("points", &scalar(n))
    })
    .map_err(|e| TaskError::io("write", path, e))
}

/// One pair read back from a shard: flat `f32` arrays, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrSample {
    /// The observation's points, m, `N × 3`.
    pub obs: Vec<f32>,
    /// The label flow per point, m, `N × 3`.
    pub flow: Vec<f32>,
    /// The particle of each point (privileged: labels and checks only).
    pub particle: Vec<u32>,
    /// The complete goal cloud (every particle), m, `P × 3`.
    pub goal: Vec<f32>,
    /// The full observed state, m, `P × 3` (privileged).
    pub obs_positions: Vec<f32>,
    /// The family the pair was drawn from.
    pub family: PairFamily,
    /// The picked particle of each arm of a single-step goal's action (none for crumpled).
    pub picks: Vec<usize>,
    /// Where each of those arms placed, m.
    pub places: Vec<[f32; 3]>,
    /// The pair's index in the dataset.
    pub sample_index: i64,
}

impl CorrSample {
    /// Number of observed points N.
    pub fn len(&self) -> usize {
        self.obs.len() / 3
    }

    /// Whether the observation has no points (never, for a sample read by [`CorrData::load`]).
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// The observation as points.
    pub fn obs_points(&self) -> Vec<Point3<f32>> {
        points_of(&self.obs)
    }

    /// The complete goal cloud as points.
    pub fn goal_points(&self) -> Vec<Point3<f32>> {
        points_of(&self.goal)
    }
}

/// `[x, y, z, x, …]` as points.
pub fn points_of(flat: &[f32]) -> Vec<Point3<f32>> {
    flat.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect()
}

/// A `corr` dataset folder in memory.
#[derive(Debug, Clone)]
pub struct CorrData {
    /// The folder it was read from.
    pub dir: PathBuf,
    /// Its manifest.
    pub spec: DatasetSpec,
    /// Its correspondence settings.
    pub corr: CorrSpec,
    /// The towel's mesh (for the label checks and pictures; never a network input).
    pub mesh: ClothMesh,
    /// The pairs read, in index order (at least one).
    pub samples: Vec<CorrSample>,
}

impl CorrData {
    /// Reads `dir/manifest.json` and its shards (at most `limit` pairs).
    pub fn load(dir: &Path, limit: Option<usize>) -> Result<Self, TaskError> {
        let bad = |path: &Path, problem: String| TaskError::Data { path: path.to_owned(), problem };
        let manifest = dir.join("manifest.json");
        let text = std::fs::read_to_string(&manifest).map_err(|e| {
            bad(
                &manifest,
                format!(
                    "{e}; make the pairs with `clothcorr gen --kind corr --goals single-step \
                     --points 400 --count 4000 --out {}`",
                    dir.display()
                ),
            )
        })?;
        let spec: DatasetSpec =
            serde_json::from_str(&text).map_err(|e| bad(&manifest, e.to_string()))?;
        let corr = match (spec.kind, spec.corr) {
            (DatasetKind::Corr, Some(corr)) => corr,
            (kind, _) => {
                return Err(bad(
                    &manifest,
                    format!(
                        "holds {kind:?} samples, not correspondence pairs; pass a folder made \
                         by `clothcorr gen --kind corr`"
                    ),
                ));
            }
        };
        let mesh = spec.towel.mesh().map_err(|e| bad(&manifest, e.to_string()))?;
        let limit = limit.unwrap_or(usize::MAX);
        let mut samples = Vec::new();
        for path in crate::dataset::shard_files(dir)? {
            if samples.len() >= limit {
                break;
            }
            read_corr_shard(&path, mesh.len(), corr.points, &mut samples)?;
        }
        samples.truncate(limit);
        if samples.is_empty() {
            return Err(bad(
                dir,
                "holds no complete shard yet; wait for `clothcorr gen` or point at another folder"
                    .into(),
            ));
        }
        Ok(Self { dir: dir.to_owned(), spec, corr, mesh, samples })
    }

    /// Splits off the last `fraction` of pairs (at least one, leaving one) for validation:
    /// `(train, validation)` index ranges. The generator draws pairs independently, so the tail
    /// is as good a held-out set as any.
    pub fn split(&self, fraction: f32) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let n = self.samples.len();
        let val =
            ((n as f32 * fraction).round() as usize).clamp(usize::from(n > 1), n.saturating_sub(1));
        (0..n - val, n - val..n)
    }
}

fn read_corr_shard(
    path: &Path,
    particles: usize,
    n: usize,
    out: &mut Vec<CorrSample>,
) -> Result<(), TaskError> {
    let bad = |problem: String| TaskError::Data { path: path.to_owned(), problem };
    let mut npz = clothcorr_io::open_npz(path).map_err(|e| bad(e.problem()))?;
    macro_rules! read {
        ($name:literal) => {
            npz.by_name($name).map_err(|e| bad(format!("{}: {e}", $name)))?
        };
    }
    let obs: Array3<f32> = read!("obs_points");
    let particle: Array2<i32> = read!("obs_particle");
    let flow: Array3<f32> = read!("flow");
    let goal: Array3<f32> = read!("goal_points");
    let obs_positions: Array3<f32> = read!("obs_positions");
    let family: Array1<i32> = read!("family");
    let picks: Array2<i32> = read!("pick_index");
    let places: Array3<f32> = read!("place_positions");
    let index: Array1<i64> = read!("sample_index");
    let b = obs.shape()[0];
    if obs.shape() != [b, n, 3]
        || flow.shape() != [b, n, 3]
        || particle.shape() != [b, n]
        || goal.shape() != [b, particles, 3]
        || obs_positions.shape() != [b, particles, 3]
        || family.len() != b
        || picks.shape() != [b, 2]
        || places.shape() != [b, 2, 3]
        || index.len() != b
    {
        return Err(bad(format!(
            "shapes obs_points {:?}, flow {:?}, obs_particle {:?}, goal_points {:?} do not fit \
             N = {n} points and {particles} particles (the manifest's)",
            obs.shape(),
            flow.shape(),
            particle.shape(),
            goal.shape()
        )));
    }
    let row = |a: &Array3<f32>, s: usize| -> Vec<f32> {
        a.slice(ndarray::s![s, .., ..]).iter().copied().collect()
    };
    for s in 0..b {
        let (o, f, g, op) = (row(&obs, s), row(&flow, s), row(&goal, s), row(&obs_positions, s));
        if [&o, &f, &g, &op].iter().any(|v| v.iter().any(|x| !x.is_finite())) {
            return Err(bad(format!("pair {s} holds a non-finite coordinate")));
        }
        let mut ks = Vec::with_capacity(n);
        for &k in particle.row(s) {
            if k < 0 || k as usize >= particles {
                return Err(bad(format!(
                    "pair {s}: particle {k} is out of range for {particles} particles"
                )));
            }
            ks.push(k as u32);
        }
        let family = match family[s] {
            0 => PairFamily::SingleStep,
            1 => PairFamily::Crumpled,
            other => return Err(bad(format!("pair {s}: family {other} is not 0 or 1"))),
        };
        let (mut p, mut q) = (Vec::new(), Vec::new());
        for (arm, &k) in picks.row(s).iter().enumerate() {
            if k >= 0 {
                if k as usize >= particles {
                    return Err(bad(format!("pair {s}: pick {k} is out of range")));
                }
                p.push(k as usize);
                q.push([places[[s, arm, 0]], places[[s, arm, 1]], places[[s, arm, 2]]]);
            }
        }
        out.push(CorrSample {
            obs: o,
            flow: f,
            particle: ks,
            goal: g,
            obs_positions: op,
            family,
            picks: p,
            places: q,
            sample_index: index[s],
        });
    }
    Ok(())
}
