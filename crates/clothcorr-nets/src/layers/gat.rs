//! Graph attention convolution, exactly as PyG's `GATConv` (Veličković et al. 2018).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::graph_attention::graph_attention;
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
/// `[N, C]`. The edge softmax and the aggregation are one op that walks each node's incoming
/// edges once (`graph_attention.rs`, with its own backward), so the cost is linear in the
/// number of edges.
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
        let projected = self.lin.forward(x); // [N, H·C]
        let per_head: Tensor<3> = projected.clone().reshape([n, h, c]);
        let score = |att: &Param<Tensor<2>>| -> Tensor<2> {
            (per_head.clone() * att.val().unsqueeze_dim::<3>(0)).sum_dim(2).reshape([n, h])
        };
        let (alpha_src, alpha_dst) = (score(&self.att_src), score(&self.att_dst));
        let out =
            graph_attention(projected, alpha_src, alpha_dst, edges.incoming(), self.negative_slope);
        let out =
            if self.concat { out } else { out.reshape([n, h, c]).mean_dim(1).reshape([n, c]) };
        Ok(match &self.bias {
            Some(bias) => out + bias.val().unsqueeze_dim::<2>(0),
            None => out,
        })
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::tensor::activation::leaky_relu;
    use burn::tensor::{Device, IndexingUpdateOp, Tensor, TensorData};

    use super::{GatConv, GatConvConfig, GraphEdges};

    /// The layer's aggregation written with tensor ops (gathers and scatters per edge), as it
    /// was before the fused op: the reference the fused op must reproduce.
    fn forward_by_tensor_ops(conv: &GatConv, x: Tensor<2>, edges: &GraphEdges) -> Tensor<2> {
        let (n, h, c) = (edges.num_nodes(), conv.heads, conv.out_channels);
        let (e, device) = (edges.num_edges(), x.device());
        let (src, dst) = (edges.sources().clone(), edges.targets().clone());
        let projected = conv.lin.forward(x);
        let per_head: Tensor<3> = projected.clone().reshape([n, h, c]);
        let score = |att: &Param<Tensor<2>>| -> Tensor<2> {
            (per_head.clone() * att.val().unsqueeze_dim::<3>(0)).sum_dim(2).reshape([n, h])
        };
        let (alpha_src, alpha_dst) = (score(&conv.att_src), score(&conv.att_dst));
        let logits = leaky_relu(
            alpha_src.select(0, src.clone()) + alpha_dst.select(0, dst.clone()),
            conv.negative_slope,
        );
        let shift = Tensor::<2>::full([n, h], f32::MIN, &device).select_assign(
            0,
            dst.clone(),
            logits.clone().detach(),
            IndexingUpdateOp::Max,
        );
        let weights = (logits - shift.select(0, dst.clone())).exp();
        let denominator = Tensor::<2>::zeros([n, h], &device).select_assign(
            0,
            dst.clone(),
            weights.clone(),
            IndexingUpdateOp::Add,
        );
        let attention = weights / denominator.select(0, dst.clone());
        let messages: Tensor<3> = projected.select(0, src).reshape([e, h, c]);
        let messages: Tensor<2> = (messages * attention.unsqueeze_dim::<3>(2)).reshape([e, h * c]);
        let out = Tensor::<2>::zeros([n, h * c], &device).select_assign(
            0,
            dst,
            messages,
            IndexingUpdateOp::Add,
        );
        let out =
            if conv.concat { out } else { out.reshape([n, h, c]).mean_dim(1).reshape([n, c]) };
        match &conv.bias {
            Some(bias) => out + bias.val().unsqueeze_dim::<2>(0),
            None => out,
        }
    }

    /// A two-graph batch with uneven degrees (a hub, a chain, an isolated node), scattered edge
    /// order, features of a few magnitudes, and a layer with a non-zero bias.
    fn case(device: &Device, concat: bool) -> (GatConv, Tensor<2>, GraphEdges) {
        let edges: Vec<[usize; 2]> = vec![
            [1, 0],
            [2, 0],
            [3, 0],
            [4, 0],
            [5, 0],
            [0, 1],
            [2, 1],
            [6, 5],
            [5, 6],
            [3, 2],
            [8, 9],
            [9, 10],
            [10, 11],
            [11, 8],
            [13, 12],
            [12, 13],
            [9, 8],
            [10, 8],
        ];
        let graph = GraphEdges::with_self_loops(15, &edges, device).unwrap();
        let mut conv =
            GatConvConfig::new(5, 4).with_heads(3).with_concat(concat).init(device).unwrap();
        let width = conv.output_channels();
        let bias: Vec<f32> = (0..width).map(|i| 0.1 * i as f32 - 0.3).collect();
        conv.bias =
            Some(Param::from_tensor(Tensor::from_data(TensorData::new(bias, [width]), device)));
        let values: Vec<f32> =
            (0..15 * 5).map(|i| (i as f32 * 0.37).sin() * (1 + i % 7) as f32).collect();
        let x = Tensor::<2>::from_data(TensorData::new(values, [15, 5]), device);
        (conv, x, graph)
    }

    fn read(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_fused_forward_gives_the_tensor_ops_bits() {
        let device = Device::default();
        for concat in [true, false] {
            let (conv, x, graph) = case(&device, concat);
            let fused = read(conv.forward(x.clone(), &graph).unwrap());
            assert!(fused.iter().any(|&v| v != 0.0));
            assert_eq!(fused, read(forward_by_tensor_ops(&conv, x, &graph)), "concat {concat}");
        }
    }

    #[test]
    fn the_fused_backward_matches_autodiff_of_the_tensor_ops() {
        let device = Device::default().autodiff();
        for concat in [true, false] {
            let (conv, x, graph) = case(&device, concat);
            let x = x.require_grad();
            let weights = |t: &Tensor<2>| {
                let [r, c] = t.dims();
                let w: Vec<f32> = (0..r * c).map(|i| (i as f32 * 0.91).cos()).collect();
                Tensor::<2>::from_data(TensorData::new(w, [r, c]), &device)
            };
            let grads_of = |out: Tensor<2>| {
                let grads = (out.clone() * weights(&out)).sum().backward();
                let param = |p: &Param<Tensor<2>>| read(p.val().grad(&grads).unwrap());
                let weight = read(conv.lin.weight.val().grad(&grads).unwrap());
                [read(x.grad(&grads).unwrap()), weight, param(&conv.att_src), param(&conv.att_dst)]
            };
            let fused = grads_of(conv.forward(x.clone(), &graph).unwrap());
            let reference = grads_of(forward_by_tensor_ops(&conv, x.clone(), &graph));
            for (k, (a, b)) in fused.iter().zip(&reference).enumerate() {
                let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
                assert!(scale > 0.0, "gradient {k} vanished");
                for (u, v) in a.iter().zip(b) {
                    assert!(
                        (u - v).abs() <= 1e-5 * scale,
                        "gradient {k}: {u} vs {v}, concat {concat}"
                    );
                }
            }
        }
    }
}
