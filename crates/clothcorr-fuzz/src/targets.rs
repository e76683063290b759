//! The readers under test, each with a seed corpus of valid files clothcorr writes itself.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use clothcorr_nets::models::{PickNet3d, PickNet3dConfig};
use clothcorr_nets::weights::{load_model, save_model};
use clothcorr_policies::ffan::bank::PickBank;
use clothcorr_policies::hac::HacObservation;
use clothcorr_rl::{ReplayBuffer, Transition};
use clothcorr_sim::{ClothSim, PickPlace, SimParams, TowelParams, load_state_npz, save_state_npz};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec, ShardSelection, generate_dataset};
use clothcorr_tasks::{
    CorrData, CorrGoals, CorrSpec, FoldData, FoldGenerator, SuiteSpec, generate_suite, read_suite,
    save_suite, suite_spec,
};
use clothcorr_tasks::{GOALS_FILE, load_goals_dir};
use clothcorr_vision::{
    DepthMap, PinholeCamera, PlyEncoding, read_depth_png, read_ply, read_points_npy,
    write_depth_png, write_ply,
};
use nalgebra::Point3;
use serde::Serialize;

use crate::FuzzError;

/// One reader of clothcorr's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// State files: `clothcorr_sim::load_state_npz`.
    State,
    /// Fold datasets: `FoldData::load` (manifest.json and a shard).
    FoldData,
    /// Correspondence datasets: `CorrData::load` (manifest.json and a shard).
    CorrData,
    /// Suite caches: `read_suite` (index.json and the case files).
    Suite,
    /// Network weights: `load_model::<PickNet3d>` (safetensors with the config in its header).
    Weights,
    /// FFAN's pick bank: `PickBank::load`.
    PickBank,
    /// HAC-Cloth's replay buffer: `ReplayBuffer::load`.
    Replay,
    /// Policy configuration files: `config::resolve("FILE.toml")`.
    PolicyConfig,
    /// Camera files: `PinholeCamera::from_json`.
    Camera,
    /// Real clouds as ASCII PLY: `clothcorr_vision::read_ply`.
    PlyAscii,
    /// Real clouds as binary little-endian PLY (with colour): `read_ply`.
    PlyBinary,
    /// Real clouds as `.npy` (N, 3): `read_points_npy`.
    PointsNpy,
    /// Depth images as 16-bit PNG in mm: `read_depth_png`.
    DepthPng,
    /// Goals folders: `load_goals_dir` (goals.toml and a case's state files).
    GoalsDir,
}

/// Every target, in report order.
pub const TARGETS: [Target; 14] = [
    Target::State,
    Target::FoldData,
    Target::CorrData,
    Target::Suite,
    Target::Weights,
    Target::PickBank,
    Target::Replay,
    Target::PolicyConfig,
    Target::Camera,
    Target::PlyAscii,
    Target::PlyBinary,
    Target::PointsNpy,
    Target::DepthPng,
    Target::GoalsDir,
];

/// A target's seed files in a work folder: their paths and pristine bytes.
pub struct Corpus {
    /// The target.
    pub target: Target,
    /// The work folder (removed when dropped).
    pub dir: tempfile::TempDir,
    /// The files a mutation may change, with their valid bytes.
    pub files: Vec<(PathBuf, Vec<u8>)>,
}

/// A small towel: corpus files stay a few kilobytes, so an execution takes microseconds.
const TOWEL: TowelParams = TowelParams { rows: 8, cols: 8, spacing: 0.00625, mass: 0.0054 };

fn corpus_err(target: &'static str) -> impl Fn(String) -> FuzzError {
    move |problem| FuzzError::Corpus { target, problem }
}

fn err_string<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// The suite the suite target reads: `fold-aligned`'s recipe with one case.
fn suite_of_one() -> Result<SuiteSpec, String> {
    Ok(SuiteSpec { count: 1, ..*suite_spec("fold-aligned").map_err(err_string)? })
}

fn folded_state() -> Result<(clothcorr_sim::ClothMesh, clothcorr_sim::ClothState), String> {
    let mut sim = ClothSim::flat(&TOWEL, SimParams::default()).map_err(err_string)?;
    let s = sim.state();
    let (a, b) = (s.positions[0], s.positions[TOWEL.rows * TOWEL.cols - 1]);
    sim.pick_place(&PickPlace::one_arm(a, Point3::new(b.x, b.y, 0.0))).map_err(err_string)?;
    Ok((sim.mesh().clone(), sim.state()))
}

fn dataset(dir: &Path, kind: DatasetKind) -> Result<Vec<PathBuf>, String> {
    let mut spec = DatasetSpec::new(kind, 2, 11);
    spec.towel = TOWEL;
    spec.shard_size = 2;
    if kind == DatasetKind::Corr {
        spec.generator = FoldGenerator::Wide;
        spec.corr = Some(CorrSpec { goals: CorrGoals::SingleStep, complete: false, points: 48 });
    }
    generate_dataset(dir, &spec, ShardSelection::default(), None, &|| {}).map_err(err_string)?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(err_string)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    Ok(files)
}

fn tiny_picknet() -> PickNet3dConfig {
    PickNet3dConfig::picknet1()
        .with_gat_layers(1)
        .with_heads(1)
        .with_head_channels(4)
        .with_mlp_hidden(4)
}

fn observation(rng_seed: u32, points: usize) -> HacObservation {
    let positions: Vec<Point3<f32>> =
        (0..points).map(|k| Point3::new(k as f32 * 0.01, rng_seed as f32 * 0.01, 0.0)).collect();
    let channels = 3;
    let features = (0..points * channels).map(|k| (k % 7) as f32 * 0.1).collect();
    HacObservation { positions, features, pickable: points, channels }
}

impl Target {
    /// The target's name as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::State => "state",
            Self::FoldData => "fold-data",
            Self::CorrData => "corr-data",
            Self::Suite => "suite",
            Self::Weights => "weights",
            Self::PickBank => "pick-bank",
            Self::Replay => "replay",
            Self::PolicyConfig => "policy-config",
            Self::Camera => "camera",
            Self::PlyAscii => "ply-ascii",
            Self::PlyBinary => "ply-binary",
            Self::PointsNpy => "points-npy",
            Self::DepthPng => "depth-png",
            Self::GoalsDir => "goals-dir",
        }
    }

    /// Writes the target's seed files (valid ones, made by clothcorr) into a fresh folder.
    pub fn corpus(self) -> Result<Corpus, FuzzError> {
        let name = self.name();
        let bad = corpus_err(name);
        // A RAM-backed folder where there is one: executions rewrite a file each.
        let shm = Path::new("/dev/shm");
        let dir = if shm.is_dir() { tempfile::tempdir_in(shm) } else { tempfile::tempdir() }
            .map_err(|e| bad(e.to_string()))?;
        let root = dir.path().to_owned();
        let paths: Vec<PathBuf> = (|| -> Result<Vec<PathBuf>, String> {
            Ok(match self {
                Self::State => {
                    let (mesh, state) = folded_state()?;
                    let path = root.join("state.npz");
                    save_state_npz(&path, &mesh, &state).map_err(err_string)?;
                    vec![path]
                }
                Self::FoldData => dataset(&root.join("fold"), DatasetKind::Fold)?,
                Self::CorrData => dataset(&root.join("corr"), DatasetKind::Corr)?,
                Self::Suite => {
                    let spec = suite_of_one()?;
                    let suite = generate_suite(&spec, &TOWEL, &SimParams::default(), None)
                        .map_err(err_string)?;
                    let dir = root.join("suite");
                    save_suite(&dir, &suite).map_err(err_string)?;
                    vec![
                        dir.join("index.json"),
                        dir.join("000_start.npz"),
                        dir.join("000_goal.npz"),
                    ]
                }
                Self::Weights => {
                    let config = tiny_picknet();
                    let net = config.init_seeded(&Device::default(), 1).map_err(err_string)?;
                    let path = root.join("picknet1.safetensors");
                    save_model(&net, &config, &path).map_err(err_string)?;
                    vec![path]
                }
                Self::PickBank => {
                    let (mesh, state) = folded_state()?;
                    let flat = clothcorr_sim::ClothState::flat(&mesh, 0.00625);
                    let mut bank = PickBank::new(&mesh, 4);
                    bank.push(&flat.positions, &state.positions, &[0], &[[0.02, 0.02, 0.0]])
                        .map_err(err_string)?;
                    bank.push(&flat.positions, &state.positions, &[3, 60], &[[0.0; 3], [0.01; 3]])
                        .map_err(err_string)?;
                    let path = root.join("pick_bank.npz");
                    bank.save(&path).map_err(err_string)?;
                    vec![path]
                }
                Self::Replay => {
                    let mut replay = ReplayBuffer::new(4).map_err(err_string)?;
                    for k in 0..3u32 {
                        replay
                            .push(Transition {
                                obs: observation(k, 6),
                                pick: k as usize,
                                motion: [0.1, -0.2, 0.3],
                                reward: k as f32,
                                done: k == 2,
                                next: observation(k + 1, 5),
                                demo: k == 0,
                            })
                            .map_err(err_string)?;
                    }
                    let path = root.join("replay.npz");
                    replay.save(&path).map_err(err_string)?;
                    vec![path]
                }
                Self::PolicyConfig => {
                    let path = root.join("policy.toml");
                    let text = "preset = \"ffan-best\"\nsnap = 40\niters = 2\n";
                    std::fs::write(&path, text).map_err(err_string)?;
                    vec![path]
                }
                Self::Camera => {
                    let path = root.join("camera.json");
                    let file = PinholeCamera::fabricflownet().to_file();
                    let text = serde_json::to_string_pretty(&file).map_err(err_string)?;
                    std::fs::write(&path, text).map_err(err_string)?;
                    vec![path]
                }
                Self::PlyAscii | Self::PlyBinary | Self::PointsNpy => {
                    let (_, state) = folded_state()?;
                    let points = &state.positions[..20];
                    let path = match self {
                        Self::PlyAscii => {
                            let path = root.join("cloud.ply");
                            write_ply(&path, points, None, PlyEncoding::Ascii)
                                .map_err(err_string)?;
                            path
                        }
                        Self::PlyBinary => {
                            let path = root.join("cloud.ply");
                            let colours: Vec<[u8; 3]> =
                                (0..points.len()).map(|k| [k as u8, 9, 200]).collect();
                            write_ply(&path, points, Some(&colours), PlyEncoding::BinaryLittleEndian)
                                .map_err(err_string)?;
                            path
                        }
                        _ => {
                            let path = root.join("cloud.npy");
                            let flat: Vec<f32> =
                                points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
                            let a = ndarray::Array2::from_shape_vec((points.len(), 3), flat)
                                .map_err(err_string)?;
                            ndarray_npy::write_npy(&path, &a).map_err(err_string)?;
                            path
                        }
                    };
                    vec![path]
                }
                Self::DepthPng => {
                    let path = root.join("depth.png");
                    let depth = DepthMap {
                        width: 6,
                        height: 4,
                        depth: (0..24).map(|k| if k % 5 == 0 { 0.0 } else { 0.6 + k as f32 * 1e-3 }).collect(),
                    };
                    write_depth_png(&path, &depth).map_err(err_string)?;
                    vec![path]
                }
                Self::GoalsDir => {
                    let (mesh, state) = folded_state()?;
                    let dir = root.join("goals");
                    std::fs::create_dir_all(&dir).map_err(err_string)?;
                    let toml = format!(
                        "horizon = 2\njudged_on = \"symmetric\"\n[towel]\nrows = {}\ncols = {}\nspacing = {}\nmass = {}\n[[cases]]\nid = \"a\"\ngoal_rotation_deg = 5.0\n",
                        TOWEL.rows, TOWEL.cols, TOWEL.spacing, TOWEL.mass
                    );
                    std::fs::write(dir.join(GOALS_FILE), toml).map_err(err_string)?;
                    let flat = clothcorr_sim::ClothState::flat(&mesh, 0.00625);
                    save_state_npz(&dir.join("a_start.npz"), &mesh, &flat).map_err(err_string)?;
                    save_state_npz(&dir.join("a_goal.npz"), &mesh, &state).map_err(err_string)?;
                    vec![dir.join(GOALS_FILE), dir.join("a_start.npz"), dir.join("a_goal.npz")]
                }
            })
        })()
        .map_err(&bad)?;
        let mut files = Vec::with_capacity(paths.len());
        for path in paths {
            let bytes =
                std::fs::read(&path).map_err(|e| bad(format!("{}: {e}", path.display())))?;
            files.push((path, bytes));
        }
        let corpus = Corpus { target: self, dir, files };
        // The seed files must load: a fuzzer whose seeds are refused tests only the first check.
        corpus.read().map_err(|e| bad(format!("a seed file does not load: {e}")))?;
        Ok(corpus)
    }
}

impl Corpus {
    /// Runs the target's reader on the files as they are now: `Ok` when it accepts them,
    /// `Err` with its message when it refuses them (both are fine; a panic is not).
    pub fn read(&self) -> Result<(), String> {
        let first = &self.files[0].0;
        match self.target {
            Target::State => load_state_npz(first).map(|_| ()).map_err(err_string),
            Target::FoldData => FoldData::load(parent(first), None).map(|_| ()).map_err(err_string),
            Target::CorrData => CorrData::load(parent(first), None).map(|_| ()).map_err(err_string),
            Target::Suite => {
                let spec = suite_of_one()?;
                read_suite(parent(first), &spec, &TOWEL, &SimParams::default())
                    .map(|_| ())
                    .map_err(err_string)
            }
            Target::Weights => {
                load_model::<PickNet3d>(first, &Device::default()).map(|_| ()).map_err(err_string)
            }
            Target::PickBank => PickBank::load(first).map(|_| ()).map_err(err_string),
            Target::Replay => ReplayBuffer::load(first).map(|_| ()).map_err(err_string),
            Target::PolicyConfig => {
                let name = first.to_string_lossy().into_owned();
                clothcorr_policies::config::resolve(&name, &[]).map(|_| ()).map_err(err_string)
            }
            Target::Camera => {
                let text = std::fs::read_to_string(first).map_err(err_string)?;
                PinholeCamera::from_json(&text).map(|_| ()).map_err(err_string)
            }
            Target::PlyAscii | Target::PlyBinary => read_ply(first).map(|_| ()).map_err(err_string),
            Target::PointsNpy => read_points_npy(first).map(|_| ()).map_err(err_string),
            Target::DepthPng => read_depth_png(first).map(|_| ()).map_err(err_string),
            Target::GoalsDir => load_goals_dir(parent(first)).map(|_| ()).map_err(err_string),
        }
    }

    /// The pristine bytes of each file.
    pub fn pristine(&self) -> Vec<Vec<u8>> {
        self.files.iter().map(|(_, b)| b.clone()).collect()
    }

    /// Writes `bytes` over file `which`.
    pub fn put(&self, which: usize, bytes: &[u8]) -> Result<(), FuzzError> {
        let path = &self.files[which].0;
        std::fs::write(path, bytes).map_err(|source| FuzzError::Io {
            action: "write",
            path: path.clone(),
            source,
        })
    }

    /// Restores file `which` to its pristine bytes.
    pub fn restore(&self, which: usize) -> Result<(), FuzzError> {
        self.put(which, &self.files[which].1.clone())
    }
}

fn parent(path: &Path) -> &Path {
    path.parent().unwrap_or(Path::new("."))
}
