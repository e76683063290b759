//! 3DFlowNet (thesis §4.2.1): per-particle 3D flow from the observed towel to the goal towel, on
//! the towel's mesh graph.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;

use super::common::{centre, check_cloud, check_graph, init_seeded};
use crate::error::{NetsError, Result};
use crate::layers::{
    BlockKind, CrossAttentionBlock, CrossAttentionBlockConfig, GatConv, GatConvConfig, GraphEdges,
    Mlp, MlpConfig, MlpNorm, softmax_attention,
};
use crate::weights::SavedModel;

/// Configuration of a [`FlowNet3d`]. Defaults: 2 GATConv layers of 4 heads × 16 channels
/// (concatenated: a 64-wide embedding), one [`BlockKind::Cross`] attention block (one pre-norm
/// cross-attention, 4 heads, and a 128-wide feed-forward), a 2-layer MLP 64 → 64 → 3.
#[derive(Config, Debug, PartialEq)]
pub struct FlowNet3dConfig {
    /// Attention heads per GATConv layer (concatenated).
    #[config(default = 4)]
    pub gat_heads: usize,
    /// Channels per GATConv head; the embedding width is `gat_heads · gat_head_channels`.
    #[config(default = 16)]
    pub gat_head_channels: usize,
    /// Heads of the cross-attention block (must divide the embedding width).
    #[config(default = 4)]
    pub attention_heads: usize,
    /// The attention block: `Cross` (the thesis' `T`: observation queries, goal keys / values,
    /// then a feed-forward) or DCP's `Full` block (with encoder and decoder self-attention,
    /// three `N × N` attentions). A config saved before this field existed reads as `Full`.
    #[config(default = "BlockKind::Cross")]
    pub transformer: BlockKind,
    /// How the flow is read out (see [`FlowHead`]). A config saved before this field existed
    /// reads as [`FlowHead::Mlp`].
    #[config(default = "FlowHead::Mlp")]
    pub flow_head: FlowHead,
    /// Hidden width of the 2-layer MLP head.
    #[config(default = 64)]
    pub mlp_hidden: usize,
    /// Coordinates are multiplied by this before the first layer and the flow divided by it
    /// after the last, so that a 0.3 m towel spans values of order one inside the network.
    #[config(default = 10.0)]
    pub input_scale: f32,
    /// Octaves of the positional encoding of the (scaled) coordinates fed to the first graph
    /// layer beside xyz: `sin(2^k x), cos(2^k x)` per axis for `k < F` (NeRF's). 0: raw xyz
    /// only (the thesis; a config saved before this field existed reads as 0).
    #[config(default = "Octaves(0)")]
    pub positional_octaves: Octaves,
    /// Feed each node's degree in the graph (divided by 8) to the first graph layer beside its
    /// coordinates. GATConv's softmax averages over neighbours, so it cannot count them: without
    /// this a corner of the mesh looks like any other node, and the corner that was folded is
    /// what the flow must find. Off: the thesis (a config saved before this field reads as off).
    #[config(default = "NodeDegree(false)")]
    pub node_degree: NodeDegree,
}

/// On / off for [`FlowNet3dConfig::node_degree`]; a missing config field reads as off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(transparent)]
pub struct NodeDegree(pub bool);

crate::config_fields::absent_field_reads_as!(NodeDegree(bool) = false);

/// A number of positional-encoding octaves; a missing config field reads as 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(transparent)]
pub struct Octaves(pub usize);

crate::config_fields::absent_field_reads_as!(Octaves(usize) = 0);

/// `[x, sin(2^k x), cos(2^k x) for k < octaves]` per point: `[B, N, 3]` → `[B, N, 3 + 6F]`.
/// Why: a dot product of two such codes is a sum of `cos(2^k (x − y))`, largest where the two
/// points coincide, so an attention can find "the goal point where I am" from the first layer
/// on; dot products of raw coordinates favour whatever lies farthest along one direction.
pub(crate) fn positional_encoding(xyz: Tensor<3>, octaves: usize) -> Tensor<3> {
    if octaves == 0 {
        // The thesis' input: no concatenation (a copy of both clouds) on the default path.
        return xyz;
    }
    let mut parts = vec![xyz.clone()];
    for k in 0..octaves {
        let scaled = xyz.clone() * (1u32 << k) as f64;
        parts.push(scaled.clone().sin());
        parts.push(scaled.cos());
    }
    Tensor::cat(parts, 2)
}

/// How a [`FlowNet3d`] turns the fused embedding `c''_o` into flow.
///
/// Serialised as `"mlp"` / `"soft_correspondence"`; a missing field reads as `Mlp` (the configs
/// written before this setting existed), so their weights still load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowHead {
    /// The thesis' head: `f_i = M(c''_o[i])`.
    Mlp,
    /// TAX-Pose's: `f_i = Σ_j a_ij y_j − x_i + M(c''_o[i])`, where `a_i = softmax_j(q_i · k_j /
    /// √d)` is one more attention from `q = c''_o W_q` to `k = c'_g W_k` and `y_j` the goal's
    /// points. Why: the thesis head must write a goal position into features and read it back;
    /// a particle that stays where it is then still gets 20–35 mm of flow (measured on the
    /// shipped weights, `examples/flow_diag`), while an attention onto the goal point at the
    /// same place gives it zero flow outright, and a fold's flow becomes where to look.
    SoftCorrespondence,
}

crate::config_fields::absent_variant_reads_as!(FlowHead { Mlp, SoftCorrespondence } = Mlp);

/// The extra attention of [`FlowHead::SoftCorrespondence`]: query and key projections, and
/// a weight per positional-encoding channel.
///
/// The logits are `q_i · k_j / √d + Σ_c w_c PE_c(x_i) PE_c(y_j)` over the sine / cosine
/// channels of the positional encoding. With `w = 1` at the start the second term is a sum of
/// `cos(2^k (x − y))`, largest where the two points coincide: the untrained readout is a soft
/// nearest neighbour (zero flow for a particle that stays), and training learns where a
/// folded particle should look instead.
#[derive(Module, Debug)]
pub struct CorrespondenceAttention {
    /// `W_q`, `[d, d]`.
    pub query: Linear,
    /// `W_k`, `[d, d]`.
    pub key: Linear,
    /// `w`, `[6F]` (empty without a positional encoding).
    pub position_weight: Option<Param<Tensor<1>>>,
}

impl FlowNet3dConfig {
    /// Embedding width `d`.
    pub fn d_model(&self) -> usize {
        self.gat_heads * self.gat_head_channels
    }

    /// [`Self::init`] with the weights drawn from `seed` (same seed, same weights).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<FlowNet3d> {
        init_seeded(device, seed, |device| self.init(device))
    }

    /// Builds the network with burn's / PyG's default initialisation.
    pub fn init(&self, device: &Device) -> Result<FlowNet3d> {
        let d = self.d_model();
        if d == 0 || self.mlp_hidden == 0 || !self.input_scale.is_normal() {
            return Err(NetsError::Config {
                model: "FlowNet3d",
                reason: format!("widths must be non-zero and the input scale normal, got {self:?}"),
            });
        }
        let gat = |c_in| {
            GatConvConfig::new(c_in, self.gat_head_channels).with_heads(self.gat_heads).init(device)
        };
        Ok(FlowNet3d {
            gat1: gat(3 + 6 * self.positional_octaves.0 + usize::from(self.node_degree.0))?,
            gat2: gat(d)?,
            cross: CrossAttentionBlockConfig::new(d)
                .with_heads(self.attention_heads)
                .with_kind(self.transformer)
                .init(device)?,
            head: MlpConfig::new(vec![d, self.mlp_hidden, 3])
                .with_norm(MlpNorm::None)
                .init(device)?,
            input_scale: self.input_scale,
            positional_octaves: self.positional_octaves.0,
            node_degree: self.node_degree.0,
            correspondence: (self.flow_head == FlowHead::SoftCorrespondence).then(|| {
                let channels = 6 * self.positional_octaves.0;
                CorrespondenceAttention {
                    query: LinearConfig::new(d, d).init(device),
                    key: LinearConfig::new(d, d).init(device),
                    position_weight: (channels > 0)
                        .then(|| Initializer::Ones.init([channels], device)),
                }
            }),
        })
    }
}

/// 3DFlowNet: a shared graph encoder `H` (GATConv → ReLU → GATConv) embeds the observation and
/// the goal, a cross-attention block `T` lets the observation attend to the goal, the residual
/// `c''_o = c'_o + T(c'_o, c'_g)` goes through a 2-layer MLP `M` to a flow per node.
///
/// Inputs: `obs` and `goal` xyz `[B, N, 3]` in metres, particle `i` of the goal being particle
/// `i` of the observation's cloth (same mesh); `edges` the mesh graph batched over `B·N` rows.
/// Both clouds are shifted by the observation's centroid, which keeps the network translation
/// invariant while keeping the goal's offset visible. Output: flow `[B, N, 3]` in metres
/// (`goal − obs` in the ground truth).
#[derive(Module, Debug)]
pub struct FlowNet3d {
    /// First graph layer, 3 → d.
    pub gat1: GatConv,
    /// Second graph layer, d → d.
    pub gat2: GatConv,
    /// Attention block `T`, observation queries, goal keys / values.
    pub cross: CrossAttentionBlock,
    /// Flow head, d → hidden → 3.
    pub head: Mlp,
    input_scale: f32,
    positional_octaves: usize,
    node_degree: bool,
    /// The soft-correspondence attention ([`FlowHead::SoftCorrespondence`]); `None` for the
    /// thesis' MLP head.
    pub correspondence: Option<CorrespondenceAttention>,
}

impl FlowNet3d {
    /// Flow `[B, N, 3]` from `obs` to `goal`.
    pub fn forward(
        &self,
        obs: Tensor<3>,
        goal: Tensor<3>,
        edges: &GraphEdges,
    ) -> Result<Tensor<3>> {
        let [b, n] = check_cloud("FlowNet3d observation xyz", &obs, 3)?;
        let [bg, ng] = check_cloud("FlowNet3d goal xyz", &goal, 3)?;
        if [bg, ng] != [b, n] {
            return Err(NetsError::Shape {
                what: "FlowNet3d goal xyz".into(),
                expected: format!("[{b}, {n}, 3], the observation's shape"),
                got: vec![bg, ng, 3],
            });
        }
        check_graph("FlowNet3d graph", edges, b, n)?;
        let (obs, centroid) = centre(obs);
        let goal = (goal - centroid) * self.input_scale;
        let obs = obs * self.input_scale;
        let c_in = 3 + 6 * self.positional_octaves;
        let degree = self.node_degree.then(|| {
            let values: Vec<f32> = edges.in_degrees().iter().map(|&d| d as f32 / 8.0).collect();
            Tensor::<2>::from_data(TensorData::new(values, [b * n, 1]), &obs.device())
        });
        let embed = |x: Tensor<3>| -> Result<Tensor<3>> {
            let mut x = x.reshape([b * n, c_in]);
            if let Some(degree) = &degree {
                x = Tensor::cat(vec![x, degree.clone()], 1);
            }
            let h = relu(self.gat1.forward(x, edges)?);
            let h = self.gat2.forward(h, edges)?;
            let d = h.dims()[1];
            Ok(h.reshape([b, n, d]))
        };
        let obs_code = positional_encoding(obs.clone(), self.positional_octaves);
        let goal_code = positional_encoding(goal.clone(), self.positional_octaves);
        // Inference embeds the two clouds on two threads; under autodiff they stay on this one:
        // burn 0.22's autodiff graph is not safe to grow from two threads at once (a 3000-step
        // training run with the embeddings on two threads panicked after ~500 steps with "graph
        // tape has already been consumed").
        let (obs_emb, goal_emb) = if obs_code.is_autodiff() {
            (embed(obs_code.clone())?, embed(goal_code.clone())?)
        } else {
            let (a, b) = rayon::join(|| embed(obs_code.clone()), || embed(goal_code.clone()));
            (a?, b?)
        };
        let attended = self.cross.forward_embedding(obs_emb.clone(), goal_emb.clone())?;
        let fused = obs_emb + attended;
        let mut flow = self.head.forward(fused.clone())?;
        if let Some(corr) = &self.correspondence {
            let d = fused.dims()[2];
            let mut q = corr.query.forward(fused) / (d as f64).sqrt();
            let mut k = corr.key.forward(goal_emb);
            if let Some(w) = &corr.position_weight {
                let c = c_in - 3;
                let w = w.val().reshape([1, 1, c]);
                q = Tensor::cat(vec![q, obs_code.narrow(2, 3, c) * w], 2);
                k = Tensor::cat(vec![k, goal_code.narrow(2, 3, c)], 2);
            }
            let dk = q.dims()[2];
            let matched = softmax_attention(
                q.reshape([b, 1, n, dk]),
                k.reshape([b, 1, n, dk]),
                goal.reshape([b, 1, n, 3]),
            )?;
            flow = flow + matched.reshape([b, n, 3]) - obs;
        }
        Ok(flow / self.input_scale)
    }

    /// Thesis Algorithm 2: `k` passes, each moving the observation by the flow estimated so far;
    /// returns the summed flow `[B, N, 3]`. `k = 1` is [`FlowNet3d::forward`].
    pub fn forward_iterative(
        &self,
        obs: Tensor<3>,
        goal: Tensor<3>,
        edges: &GraphEdges,
        k: usize,
    ) -> Result<Tensor<3>> {
        if k == 0 {
            return Err(NetsError::Config {
                model: "FlowNet3d",
                reason: "iterative estimation needs k >= 1 passes".into(),
            });
        }
        let mut total = self.forward(obs.clone(), goal.clone(), edges)?;
        for _ in 1..k {
            let step = self.forward(obs.clone() + total.clone(), goal.clone(), edges)?;
            total = total + step;
        }
        Ok(total)
    }
}

/// The thesis' weighted L2 flow loss (eq. 4.1) as [`crate::loss::weighted_mse`] over the
/// `B·N` particles: `Σ_i w_i ‖f_i − f̂_i‖² / (3 Σ_i w_i)`; `pred` and `target` `[B, N, 3]`,
/// `weights` `[B, N]` (higher on the ground-truth pick particles).
pub fn weighted_flow_loss(
    pred: Tensor<3>,
    target: Tensor<3>,
    weights: Tensor<2>,
) -> Result<Tensor<1>> {
    let [b, n, c] = pred.dims();
    Ok(crate::loss::weighted_mse(
        pred.reshape([b * n, c]),
        target.reshape([b * n, c]),
        weights.reshape([b * n]),
    )?)
}

impl SavedModel for FlowNet3d {
    type Config = FlowNet3dConfig;
    const KIND: &'static str = "FlowNet3d";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init(device)
    }
}
