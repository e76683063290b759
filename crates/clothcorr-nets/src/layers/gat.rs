//! Graph attention convolution, exactly as PyG's `GATConv` (Veličković et al. 2018).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::leaky_relu;
use burn::tensor::{Device, IndexingUpdateOp, Tensor};

use super::{GraphEdges, LayerError, expect_channels};

/// Configuration of a [`GatConv`] (PyG's defaults).
#[derive(Config, Debug)]
pub struct GatConvConfig {
    /// Input channels per node.
    pub in_channels: usize,
    /// Output channels per head, `C`.
    pub out_channels: usize,
    /// Attention heads, `H`.
    #[config(default = 1)]
    pub heads: usize,
    /// Concatenate the heads (`[N, H·C]`) or average them (`[N, C]`).
    #[config(default = true)]
    pub concat: bool,
    /// Slope of the LeakyReLU on the attention logits.
    #[config(default = 0.2)]
    pub negative_slope: f64,
    /// Whether to add a learnt bias to the output.
    #[config(default = true)]
    pub bias: bool,
}

/// PyG's `GATConv` on a [`GraphEdges`] edge list (one self-loop per node, dropout off):
///
/// ```text
/// x'_j   = W x_j                                    (N, H, C)   W: lin.weight [in, H·C], no bias
/// e_ij   = LeakyReLU_0.2(a_srcᵀ x'_j + a_dstᵀ x'_i)  per head, for each edge j → i
/// α_ij   = softmax_j(e_ij) over i's incoming edges (self-loop included)
/// out_i  = Σ_j α_ij x'_j                            (N, H, C)
/// y_i    = concat_h out_i  or  mean_h out_i,  + bias
/// ```
///
/// Input `[N, in]` (a batch of graphs is one disjoint union), output `[N, H·C]` (concat) or
/// `[N, C]`. The softmax is computed per edge with `select` / `select_assign` on 2-D tensors
/// (gather the node terms per edge, scatter-max for the shift, scatter-add for the denominator
/// and the messages), so the cost is linear in the number of edges.
#[derive(Module, Debug)]
pub struct GatConv {
    /// Shared node projection `W`, `[in, H·C]`, no bias (PyG: `lin`).
    pub lin: Linear,
    /// Source attention vector per head, `[H, C]` (PyG: `att_src` `[1, H, C]`).
    pub att_src: Param<Tensor<2>>,
    /// Target attention vector per head, `[H, C]` (PyG: `att_dst`).
    pub att_dst: Param<Tensor<2>>,
    /// Output bias, `[H·C]` (concat) or `[C]` (PyG: `bias`).
    pub bias: Option<Param<Tensor<1>>>,
    heads: usize,
    out_channels: usize,
    concat: bool,
    negative_slope: f64,
}

impl GatConvConfig {
    /// Builds the layer with PyG's initialisation (Glorot for `W` and the attention vectors,
    /// zero bias).
    pub fn init(&self, device: &Device) -> Result<GatConv, LayerError> {
        if self.in_channels == 0 || self.out_channels == 0 || self.heads == 0 {
            return Err(LayerError::Config(format!(
                "GATConv needs non-zero in_channels, out_channels and heads, got {self:?}"
            )));
        }
        let (h, c) = (self.heads, self.out_channels);
        let glorot = Initializer::XavierUniform { gain: 1.0 };
        let lin = LinearConfig::new(self.in_channels, h * c)
            .with_bias(false)
            .with_initializer(glorot.clone())
            .init(device);
        let att_src = glorot.init_with([h, c], Some(h), Some(c), device);
        let att_dst = glorot.init_with([h, c], Some(h), Some(c), device);
        let bias_len = if self.concat { h * c } else { c };
        let bias = self.bias.then(|| Initializer::Zeros.init([bias_len], device));
        Ok(GatConv {
            lin,
            att_src,
            att_dst,
            bias,
            heads: h,
            out_channels: c,
            concat: self.concat,
            negative_slope: self.negative_slope,
        })
    }
}

impl GatConv {
    /// Output channels: `H·C` when concatenating heads, else `C`.
    pub fn output_channels(&self) -> usize {
        if self.concat { self.heads * self.out_channels } else { self.out_channels }
    }

    /// Applies the layer to node features `x` `[N, in]` on `edges` (`N` nodes).
    pub fn forward(&self, x: Tensor<2>, edges: &GraphEdges) -> Result<Tensor<2>, LayerError> {
        let n = edges.num_nodes();
        let in_channels = self.lin.weight.dims()[0];
        expect_channels("GATConv node features", x.dims(), Some(n), in_channels)?;
        let (h, c) = (self.heads, self.out_channels);
        let e = edges.num_edges();
        let device = x.device();
        let src = edges.sources().clone();
        let dst = edges.targets().clone();

        let projected = self.lin.forward(x); // [N, H·C]
        let per_head: Tensor<3> = projected.clone().reshape([n, h, c]);
        let score = |att: &Param<Tensor<2>>| -> Tensor<2> {
            (per_head.clone() * att.val().unsqueeze_dim::<3>(0)).sum_dim(2).reshape([n, h])
        };
        let alpha_src = score(&self.att_src);
        let alpha_dst = score(&self.att_dst);

        let logits = leaky_relu(
            alpha_src.select(0, src.clone()) + alpha_dst.select(0, dst.clone()),
            self.negative_slope,
        ); // [E, H]
        // The per-target max only shifts the softmax for stability: it cancels exactly, so it
        // is detached (and scatter-max has no usable gradient anyway).
        let shift = Tensor::<2>::full([n, h], f32::MIN, &device).select_assign(
            0,
            dst.clone(),
            logits.clone().detach(),
            IndexingUpdateOp::Max,
        );
        let weights = (logits - shift.select(0, dst.clone())).exp(); // [E, H]
        let denominator = Tensor::<2>::zeros([n, h], &device).select_assign(
            0,
            dst.clone(),
            weights.clone(),
            IndexingUpdateOp::Add,
        );
        let attention = weights / denominator.select(0, dst.clone()); // [E, H]

        let messages: Tensor<3> = projected.select(0, src).reshape([e, h, c]);
        let messages: Tensor<2> = (messages * attention.unsqueeze_dim::<3>(2)).reshape([e, h * c]);
        let out = Tensor::<2>::zeros([n, h * c], &device).select_assign(
            0,
            dst,
            messages,
            IndexingUpdateOp::Add,
        );
        let out =
            if self.concat { out } else { out.reshape([n, h, c]).mean_dim(1).reshape([n, c]) };
        Ok(match &self.bias {
            Some(bias) => out + bias.val().unsqueeze_dim::<2>(0),
            None => out,
        })
    }
}
