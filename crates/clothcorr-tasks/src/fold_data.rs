//! Fold samples read back from `clothcorr gen --kind fold` shards (written by [`crate::dataset`]):
//! what FFAN's training loops and its pick bank learn from.

use std::path::{Path, PathBuf};

use crate::dataset::DatasetSpec;
use clothcorr_sim::ClothMesh;
use nalgebra::{Matrix2, Vector2, Vector3};
use ndarray::{Array1, Array2, Array3};

use crate::TaskError;

/// One (observation, goal, action) sample: full particle clouds of the same towel.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldSample {
    /// Observed particle positions, m, `N × 3` flattened.
    pub obs: Vec<f32>,
    /// Goal particle positions, m, `N × 3` flattened.
    pub goal: Vec<f32>,
    /// The picked particle of each arm used (one or two).
    pub picks: Vec<usize>,
    /// Where each of those arms placed, m (as many as `picks`).
    pub places: Vec<[f32; 3]>,
    /// The index the generator gave the sample.
    pub sample_index: i64,
    /// The flow the pick nets are trained on, `N × 3` flattened: `None` for the ground truth
    /// (the thesis), or a flow network's estimate (`clothcorr train picknet --flow-net`).
    pub pick_flow: Option<Vec<f32>>,
}

impl FoldSample {
    /// Ground-truth flow `goal − obs`, `N × 3` flattened.
    pub fn flow(&self) -> Vec<f32> {
        self.obs.iter().zip(&self.goal).map(|(o, g)| g - o).collect()
    }

    /// The flow the pick nets see: [`FoldSample::pick_flow`], else the ground truth.
    pub fn pick_input_flow(&self) -> Vec<f32> {
        self.pick_flow.clone().unwrap_or_else(|| self.flow())
    }

    /// The flow to the goal with its particles relabelled by `perm` (one of
    /// `clothcorr_tasks::metrics::grid_symmetries`): `goal[perm[k]] − obs[k]`. When the
    /// observation is a mirror or turn of itself under `perm` (see
    /// [`FoldSample::symmetries_of_obs`]), this flow reaches the same goal point set as
    /// [`FoldSample::flow`] (a turned goal is then a fold of another corner): nothing in the two
    /// clouds or the mesh graph tells the two apart.
    pub fn flow_relabelled(&self, perm: &[u32]) -> Vec<f32> {
        let mut flow = Vec::with_capacity(self.obs.len());
        for (k, &src) in perm.iter().enumerate() {
            let (o, g) = (&self.obs[3 * k..3 * k + 3], &self.goal[3 * src as usize..][..3]);
            flow.extend([g[0] - o[0], g[1] - o[1], g[2] - o[2]]);
        }
        flow
    }

    /// Indices into `symmetries` of the relabellings under which the observation is a mirror or
    /// turn of itself about the vertical: particle `perm[k]` lies within `tolerance_m` of the
    /// image of particle k under one orthogonal map of the xy plane about the centroid (z kept).
    /// The physics is the same under such a map, so a goal of this observation can be reached
    /// along either labelling. The flat towel has all of them; a folded one the identity only,
    /// which is always listed (index 0).
    pub fn symmetries_of_obs(&self, symmetries: &[Vec<u32>], tolerance_m: f32) -> Vec<usize> {
        let n = self.obs.len() / 3;
        let point =
            |k: usize| Vector3::new(self.obs[3 * k], self.obs[3 * k + 1], self.obs[3 * k + 2]);
        let centroid = (0..n).map(point).sum::<Vector3<f32>>() / n.max(1) as f32;
        let invariant = |perm: &[u32]| {
            // Procrustes in the plane with reflections allowed: S = U Vᵀ of Σ b aᵀ.
            let mut cross = Matrix2::<f32>::zeros();
            for (k, &src) in perm.iter().enumerate() {
                let (a, b) = (point(k) - centroid, point(src as usize) - centroid);
                cross += Vector2::new(b.x, b.y) * Vector2::new(a.x, a.y).transpose();
            }
            let svd = cross.svd(true, true);
            let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return false };
            let map = u * v_t;
            perm.iter().enumerate().all(|(k, &src)| {
                let (a, b) = (point(k) - centroid, point(src as usize) - centroid);
                let image = map * Vector2::new(a.x, a.y);
                (Vector3::new(image.x, image.y, a.z) - b).norm() <= tolerance_m
            })
        };
        let mut valid = vec![0];
        valid.extend((1..symmetries.len()).filter(|&s| invariant(&symmetries[s])));
        valid
    }
}

/// A dataset folder in memory: its spec, the towel's mesh and every sample, in index order.
#[derive(Debug, Clone)]
pub struct FoldData {
    /// The dataset folder it was read from.
    pub dir: PathBuf,
    /// The settings in its `manifest.json`.
    pub spec: DatasetSpec,
    /// The towel's mesh.
    pub mesh: ClothMesh,
    /// The samples read, in index order (at least one).
    pub samples: Vec<FoldSample>,
}

impl FoldData {
    /// Reads `dir/manifest.json` and every `shard_*.npz` in it (at most `limit` samples).
    pub fn load(dir: &Path, limit: Option<usize>) -> Result<Self, TaskError> {
        let manifest = dir.join("manifest.json");
        let text = std::fs::read_to_string(&manifest).map_err(|e| TaskError::Data {
            path: manifest.clone(),
            problem: format!(
                "{e}; make the dataset with `clothcorr gen --kind fold --out {}`",
                dir.display()
            ),
        })?;
        let spec: DatasetSpec = serde_json::from_str(&text)
            .map_err(|e| TaskError::Data { path: manifest.clone(), problem: e.to_string() })?;
        if spec.kind == crate::dataset::DatasetKind::Corr {
            return Err(TaskError::Data {
                path: manifest,
                problem: "holds correspondence pairs (kind corr), not fold samples; pass a folder \
                          made by `clothcorr gen --kind fold`"
                    .into(),
            });
        }
        let mesh = spec
            .towel
            .mesh()
            .map_err(|e| TaskError::Data { path: manifest.clone(), problem: e.to_string() })?;
        let shards = crate::dataset::shard_files(dir)?;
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
            return Err(TaskError::Data {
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

fn read_shard(path: &Path, n: usize, out: &mut Vec<FoldSample>) -> Result<(), TaskError> {
    let bad = |problem: String| TaskError::Data { path: path.to_owned(), problem };
    let mut npz = clothcorr_io::open_npz(path).map_err(|e| bad(e.problem()))?;
    let obs: Array3<f32> =
        npz.by_name("obs_positions").map_err(|e| bad(format!("obs_positions: {e}")))?;
    let goal: Array3<f32> =
        npz.by_name("goal_positions").map_err(|e| bad(format!("goal_positions: {e}")))?;
    let picks: Array2<i32> =
        npz.by_name("pick_index").map_err(|e| bad(format!("pick_index: {e}")))?;
    let places: Array3<f32> =
        npz.by_name("place_positions").map_err(|e| bad(format!("place_positions: {e}")))?;
    let index: Array1<i64> =
        npz.by_name("sample_index").map_err(|e| bad(format!("sample_index: {e}")))?;
    let b = obs.shape()[0];
    if obs.shape() != [b, n, 3]
        || goal.shape() != [b, n, 3]
        || picks.shape() != [b, 2]
        || places.shape() != [b, 2, 3]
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
        let mut q = Vec::new();
        for (arm, &k) in picks.row(s).iter().enumerate() {
            if k >= 0 {
                let place = [places[[s, arm, 0]], places[[s, arm, 1]], places[[s, arm, 2]]];
                if place.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!("sample {s}: place {arm} is not finite")));
                }
                q.push(place);
                let k = k as usize;
                if k >= n {
                    return Err(bad(format!(
                        "sample {s}: pick index {k} is out of range for {n} particles"
                    )));
                }
                p.push(k);
            }
        }
        out.push(FoldSample {
            obs: o,
            goal: g,
            picks: p,
            places: q,
            sample_index: index[s],
            pick_flow: None,
        });
    }
    Ok(())
}
