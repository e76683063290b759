//! PointNet++ set abstraction and feature propagation (Qi et al. 2017), as PyG's
//! `PointNetConv`-based segmentation example that HACMan (and so HAC-Cloth) builds on.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::{LayerError, Mlp, MlpConfig, MlpNorm, NeighbourIndex, expect_channels};

/// Which points a [`SetAbstraction`] keeps and which points each of them groups.
#[derive(Debug, Clone)]
pub struct SetAbstractionIndex {
    /// Row of each kept centroid in the input rows (farthest point sampling), `[Q]`; `None` for
    /// a global abstraction whose one centroid per cloud sits at the origin.
    centroids: Option<Tensor<1, Int>>,
    /// The group of each centroid (ball query, padded to `k` with repeats as PointNet++'s CUDA
    /// op does), indices into the input rows.
    groups: NeighbourIndex,
}

impl SetAbstractionIndex {
    /// Centroids `centroids` (input rows, e.g. from `clothcorr_geom::farthest_point_sampling`,
    /// offset per cloud) with their groups `groups` (one query per centroid, same order).
    pub fn new(
        centroids: &[usize],
        groups: NeighbourIndex,
        device: &Device,
    ) -> Result<Self, LayerError> {
        if centroids.len() != groups.num_queries() {
            return Err(LayerError::Shape {
                what: "set abstraction centroids",
                expected: format!("{} centroids, one per group", groups.num_queries()),
                got: vec![centroids.len()],
                fix: "build the groups for exactly the sampled centroids",
            });
        }
        if let Some(&index) = centroids.iter().find(|&&c| c >= groups.num_sources()) {
            return Err(LayerError::IndexOutOfRange {
                what: "set abstraction centroid",
                index,
                len: groups.num_sources(),
            });
        }
        let host: Vec<i64> = centroids.iter().map(|&c| c as i64).collect();
        let centroids = Tensor::from_data(TensorData::new(host, [centroids.len()]), device);
        Ok(Self { centroids: Some(centroids), groups: groups.to_device(device) })
    }

    /// The global abstraction of `batch` clouds of `points` points each: one group per cloud
    /// holding all its points, centred at the origin (PyG's `GlobalSAModule`).
    pub fn global(batch: usize, points: usize, device: &Device) -> Result<Self, LayerError> {
        let flat: Vec<usize> = (0..batch * points).collect();
        let groups = NeighbourIndex::new(&flat, points, batch * points, device)?;
        Ok(Self { centroids: None, groups })
    }

    /// Number of centroids (output rows).
    pub fn num_centroids(&self) -> usize {
        self.groups.num_queries()
    }
}

/// Configuration of a [`SetAbstraction`].
#[derive(Config, Debug)]
pub struct SetAbstractionConfig {
    /// Shared MLP widths, starting with `in_channels + 3` (features then relative xyz), e.g.
    /// `[3 + 3, 64, 64, 128]` for HACMan's first level.
    pub channels: Vec<usize>,
    /// The MLP's normalisation (PyG's: batch norm).
    #[config(default = "MlpNorm::Batch")]
    pub norm: MlpNorm,
}

/// PointNet++ set abstraction (PyG `PointNetConv` with max aggregation, no self-loops added):
///
/// ```text
/// y_i = max_{j ∈ group(i)} MLP(cat(x_j, p_j − p_i))      for each centroid i
/// ```
///
/// with `MLP` PyG's `MLP` (Linear + BatchNorm + ReLU, plain last layer). Inputs: features
/// `x` `[R, C]` (or `None`: relative xyz only), positions `[R, 3]`, all clouds of a batch
/// stacked; outputs `[Q, C_out]` and the centroid positions `[Q, 3]`. Positions are treated as
/// constants (no gradient flows to them). Batch norm sees every grouped row (`Q·k`), padding
/// repeats included, as in PointNet++.
#[derive(Module, Debug)]
pub struct SetAbstraction {
    /// The shared MLP (PyG: `conv.local_nn`).
    pub mlp: Mlp,
}

impl SetAbstractionConfig {
    /// Builds the layer (PyG MLP defaults: batch norm, plain last layer).
    pub fn init(&self, device: &Device) -> Result<SetAbstraction, LayerError> {
        let mlp = MlpConfig::new(self.channels.clone()).with_norm(self.norm).init(device)?;
        if mlp.in_channels() < 3 {
            return Err(LayerError::Config("set abstraction input must include xyz".into()));
        }
        Ok(SetAbstraction { mlp })
    }
}

impl SetAbstraction {
    /// Abstracts `features` at `positions` onto the centroids of `index`.
    pub fn forward(
        &self,
        features: Option<Tensor<2>>,
        positions: Tensor<2>,
        index: &SetAbstractionIndex,
    ) -> Result<(Tensor<2>, Tensor<2>), LayerError> {
        let rows = index.groups.num_sources();
        expect_channels("set abstraction positions", positions.dims(), Some(rows), 3)?;
        let feature_channels = self.mlp.in_channels() - 3;
        let positions = positions.detach();
        let (q, k) = (index.num_centroids(), index.groups.k());
        let centres = match &index.centroids {
            Some(centroids) => positions.clone().select(0, centroids.clone()),
            None => Tensor::zeros([q, 3], &positions.device()),
        };
        let flat = index.groups.flat().clone();
        let relative: Tensor<2> = (positions.select(0, flat.clone()).reshape([q, k, 3])
            - centres.clone().unsqueeze_dim::<3>(1))
        .reshape([q * k, 3]);
        let grouped = match features {
            Some(x) => {
                expect_channels(
                    "set abstraction features",
                    x.dims(),
                    Some(rows),
                    feature_channels,
                )?;
                Tensor::cat(vec![x.select(0, flat), relative], 1)
            }
            None if feature_channels == 0 => relative,
            None => {
                return Err(LayerError::Config(format!(
                    "this set abstraction expects {feature_channels} feature channels, got none"
                )));
            }
        };
        let h = self.mlp.forward(grouped)?;
        let c = h.dims()[1];
        let pooled = h.reshape([q, k, c]).max_dim(1).reshape([q, c]);
        Ok((pooled, centres))
    }
}

/// For each dense point, its `k` nearest sparse points and their interpolation weights.
#[derive(Debug, Clone)]
pub struct InterpolationIndex {
    neighbours: NeighbourIndex,
    /// Normalised weights `[Q, k]` (rows sum to 1).
    weights: Tensor<2>,
}

impl InterpolationIndex {
    /// PyG's `knn_interpolate` weights from the squared distances `[Q·k]` to the neighbours:
    /// `w = 1 / max(d², 1e-16)`, normalised per dense point.
    pub fn inverse_square_distance(
        neighbours: NeighbourIndex,
        squared_distances: &[f32],
        device: &Device,
    ) -> Result<Self, LayerError> {
        let k = neighbours.k();
        if squared_distances.len() != neighbours.num_queries() * k {
            return Err(LayerError::Shape {
                what: "interpolation distances",
                expected: format!("{} (queries × k)", neighbours.num_queries() * k),
                got: vec![squared_distances.len()],
                fix: "give one squared distance per neighbour",
            });
        }
        if let Some(d) = squared_distances.iter().find(|d| !d.is_finite() || **d < 0.0) {
            return Err(LayerError::Config(format!("squared distance {d} is not finite and >= 0")));
        }
        let mut weights = Vec::with_capacity(squared_distances.len());
        for row in squared_distances.chunks_exact(k) {
            let inverse: Vec<f64> = row.iter().map(|&d| 1.0 / (d as f64).max(1e-16)).collect();
            let total: f64 = inverse.iter().sum();
            weights.extend(inverse.iter().map(|w| (w / total) as f32));
        }
        Self::new(neighbours, &weights, device)
    }

    /// Explicit weights `[Q·k]` (e.g. `clothcorr_geom::interpolation_weights`), query-major.
    pub fn new(
        neighbours: NeighbourIndex,
        weights: &[f32],
        device: &Device,
    ) -> Result<Self, LayerError> {
        let (q, k) = (neighbours.num_queries(), neighbours.k());
        if weights.len() != q * k || weights.iter().any(|w| !w.is_finite()) {
            return Err(LayerError::Shape {
                what: "interpolation weights",
                expected: format!("{} finite weights (queries × k)", q * k),
                got: vec![weights.len()],
                fix: "give one finite weight per neighbour",
            });
        }
        let weights = Tensor::from_data(TensorData::new(weights.to_vec(), [q, k]), device);
        Ok(Self { neighbours: neighbours.to_device(device), weights })
    }

    /// Every dense point of each cloud takes its cloud's single sparse point (the feature
    /// propagation from a global abstraction, PyG's `knn_interpolate` with `k = 1`).
    pub fn broadcast(batch: usize, points: usize, device: &Device) -> Result<Self, LayerError> {
        let flat: Vec<usize> = (0..batch * points).map(|r| r / points).collect();
        let neighbours = NeighbourIndex::new(&flat, 1, batch, device)?;
        Self::new(neighbours, &vec![1.0; batch * points], device)
    }
}

/// Configuration of a [`FeaturePropagation`].
#[derive(Config, Debug)]
pub struct FeaturePropagationConfig {
    /// MLP widths starting with `sparse_channels + skip_channels`, e.g. `[256 + 128, 256, 128]`.
    pub channels: Vec<usize>,
    /// The MLP's normalisation (PyG's: batch norm).
    #[config(default = "MlpNorm::Batch")]
    pub norm: MlpNorm,
}

/// PointNet++ feature propagation (PyG's `FPModule`):
///
/// ```text
/// x̃_i = Σ_{j ∈ kNN(i)} w_ij x_j      (inverse squared distance weights, normalised)
/// y_i = MLP(cat(x̃_i, skip_i))
/// ```
///
/// Inputs: sparse features `[S, C]`, optional skip features of the dense points `[Q, C_skip]`;
/// output `[Q, C_out]`.
#[derive(Module, Debug)]
pub struct FeaturePropagation {
    /// The MLP (PyG: `nn`).
    pub mlp: Mlp,
}

impl FeaturePropagationConfig {
    /// Builds the layer (PyG MLP defaults: batch norm, plain last layer).
    pub fn init(&self, device: &Device) -> Result<FeaturePropagation, LayerError> {
        let mlp = MlpConfig::new(self.channels.clone()).with_norm(self.norm).init(device)?;
        Ok(FeaturePropagation { mlp })
    }
}

impl FeaturePropagation {
    /// Interpolates `sparse` onto the dense points of `index` and mixes in `skip`.
    pub fn forward(
        &self,
        sparse: Tensor<2>,
        skip: Option<Tensor<2>>,
        index: &InterpolationIndex,
    ) -> Result<Tensor<2>, LayerError> {
        let [s, c] = sparse.dims();
        if s != index.neighbours.num_sources() {
            return Err(LayerError::Shape {
                what: "feature propagation sparse features",
                expected: format!("[{}, C]", index.neighbours.num_sources()),
                got: vec![s, c],
                fix: "interpolate from the rows the index was built on",
            });
        }
        let (q, k) = (index.neighbours.num_queries(), index.neighbours.k());
        let gathered: Tensor<3> =
            sparse.select(0, index.neighbours.flat().clone()).reshape([q, k, c]);
        let interpolated: Tensor<2> =
            (gathered * index.weights.clone().unsqueeze_dim::<3>(2)).sum_dim(1).reshape([q, c]);
        let input = match skip {
            Some(skip) => {
                let skip_channels = self.mlp.in_channels().saturating_sub(c);
                expect_channels("feature propagation skip", skip.dims(), Some(q), skip_channels)?;
                Tensor::cat(vec![interpolated, skip], 1)
            }
            None => interpolated,
        };
        self.mlp.forward(input)
    }
}
