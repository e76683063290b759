//! 3DPickNet (thesis §4.2.4): per-node pick-point logits from [xyz, flow] on the mesh graph,
//! and [`VisiblePickNet`], the same network on a camera's points with a kNN graph of them.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::{log_softmax, relu, sigmoid};
use burn::tensor::{Device, Tensor};

use super::common::{centre, check_cloud, check_graph, init_seeded, knn_graph};
use crate::error::{NetsError, Result};
use crate::layers::{GatConv, GatConvConfig, GraphEdges, Mlp, MlpConfig, MlpNorm};
use crate::weights::SavedModel;

/// Configuration of a [`PickNet3d`]. Defaults: PickNet1 (6 input channels), 3 GAT layers of
/// 4 heads × 16 channels (concatenated, 64), a 2-layer MLP 64 → 64 → 1.
#[derive(Config, Debug, PartialEq)]
pub struct PickNet3dConfig {
    /// Input channels per node: 6 for PickNet1 `[xyz, flow]`, 7 for PickNet2
    /// `[xyz, flow, gaussian of pick 1]`.
    #[config(default = 6)]
    pub in_channels: usize,
    /// Number of GATConv layers (thesis: 3).
    #[config(default = 3)]
    pub gat_layers: usize,
    /// Attention heads per GATConv layer (concatenated).
    #[config(default = 4)]
    pub heads: usize,
    /// Channels per head.
    #[config(default = 16)]
    pub head_channels: usize,
    /// Hidden width of the 2-layer MLP head.
    #[config(default = 64)]
    pub mlp_hidden: usize,
    /// Input features are multiplied by this before the first layer, so that a 0.3 m towel and
    /// its flows (metres) span values of order one.
    #[config(default = 10.0)]
    pub input_scale: f32,
    /// Whether the head also sees the towel-wide channel-wise maximum of the last graph layer's
    /// features (PointNet's segmentation head): a pick is an argmax over the towel, which
    /// per-node scores from three graph hops cannot rank. A config saved before this field
    /// existed reads as off.
    #[config(default = "GlobalContext(false)")]
    pub global_context: GlobalContext,
    /// What the logits mean: independent per-node probabilities (the thesis' weighted BCE) or
    /// one distribution over the nodes and "no pick". A config saved before this field existed
    /// reads as [`PickOutput::Sigmoid`].
    #[config(default = "PickOutput::Sigmoid")]
    pub output: PickOutput,
}

/// How a [`PickNet3d`]'s logits `l_i` turn into probabilities.
///
/// Serialised as `"sigmoid"` / `"softmax"`; a missing field reads as `Sigmoid`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PickOutput {
    /// `σ(l_i)` per node, trained with weighted BCE (thesis).
    Sigmoid,
    /// `softmax([l_1, …, l_N, 0])`: one distribution over the nodes and a last "no pick"
    /// entry whose logit is fixed at 0, trained with cross-entropy. Why: a pick is an argmax
    /// over the towel, and per-node BCE never compares one node with another, so its argmax
    /// lands on any of the many nodes it scores alike (PickNet2's best node scored 0.01–0.03);
    /// the "no pick" entry lets PickNet2 say "one arm" in the same distribution.
    Softmax,
}

crate::config_fields::absent_variant_reads_as!(PickOutput { Sigmoid, Softmax } = Sigmoid);

/// On / off for [`PickNet3dConfig::global_context`]; a missing config field reads as off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(transparent)]
pub struct GlobalContext(pub bool);

crate::config_fields::absent_field_reads_as!(GlobalContext(bool) = false);

impl PickNet3dConfig {
    /// PickNet1: `[xyz, flow]` per node.
    pub fn picknet1() -> Self {
        Self::new()
    }

    /// PickNet2: `[xyz, flow, gaussian of pick 1]` per node.
    pub fn picknet2() -> Self {
        Self::new().with_in_channels(7)
    }

    /// [`Self::init`] with the weights drawn from `seed` (same seed, same weights).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<PickNet3d> {
        init_seeded(device, seed, |device| self.init(device))
    }

    /// Builds the network with burn's / PyG's default initialisation.
    pub fn init(&self, device: &Device) -> Result<PickNet3d> {
        if self.gat_layers == 0 || self.in_channels < 3 || !self.input_scale.is_normal() {
            return Err(NetsError::Config {
                model: "PickNet3d",
                reason: format!(
                    "need at least one GAT layer, 3 input channels (xyz first) and a normal input scale, got {self:?}"
                ),
            });
        }
        let width = self.heads * self.head_channels;
        let mut gats = Vec::with_capacity(self.gat_layers);
        let mut channels = self.in_channels;
        for _ in 0..self.gat_layers {
            gats.push(
                GatConvConfig::new(channels, self.head_channels)
                    .with_heads(self.heads)
                    .init(device)?,
            );
            channels = width;
        }
        let head_in = if self.global_context.0 { 2 * width } else { width };
        let head = MlpConfig::new(vec![head_in, self.mlp_hidden, 1])
            .with_norm(MlpNorm::None)
            .init(device)?;
        Ok(PickNet3d {
            gats,
            head,
            in_channels: self.in_channels,
            input_scale: self.input_scale,
            global_context: self.global_context.0,
            softmax: self.output == PickOutput::Softmax,
        })
    }
}

/// 3DPickNet: `GAT → ReLU` × L, then a per-node MLP to one logit per node.
///
/// Input `[B, N, C]` node features whose first three channels are xyz in metres (each cloud is
/// centred on its centroid inside the network), the rest flow (m) and, for PickNet2, the
/// Gaussian channel; `edges` is the batched graph over the `B·N` rows ([`GraphEdges::repeat`]).
/// Output: logits `[B, N]` (use [`PickNet3d::probabilities`] at inference; train with
/// weighted BCE on the logits).
#[derive(Module, Debug)]
pub struct PickNet3d {
    /// The GATConv layers.
    pub gats: Vec<GatConv>,
    /// The per-node head (2 linear layers).
    pub head: Mlp,
    in_channels: usize,
    input_scale: f32,
    global_context: bool,
    /// [`PickOutput::Softmax`] (a `Module` field must be a module or a primitive).
    softmax: bool,
}

impl PickNet3d {
    /// Per-node logits `[B, N]`.
    pub fn forward(&self, features: Tensor<3>, edges: &GraphEdges) -> Result<Tensor<2>> {
        let [b, n] = check_cloud("PickNet3d node features", &features, self.in_channels)?;
        check_graph("PickNet3d graph", edges, b, n)?;
        let c = self.in_channels;
        let xyz = features.clone().narrow(2, 0, 3);
        let rest = features.narrow(2, 3, c - 3);
        let (xyz, _) = centre(xyz);
        let mut h: Tensor<2> =
            (Tensor::cat(vec![xyz, rest], 2) * self.input_scale).reshape([b * n, c]);
        for gat in &self.gats {
            h = relu(gat.forward(h, edges)?);
        }
        if self.global_context {
            let w = h.dims()[1];
            let per_cloud = h.reshape([b, n, w]);
            let pooled = per_cloud.clone().max_dim(1).expand([b, n, w]);
            h = Tensor::cat(vec![per_cloud, pooled], 2).reshape([b * n, 2 * w]);
        }
        Ok(self.head.forward(h)?.reshape([b, n]))
    }

    /// Input channels per node.
    pub fn in_channels(&self) -> usize {
        self.in_channels
    }

    /// How this net's logits are read ([`PickOutput`]).
    pub fn output(&self) -> PickOutput {
        if self.softmax { PickOutput::Softmax } else { PickOutput::Sigmoid }
    }

    /// Per-node pick probabilities `[B, N]`: the sigmoid of each logit, or for
    /// [`PickOutput::Softmax`] each node's share of the distribution (the "no pick" entry is
    /// 1 minus their sum).
    pub fn probabilities(&self, features: Tensor<3>, edges: &GraphEdges) -> Result<Tensor<2>> {
        let logits = self.forward(features, edges)?;
        Ok(match self.output() {
            PickOutput::Sigmoid => sigmoid(logits),
            PickOutput::Softmax => {
                let n = logits.dims()[1];
                with_no_pick_logit(logits).narrow(1, 0, n).exp()
            }
        })
    }
}

/// `log softmax([l_1, …, l_N, 0])` per row `[B, N + 1]`: [`PickOutput::Softmax`]'s
/// log-probabilities, the last column "no pick" (train on these with cross-entropy).
pub fn with_no_pick_logit(logits: Tensor<2>) -> Tensor<2> {
    let [b, _] = logits.dims();
    let zero = Tensor::<2>::zeros([b, 1], &logits.device());
    log_softmax(Tensor::cat(vec![logits, zero], 1), 1)
}

impl SavedModel for PickNet3d {
    type Config = PickNet3dConfig;
    const KIND: &'static str = "PickNet3d";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init(device)
    }
}

/// Configuration of a [`VisiblePickNet`]: a [`PickNet3dConfig`] and the kNN graph's `k`.
#[derive(Config, Debug, PartialEq)]
pub struct VisiblePickNetConfig {
    /// The network (PickNet1: 6 input channels `[xyz, flow]`; PickNet2: 7, with the Gaussian
    /// of the first pick).
    pub net: PickNet3dConfig,
    /// Neighbours of each point in the graph the GAT layers run on.
    #[config(default = 16)]
    pub knn: usize,
}

impl VisiblePickNetConfig {
    /// Builds the network with burn's / PyG's default initialisation.
    pub fn init(&self, device: &Device) -> Result<VisiblePickNet> {
        if self.knn == 0 {
            return Err(NetsError::Config {
                model: "VisiblePickNet",
                reason: "the kNN graph needs k of at least 1".into(),
            });
        }
        Ok(VisiblePickNet { net: self.net.init(device)?, knn: self.knn })
    }

    /// [`Self::init`] with the weights drawn from `seed` (same seed, same weights).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> Result<VisiblePickNet> {
        init_seeded(device, seed, |device| self.init(device))
    }
}

/// 3DPickNet on unlabelled points (a depth camera's cloud): the GAT layers run on the points'
/// own `k`-nearest-neighbour graph ([`VisiblePickNet::graph`]) in place of the simulator's mesh,
/// which a camera does not give. Its own kind in a weights file, so that a mesh-graph PickNet3d
/// is never run on points, nor this one on a mesh.
#[derive(Module, Debug)]
pub struct VisiblePickNet {
    /// The network.
    pub net: PickNet3d,
    knn: usize,
}

impl VisiblePickNet {
    /// The graph this net runs on for a batch of clouds (each of more than `k` points).
    pub fn graph(
        &self,
        clouds: &[Vec<nalgebra::Point3<f32>>],
        device: &Device,
    ) -> Result<GraphEdges> {
        knn_graph(clouds, self.knn, device)
    }

    /// Per-point logits `[B, N]` ([`PickNet3d::forward`]) on `graph` from [`Self::graph`].
    pub fn forward(&self, features: Tensor<3>, graph: &GraphEdges) -> Result<Tensor<2>> {
        self.net.forward(features, graph)
    }

    /// Per-point pick probabilities `[B, N]` ([`PickNet3d::probabilities`]).
    pub fn probabilities(&self, features: Tensor<3>, graph: &GraphEdges) -> Result<Tensor<2>> {
        self.net.probabilities(features, graph)
    }

    /// Neighbours per point of its graph.
    pub fn knn(&self) -> usize {
        self.knn
    }

    /// Input channels per point.
    pub fn in_channels(&self) -> usize {
        self.net.in_channels()
    }

    /// How its logits are read.
    pub fn output(&self) -> PickOutput {
        self.net.output()
    }
}

impl SavedModel for VisiblePickNet {
    type Config = VisiblePickNetConfig;
    const KIND: &'static str = "VisiblePickNet";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init(device)
    }
}
