//! The DCP / TAX-Pose transformer block: one pre-norm encoder layer over the other cloud and one
//! pre-norm decoder layer over this cloud that cross-attends to the encoding.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Device, Tensor};

use super::{LayerError, softmax_last_dim};

/// DCP's layer norm: `γ ⊙ (x − mean) / (std + ε) + β` over the last dimension, with the
/// **unbiased** standard deviation and ε = 1e-6 added to the std (not to the variance), which is
/// what DCP and TAX-Pose train with — burn's `LayerNorm` differs in both.
#[derive(Module, Debug)]
pub struct DcpLayerNorm {
    /// Scale `γ`, `[d]` (DCP: `a_2`).
    pub gamma: Param<Tensor<1>>,
    /// Shift `β`, `[d]` (DCP: `b_2`).
    pub beta: Param<Tensor<1>>,
    epsilon: f64,
}

impl DcpLayerNorm {
    fn new(d_model: usize, device: &Device) -> Self {
        Self {
            gamma: Initializer::Ones.init([d_model], device),
            beta: Initializer::Zeros.init([d_model], device),
            epsilon: 1e-6,
        }
    }

    /// Normalises `x` `[B, N, d]` over `d`.
    pub fn forward(&self, x: Tensor<3>) -> Result<Tensor<3>, LayerError> {
        let d = x.dims()[2];
        check_width("layer norm input", &x, self.gamma.dims()[0])?;
        let mean = x.clone().mean_dim(2);
        let centred = x - mean;
        let variance = centred.clone().square().sum_dim(2) / (d.max(2) - 1) as f64;
        let std = variance.sqrt() + self.epsilon;
        Ok(centred / std * self.gamma.val().unsqueeze_dims::<3>(&[0, 1])
            + self.beta.val().unsqueeze_dims::<3>(&[0, 1]))
    }
}

/// Score-matrix size above which inference uses the fused attention kernel.
const FUSED_MIN_SCORES: usize = 512 * 512;

/// Multi-head scaled dot-product attention (DCP's `MultiHeadedAttention`, dropout off):
/// `Q = q W_q, K = kv W_k, V = kv W_v` split into `H` heads of `d_k = d / H`,
/// `A = softmax(Q Kᵀ / √d_k)` over the keys, output `concat_h(A V) W_o`.
#[derive(Module, Debug)]
pub struct MultiHeadAttention {
    /// Query projection `[d, d]` (DCP: `linears.0`).
    pub query: Linear,
    /// Key projection (DCP: `linears.1`).
    pub key: Linear,
    /// Value projection (DCP: `linears.2`).
    pub value: Linear,
    /// Output projection (DCP: `linears.3`).
    pub output: Linear,
    heads: usize,
}

impl MultiHeadAttention {
    fn new(d_model: usize, heads: usize, device: &Device) -> Self {
        let linear = || LinearConfig::new(d_model, d_model).init(device);
        Self { query: linear(), key: linear(), value: linear(), output: linear(), heads }
    }

    /// Attends from `queries` `[B, N, d]` to `context` `[B, M, d]`; returns the output
    /// `[B, N, d]` and the attention weights `[B, H, N, M]` (rows sum to 1).
    pub fn forward(
        &self,
        queries: Tensor<3>,
        context: Tensor<3>,
    ) -> Result<(Tensor<3>, Tensor<4>), LayerError> {
        let width = self.query.weight.dims()[0];
        check_width("attention queries", &queries, width)?;
        check_width("attention context", &context, width)?;
        let [b, n, d] = queries.dims();
        let [b_context, m, _] = context.dims();
        if b != b_context {
            return Err(LayerError::Shape {
                what: "attention context",
                expected: format!("batch size {b}"),
                got: context.dims().to_vec(),
                fix: "queries and context need the same batch size",
            });
        }
        let h = self.heads;
        let d_k = d / h;
        let split =
            |x: Tensor<3>, len: usize| -> Tensor<4> { x.reshape([b, len, h, d_k]).swap_dims(1, 2) };
        let q = split(self.query.forward(queries), n);
        let k = split(self.key.forward(context.clone()), m);
        let v = split(self.value.forward(context), m);
        let scores = q.matmul(k.swap_dims(2, 3)) / (d_k as f64).sqrt(); // [B, H, N, M]
        let attention = softmax_last_dim(scores);
        let mixed = attention.clone().matmul(v).swap_dims(1, 2).reshape([b, n, d]);
        Ok((self.output.forward(mixed), attention))
    }

    /// Like [`MultiHeadAttention::forward`] without returning the weights. Without autodiff
    /// (inference) and for more than 512² scores this takes burn's fused attention kernel
    /// (flash-style tiles on flex: the `N × M` matrix is never materialised); otherwise it is
    /// the same computation as `forward`.
    pub fn forward_values(
        &self,
        queries: Tensor<3>,
        context: Tensor<3>,
    ) -> Result<Tensor<3>, LayerError> {
        // Measured on flex (medians, interleaved): the fused kernel is slower than the explicit
        // path while its naive branch runs (≤ 256 K scores), ~27 % faster at 2000 × 2000.
        let scores = queries.dims()[1] * context.dims()[1];
        if queries.is_tracked() || context.is_tracked() || scores <= FUSED_MIN_SCORES {
            return Ok(self.forward(queries, context)?.0);
        }
        let width = self.query.weight.dims()[0];
        check_width("attention queries", &queries, width)?;
        check_width("attention context", &context, width)?;
        let [b, n, d] = queries.dims();
        let [b_context, m, _] = context.dims();
        if b != b_context {
            return Err(LayerError::Shape {
                what: "attention context",
                expected: format!("batch size {b}"),
                got: context.dims().to_vec(),
                fix: "queries and context need the same batch size",
            });
        }
        let h = self.heads;
        let d_k = d / h;
        let split =
            |x: Tensor<3>, len: usize| -> Tensor<4> { x.reshape([b, len, h, d_k]).swap_dims(1, 2) };
        let q = split(self.query.forward(queries), n);
        let k = split(self.key.forward(context.clone()), m);
        let v = split(self.value.forward(context), m);
        let options = AttentionModuleOptions { scale: None, softcap: None, is_causal: false };
        let mixed = attention(q, k, v, None, None, options).swap_dims(1, 2).reshape([b, n, d]);
        Ok(self.output.forward(mixed))
    }
}

/// DCP's position-wise feed-forward: `W_2 ReLU(W_1 x)`, `d → d_ff → d` (no norm, no dropout).
#[derive(Module, Debug)]
pub struct FeedForward {
    /// `[d, d_ff]` (DCP: `w_1`).
    pub w_1: Linear,
    /// `[d_ff, d]` (DCP: `w_2`).
    pub w_2: Linear,
}

impl FeedForward {
    /// Applies the feed-forward to `x` `[B, N, d]`.
    pub fn forward(&self, x: Tensor<3>) -> Result<Tensor<3>, LayerError> {
        check_width("feed-forward input", &x, self.w_1.weight.dims()[0])?;
        Ok(self.w_2.forward(relu(self.w_1.forward(x))))
    }
}

/// Configuration of a [`CrossAttentionBlock`] (DCP / TAX-Pose: 4 heads, `d_ff = 2 d`).
#[derive(Config, Debug)]
pub struct CrossAttentionBlockConfig {
    /// Embedding width `d` (512 in DCP / TAX-Pose).
    pub d_model: usize,
    /// Attention heads; must divide `d_model`.
    #[config(default = 4)]
    pub heads: usize,
    /// Feed-forward width; `None` means `2 d_model`.
    #[config(default = "None")]
    pub d_ff: Option<usize>,
}

/// What a [`CrossAttentionBlock`] returns.
#[derive(Debug, Clone)]
pub struct AttentionOutput {
    /// The decoded embedding of the own cloud, `[B, N, d]`. DCP / TAX-Pose add it to the input
    /// embedding (`φ + block(φ, ψ)`); that residual is the model's choice, not done here.
    pub embedding: Tensor<3>,
    /// The decoder's cross-attention weights from each own point to each point of the other
    /// cloud, per head, `[B, H, N, M]` (rows sum to 1): TAX-Pose's soft correspondence.
    pub attention: Tensor<4>,
}

/// One DCP `Transformer` direction (`n_blocks = 1`, dropout off), pre-norm residual sublayers
/// `x + f(LN(x))`:
///
/// ```text
/// encoder (other cloud ψ [B, M, d]):  e = ψ + SelfAttn(LN(ψ));  e = e + FF(LN(e));  mem = LN(e)
/// decoder (own cloud φ [B, N, d]):    x = φ + SelfAttn(LN(φ));
///                                     x = x + CrossAttn(q = LN(x), k = v = mem);
///                                     x = x + FF(LN(x));  out = LN(x)
/// ```
///
/// Every `LN` is its own [`DcpLayerNorm`]. DCP runs the same block both ways (obs → goal and
/// goal → obs) with shared weights; call [`CrossAttentionBlock::forward`] twice.
#[derive(Module, Debug)]
pub struct CrossAttentionBlock {
    /// Encoder self-attention (DCP: `model.encoder.layers.0.self_attn`).
    pub encoder_self_attn: MultiHeadAttention,
    /// Encoder feed-forward.
    pub encoder_feed_forward: FeedForward,
    /// Pre-norm of the encoder self-attention sublayer.
    pub encoder_norm_self: DcpLayerNorm,
    /// Pre-norm of the encoder feed-forward sublayer.
    pub encoder_norm_feed_forward: DcpLayerNorm,
    /// The encoder's final norm.
    pub encoder_norm: DcpLayerNorm,
    /// Decoder self-attention.
    pub decoder_self_attn: MultiHeadAttention,
    /// Decoder cross-attention (DCP: `src_attn`).
    pub decoder_cross_attn: MultiHeadAttention,
    /// Decoder feed-forward.
    pub decoder_feed_forward: FeedForward,
    /// Pre-norm of the decoder self-attention sublayer.
    pub decoder_norm_self: DcpLayerNorm,
    /// Pre-norm of the decoder cross-attention sublayer.
    pub decoder_norm_cross: DcpLayerNorm,
    /// Pre-norm of the decoder feed-forward sublayer.
    pub decoder_norm_feed_forward: DcpLayerNorm,
    /// The decoder's final norm.
    pub decoder_norm: DcpLayerNorm,
}

impl CrossAttentionBlockConfig {
    /// Builds the block with burn's default initialisation (norms start at identity).
    pub fn init(&self, device: &Device) -> Result<CrossAttentionBlock, LayerError> {
        let d = self.d_model;
        if d == 0 || self.heads == 0 || !d.is_multiple_of(self.heads) {
            return Err(LayerError::Config(format!(
                "cross-attention needs heads ({}) dividing d_model ({d})",
                self.heads
            )));
        }
        let d_ff = self.d_ff.unwrap_or(2 * d);
        let attention = || MultiHeadAttention::new(d, self.heads, device);
        let feed_forward = || FeedForward {
            w_1: LinearConfig::new(d, d_ff).init(device),
            w_2: LinearConfig::new(d_ff, d).init(device),
        };
        let norm = || DcpLayerNorm::new(d, device);
        Ok(CrossAttentionBlock {
            encoder_self_attn: attention(),
            encoder_feed_forward: feed_forward(),
            encoder_norm_self: norm(),
            encoder_norm_feed_forward: norm(),
            encoder_norm: norm(),
            decoder_self_attn: attention(),
            decoder_cross_attn: attention(),
            decoder_feed_forward: feed_forward(),
            decoder_norm_self: norm(),
            decoder_norm_cross: norm(),
            decoder_norm_feed_forward: norm(),
            decoder_norm: norm(),
        })
    }
}

impl CrossAttentionBlock {
    /// Embedding width `d`.
    pub fn d_model(&self) -> usize {
        self.encoder_norm.gamma.dims()[0]
    }

    /// Encodes `other` `[B, M, d]` and decodes `own` `[B, N, d]` against it.
    pub fn forward(&self, own: Tensor<3>, other: Tensor<3>) -> Result<AttentionOutput, LayerError> {
        let d = self.d_model();
        let [b, _, d_own] = own.dims();
        let [b_other, _, d_other] = other.dims();
        if d_own != d || d_other != d || b != b_other {
            return Err(LayerError::Shape {
                what: "cross-attention inputs",
                expected: format!("[B, N, {d}] and [B, M, {d}]"),
                got: [own.dims(), other.dims()].concat(),
                fix: "both clouds need the block's embedding width and the same batch size",
            });
        }
        let memory = self.encode(other)?;
        let normed = self.decoder_norm_self.forward(own.clone())?;
        let x = own + self.decoder_self_attn.forward_values(normed.clone(), normed)?;
        let (cross, attention) =
            self.decoder_cross_attn.forward(self.decoder_norm_cross.forward(x.clone())?, memory)?;
        let x = x + cross;
        let x = x.clone()
            + self.decoder_feed_forward.forward(self.decoder_norm_feed_forward.forward(x)?)?;
        Ok(AttentionOutput { embedding: self.decoder_norm.forward(x)?, attention })
    }

    fn encode(&self, other: Tensor<3>) -> Result<Tensor<3>, LayerError> {
        let normed = self.encoder_norm_self.forward(other.clone())?;
        let e = other + self.encoder_self_attn.forward_values(normed.clone(), normed)?;
        let e = e.clone()
            + self.encoder_feed_forward.forward(self.encoder_norm_feed_forward.forward(e)?)?;
        self.encoder_norm.forward(e)
    }
}

fn check_width(what: &'static str, x: &Tensor<3>, width: usize) -> Result<(), LayerError> {
    if x.dims()[2] != width {
        return Err(LayerError::Shape {
            what,
            expected: format!("[B, N, {width}]"),
            got: x.dims().to_vec(),
            fix: "the last dimension must be the embedding width",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn inference_with_the_fused_kernel_equals_the_training_path() {
        let train = Device::flex().autodiff();
        let block = CrossAttentionBlockConfig::new(16).init(&train).unwrap();
        let own = Tensor::<3>::random([1, 520, 16], Distribution::Default, &train);
        let other = Tensor::<3>::random([1, 600, 16], Distribution::Default, &train);
        // 520 × 600 scores exceed flex's naive budget: this checks its flash path.
        let trained = block.forward(own.clone(), other.clone()).unwrap();
        let plain = Device::flex();
        let inference = block
            .valid()
            .forward(own.without_autodiff().to_device(&plain), other.without_autodiff())
            .unwrap();
        let difference = (trained.embedding.without_autodiff() - inference.embedding)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(difference < 1e-5, "fused and explicit attention differ by {difference:e}");
    }
}
