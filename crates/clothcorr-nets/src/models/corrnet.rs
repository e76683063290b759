//! CorrNet (thesis §5.2.3, TAX-Pose style): per-point 3D flow from a visible observation cloud
//! to a goal cloud, as a soft correspondence plus a learnt residual.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use burn::nn::{Initializer, LinearConfig};
use burn::tensor::activation::softmax;

use super::common::{check_cloud, init_seeded};
use super::flownet::{CorrespondenceAttention, Octaves, positional_encoding};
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
    /// Octaves of the positional code that the correspondence's logits also compare (0: the
    /// correspondence weights are the cross-attention's, TAX-Pose's). With F > 0 the weights
    /// are their own attention, `softmax_j(q_i · k_j / √d + Σ_c w_c PE_c(x_i) PE_c(y_j))`,
    /// whose second term starts as a soft nearest neighbour in the shared frame (see
    /// [`CorrespondenceAttention`]). Configs saved without the field read as 0.
    #[config(default = "Octaves(0)")]
    pub positional_octaves: Octaves,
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
        let octaves = self.positional_octaves.0;
        let correspondence = (octaves > 0).then(|| CorrespondenceAttention {
            query: LinearConfig::new(d, d).init(device),
            key: LinearConfig::new(d, d).init(device),
            position_weight: Some(Initializer::Ones.init([6 * octaves], device)),
        });
        Ok(CorrNet {
            correspondence,
            positional_octaves: octaves,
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
    /// The correspondence's own attention with the positional term (`positional_octaves > 0`).
    pub correspondence: Option<CorrespondenceAttention>,
    input_scale: f32,
    positional_octaves: usize,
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
        let (obs_scaled, goal_scaled) =
            (obs.clone() * self.input_scale, goal.clone() * self.input_scale);
        let phi = self.obs_encoder.forward(obs_scaled.clone(), obs_knn)?;
        let psi = self.goal_encoder.forward(goal_scaled.clone(), goal_knn)?;
        let attended = self.cross.forward(phi.clone(), psi.clone())?;
        let fused = phi + attended.embedding;
        let weights: Tensor<3> = match &self.correspondence {
            None => attended.attention.mean_dim(1).reshape([b, n, m]),
            Some(corr) => {
                let d = fused.dims()[2];
                let c = 6 * self.positional_octaves;
                let code =
                    |x: Tensor<3>| positional_encoding(x, self.positional_octaves).narrow(2, 3, c);
                let mut q = corr.query.forward(fused.clone()) / (d as f64).sqrt();
                let mut k = corr.key.forward(psi);
                if let Some(w) = &corr.position_weight {
                    q = Tensor::cat(vec![q, code(obs_scaled) * w.val().reshape([1, 1, c])], 2);
                    k = Tensor::cat(vec![k, code(goal_scaled)], 2);
                }
                softmax(q.matmul(k.swap_dims(1, 2)), 2)
            }
        };
        let correspondence = weights.clone().matmul(goal);
        let residual = self.residual.forward(fused)? / self.input_scale;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{clouds_tensor, knn_index};
    use nalgebra::Point3;

    /// The mean weight an untrained net's correspondence puts on each point itself, from a
    /// 10 × 10 grid of 2 cm to the same grid.
    fn untrained_self_weight(octaves: usize) -> f32 {
        let device = Device::default();
        let grid: Vec<Point3<f32>> = (0..100)
            .map(|k| Point3::new((k % 10) as f32 * 0.02 - 0.09, (k / 10) as f32 * 0.02 - 0.09, 0.0))
            .collect();
        let config = CorrNetConfig::new()
            .with_encoder(
                DgcnnConfig::new()
                    .with_channels(vec![16, 16])
                    .with_emb_dims(32)
                    .with_centre_input(false),
            )
            .with_residual_hidden(vec![16, 16, 16])
            .with_knn(8)
            .with_points(100)
            .with_goal_points(100)
            .with_positional_octaves(Octaves(octaves));
        let net = config.init_seeded(&device, 3).unwrap();
        let clouds = vec![grid];
        let (x, knn) =
            (clouds_tensor(&clouds, &device).unwrap(), knn_index(&clouds, 8, &device).unwrap());
        let out = net.forward(x.clone(), x, &knn, &knn).unwrap();
        let w: Vec<f32> = out.weights.into_data().convert::<f32>().try_into_vec().unwrap();
        (0..100).map(|i| w[i * 100 + i]).sum::<f32>() / 100.0
    }

    #[test]
    fn the_positional_term_starts_as_a_soft_nearest_neighbour() {
        // Without it the untrained correspondence is a blur over the goal (flow towards its
        // centroid); with it each point finds itself.
        let (plain, coded) = (untrained_self_weight(0), untrained_self_weight(6));
        assert!(plain < 0.1 && coded > 0.5, "self weight: plain {plain:.3}, coded {coded:.3}");
    }
}
