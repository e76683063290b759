//! Fold samples read from `clothcorr gen --kind fold` shards (format: `clothcorr_tasks::dataset`).

use std::path::{Path, PathBuf};

use clothcorr_sim::ClothMesh;
use clothcorr_tasks::dataset::DatasetSpec;
use ndarray::{Array1, Array2, Array3};
use ndarray_npy::NpzReader;

use super::TrainError;

/// One (observation, goal, action) sample: full particle clouds of the same towel.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldSample {
    /// Observed particle positions, m, `N × 3` flattened.
    pub obs: Vec<f32>,
    /// Goal particle positions, m, `N × 3` flattened.
    pub goal: Vec<f32>,
    /// The picked particle of each arm used (one or two).
    pub picks: Vec<usize>,
    /// The index the generator gave the sample.
    pub sample_index: i64,
}

impl FoldSample {
    /// Ground-truth flow `goal − obs`, `N × 3` flattened.
    pub fn flow(&self) -> Vec<f32> {
        self.obs.iter().zip(&self.goal).map(|(o, g)| g - o).collect()
    }
}

/// A dataset folder in memory: its spec, the towel's mesh and every sample, in index order.
#[derive(Debug, Clone)]
pub struct FoldData {
    pub dir: PathBuf,
    pub spec: DatasetSpec,
    pub mesh: ClothMesh,
    pub samples: Vec<FoldSample>,
}

impl FoldData {
    /// Reads `dir/manifest.json` and every `shard_*.npz` in it (at most `limit` samples).
    pub fn load(dir: &Path, limit: Option<usize>) -> Result<Self, TrainError> {
        let manifest = dir.join("manifest.json");
        let text = std::fs::read_to_string(&manifest).map_err(|e| TrainError::Data {
            path: manifest.clone(),
            problem: format!(
                "{e}; make the dataset with `clothcorr gen --kind fold --out {}`",
                dir.display()
            ),
        })?;
        let spec: DatasetSpec = serde_json::from_str(&text)
            .map_err(|e| TrainError::Data { path: manifest.clone(), problem: e.to_string() })?;
        let mesh = spec
            .towel
            .mesh()
            .map_err(|e| TrainError::Data { path: manifest.clone(), problem: e.to_string() })?;
        let mut shards: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| TrainError::Data { path: dir.to_owned(), problem: e.to_string() })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("shard_") && n.ends_with(".npz"))
            })
            .collect();
        shards.sort();
        let limit = limit.unwrap_or(usize::MAX);
        let mut samples = Vec::new();
        for path in &shards {
            if samples.len() >= limit {
                break;
            }
            read_shard(path, mesh.len(), &mut samples)?;
        }
        samples.truncate(limit);
        if samples.is_empty() {
            return Err(TrainError::Data {
                path: dir.to_owned(),
                problem: "holds no complete shard yet; wait for `clothcorr gen` or point at another folder".into(),
            });
        }
        Ok(Self { dir: dir.to_owned(), spec, mesh, samples })
    }

    /// Splits off the last `fraction` of samples (at least one, and leaving one) for
    /// validation: `(train, validation)` index ranges.
    pub fn split(&self, fraction: f32) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let n = self.samples.len();
        let val =
            ((n as f32 * fraction).round() as usize).clamp(usize::from(n > 1), n.saturating_sub(1));
        (0..n - val, n - val..n)
    }
}

fn read_shard(path: &Path, n: usize, out: &mut Vec<FoldSample>) -> Result<(), TrainError> {
    let bad = |problem: String| TrainError::Data { path: path.to_owned(), problem };
    let file = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut npz = NpzReader::new(file).map_err(|e| bad(e.to_string()))?;
    let obs: Array3<f32> =
        npz.by_name("obs_positions").map_err(|e| bad(format!("obs_positions: {e}")))?;
    let goal: Array3<f32> =
        npz.by_name("goal_positions").map_err(|e| bad(format!("goal_positions: {e}")))?;
    let picks: Array2<i32> =
        npz.by_name("pick_index").map_err(|e| bad(format!("pick_index: {e}")))?;
    let index: Array1<i64> =
        npz.by_name("sample_index").map_err(|e| bad(format!("sample_index: {e}")))?;
    let b = obs.shape()[0];
    if obs.shape() != [b, n, 3]
        || goal.shape() != [b, n, 3]
        || picks.shape() != [b, 2]
        || index.len() != b
    {
        return Err(bad(format!(
            "shapes obs {:?}, goal {:?}, pick_index {:?}, sample_index {:?} do not fit {n} particles",
            obs.shape(),
            goal.shape(),
            picks.shape(),
            index.shape()
        )));
    }
    for s in 0..b {
        let o: Vec<f32> = obs.slice(ndarray::s![s, .., ..]).iter().copied().collect();
        let g: Vec<f32> = goal.slice(ndarray::s![s, .., ..]).iter().copied().collect();
        if let Some(k) = o.iter().chain(&g).position(|v| !v.is_finite()) {
            return Err(bad(format!("sample {s} has a non-finite coordinate (value {k})")));
        }
        let mut p = Vec::new();
        for &k in picks.row(s) {
            if k >= 0 {
                let k = k as usize;
                if k >= n {
                    return Err(bad(format!(
                        "sample {s}: pick index {k} is out of range for {n} particles"
                    )));
                }
                p.push(k);
            }
        }
        out.push(FoldSample { obs: o, goal: g, picks: p, sample_index: index[s] });
    }
    Ok(())
}
