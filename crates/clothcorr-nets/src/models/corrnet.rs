//! CorrNet (thesis §5.2.3, TAX-Pose style): per-point 3D flow from a visible observation cloud
//! to a goal cloud, as a soft correspondence plus a learnt residual.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::common::{check_cloud, init_seeded};
use crate::error::{NetsError, Result};
use crate::layers::{
    CrossAttentionBlock, CrossAttentionBlockConfig, Dgcnn, DgcnnConfig, Mlp, MlpConfig, MlpNorm,
    NeighbourIndex,
};
use crate::weights::SavedModel;

/// Configuration of a [`CorrNet`]. Defaults: TAX-Pose's DGCNN (64-64-128-256 → 512, k = 20),
/// a 4-head cross-attention block with a 1024-wide feed-forward, a 4-layer residual MLP
/// 512 → 256 → 128 → 64 → 3.
#[derive(Config, Debug, PartialEq)]
pub struct CorrNetConfig {
    /// The two (separate) point encoders' configuration; `in_channels` must be 3.
    #[config(default = "DgcnnConfig::new()")]
    pub encoder: DgcnnConfig,
    /// Heads of the cross-attention block (must divide `encoder.emb_dims`).
    #[config(default = 4)]
    pub attention_heads: usize,
    /// Hidden widths of the residual flow MLP (4 layers with the output: 3 hidden widths).
    #[config(default = "vec![256, 128, 64]")]
    pub residual_hidden: Vec<usize>,
    /// Coordinates are multiplied by this before the encoders (and the residual divided by
    /// it), so that a 0.3 m towel spans values of order one inside the network.
    #[config(default = 10.0)]
    pub input_scale: f32,
    /// Neighbours of each point in the encoders' kNN graphs (TAX-Pose: 20); the clouds need at
    /// least this many points.
    #[config(default = 20)]
    pub knn: usize,
    /// Points N of the observation the network was trained on; its users resample to it.
    #[config(default = 400)]
    pub points: usize,
    /// Points M of the goal cloud it was trained on (farthest point sampling of the goal).
    #[config(default = 400)]
    pub goal_points: usize,
}

impl CorrNetConfig {
    /// Builds the network with burn's default initialisation.
    pub fn init(&self, device: &Device) -> Result<CorrNet> {
        if self.encoder.in_channels != 3 || !self.input_scale.is_normal() {
            return Err(NetsError::Config {
                model: "CorrNet",
                reason: format!(
                    "the encoders take xyz (in_channels = 3, got {}) and the input scale must be \
                     normal (got {})",
                    self.encoder.in_channels, self.input_scale
                ),
            });
        }
        if self.knn == 0 || self.points < self.knn || self.goal_points < self.knn {
            return Err(NetsError::Config {
                model: "CorrNet",
                reason: format!(
                    "kNN k = {} must be at least 1 and at most the points N = {} and goal \
                     points M = {}",
                    self.knn, self.points, self.goal_points
                ),
            });
        }
        let d = self.encoder.emb_dims;
        let mut widths = vec![d];
        widths.extend_from_slice(&self.residual_hidden);
        widths.push(3);
        Ok(CorrNet {
            obs_encoder: self.encoder.init(device)?,
            goal_encoder: self.encoder.init(device)?,
            cross: CrossAttentionBlockConfig::new(d)
                .with_heads(self.attention_heads)
                .init(device)?,
            residual: MlpConfig::new(widths).with_norm(MlpNorm::None).init(device)?,
            input_scale: self.input_scale,
        })
    }

    /// [`Self::init`] with the weights drawn from `seed` (same seed, same weights).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<CorrNet> {
        init_seeded(device, seed, |device| self.init(device))
    }
}

/// What [`CorrNet::forward`] returns.
#[derive(Debug, Clone)]
pub struct CorrNetOutput {
    /// The flow `[B, N, 3]` (metres): `correspondence − obs + residual`.
    pub flow: Tensor<3>,
    /// The soft correspondence weights `[B, N, M]` (rows sum to 1): the cross-attention weights
    /// averaged over the heads.
    pub weights: Tensor<3>,
}

/// CorrNet: separate DGCNN encoders `φ` (observation) and `ψ` (goal) on each cloud centred on its
/// own centroid; a cross-attention block in which the observation attends to the goal, its
/// output added to `φ`; then
///
/// ```text
/// w_ij   = mean_h A_h,ij                       (the block's cross-attention weights)
/// flow_i = Σ_j w_ij y_j − x_i  +  MLP(φ_i + T(φ, ψ)_i)
/// ```
///
/// with `x` the observation and `y` the goal in their original frame, as TAX-Pose's soft
/// correspondence plus residual. (TAX-Pose recomputes single-head scores from the final
/// embeddings; using the block's own attention saves one `N × M` product and softmax.)
///
/// Inputs: `obs` `[B, N, 3]`, `goal` `[B, M, 3]` in metres, and their kNN indices over the
/// `B·N` and `B·M` rows ([`knn_index`](super::knn_index), k = 20).
#[derive(Module, Debug)]
pub struct CorrNet {
    /// Observation encoder `φ`.
    pub obs_encoder: Dgcnn,
    /// Goal encoder `ψ`.
    pub goal_encoder: Dgcnn,
    /// Cross-attention, observation queries, goal keys / values.
    pub cross: CrossAttentionBlock,
    /// The 4-layer residual flow head.
    pub residual: Mlp,
    input_scale: f32,
}

impl CorrNet {
    /// Flow and correspondence weights from `obs` to `goal`.
    pub fn forward(
        &self,
        obs: Tensor<3>,
        goal: Tensor<3>,
        obs_knn: &NeighbourIndex,
        goal_knn: &NeighbourIndex,
    ) -> Result<CorrNetOutput> {
        let [b, n] = check_cloud("CorrNet observation xyz", &obs, 3)?;
        let [bg, m] = check_cloud("CorrNet goal xyz", &goal, 3)?;
        if bg != b {
            return Err(NetsError::Shape {
                what: "CorrNet goal xyz".into(),
                expected: format!("[{b}, M, 3], the observation's batch size"),
                got: vec![bg, m, 3],
            });
        }
        for (what, knn, rows) in
            [("CorrNet observation kNN", obs_knn, b * n), ("CorrNet goal kNN", goal_knn, b * m)]
        {
            if knn.num_queries() != rows || knn.num_sources() != rows {
                return Err(NetsError::Shape {
                    what: what.into(),
                    expected: format!("a kNN index over the cloud's B·N = {rows} rows"),
                    got: vec![knn.num_queries(), knn.num_sources()],
                });
            }
        }
        // The encoders centre each cloud themselves (TAX-Pose's zero-centred clouds).
        let phi = self.obs_encoder.forward(obs.clone() * self.input_scale, obs_knn)?;
        let psi = self.goal_encoder.forward(goal.clone() * self.input_scale, goal_knn)?;
        let attended = self.cross.forward(phi.clone(), psi)?;
        let [_, heads, _, _] = attended.attention.dims();
        let weights: Tensor<3> = attended.attention.mean_dim(1).reshape([b, n, m]);
        debug_assert!(heads > 0);
        let correspondence = weights.clone().matmul(goal);
        let residual = self.residual.forward(phi + attended.embedding)? / self.input_scale;
        Ok(CorrNetOutput { flow: correspondence - obs + residual, weights })
    }
}

impl SavedModel for CorrNet {
    type Config = CorrNetConfig;
    const KIND: &'static str = "CorrNet";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init(device)
    }
}
