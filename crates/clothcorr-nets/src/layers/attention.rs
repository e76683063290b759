//! The DCP / TAX-Pose transformer block: one pre-norm encoder layer over the other cloud and one
//! pre-norm decoder layer over this cloud that cross-attends to the encoding.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::Serialize;

use super::{LayerError, softmax_attention, softmax_last_dim};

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
    /// `[B, N, d]` and the attention weights `[B, H, N, M]` (rows sum to 1). This materialises
    /// the `B·H·N·M` weights; [`MultiHeadAttention::forward_values`] does not.
    pub fn forward(
        &self,
        queries: Tensor<3>,
        context: Tensor<3>,
    ) -> Result<(Tensor<3>, Tensor<4>), LayerError> {
        let (q, k, v) = self.heads(queries, context)?;
        let attention = softmax_last_dim(q.matmul(k.swap_dims(2, 3)));
        let mixed = attention.clone().matmul(v);
        Ok((self.merge(mixed), attention))
    }

    /// The output of [`MultiHeadAttention::forward`] without the weights, through
    /// [`softmax_attention`]: blocks of query rows, never the whole `N × M` matrix, with a
    /// hand-written backward (the same values and gradients to rounding).
    pub fn forward_values(
        &self,
        queries: Tensor<3>,
        context: Tensor<3>,
    ) -> Result<Tensor<3>, LayerError> {
        let (q, k, v) = self.heads(queries, context)?;
        Ok(self.merge(softmax_attention(q, k, v)?))
    }

    /// Checks the inputs and projects them to the heads: `Q / √d_k` `[B, H, N, d_k]`, `K`,
    /// `V` `[B, H, M, d_k]`.
    fn heads(
        &self,
        queries: Tensor<3>,
        context: Tensor<3>,
    ) -> Result<(Tensor<4>, Tensor<4>, Tensor<4>), LayerError> {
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
        // Scaling Q (N × d_k values) instead of the N × M scores.
        let q = split(self.query.forward(queries) / (d_k as f64).sqrt(), n);
        let k = split(self.key.forward(context.clone()), m);
        let v = split(self.value.forward(context), m);
        Ok((q, k, v))
    }

    /// `concat_h(mixed_h) W_o` for `mixed` `[B, H, N, d_k]`.
    fn merge(&self, mixed: Tensor<4>) -> Tensor<3> {
        let [b, h, n, d_k] = mixed.dims();
        self.output.forward(mixed.swap_dims(1, 2).reshape([b, n, h * d_k]))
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

/// Which sublayers a [`CrossAttentionBlock`] has.
///
/// Serialised as `"cross"` / `"full"`. A config written before this setting existed has no such
/// field and reads as [`BlockKind::Full`], the only block there was, so its weights still load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// One pre-norm cross-attention and feed-forward, no self-attention (the thesis' `T` and the
    /// PyTorch comparison model): `x = φ + CrossAttn(q = LN(φ), k = v = LN(ψ))`,
    /// `x = x + FF(LN(x))`, `out = LN(x)`. One `N × M` attention.
    Cross,
    /// DCP's full transformer direction: encoder self-attention + feed-forward over the other
    /// cloud, decoder self-attention, cross-attention and feed-forward. Three attentions.
    Full,
}

crate::config_fields::absent_variant_reads_as!(BlockKind { Cross, Full } = Full);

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
    /// Which sublayers the block has (DCP's full block unless set).
    #[config(default = "BlockKind::Full")]
    pub kind: BlockKind,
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
/// A [`BlockKind::Cross`] block has no self-attention sublayers and no encoder feed-forward
/// (those fields are `None`): `mem = LN(ψ)`, then the decoder's cross-attention and
/// feed-forward. Every `LN` is its own [`DcpLayerNorm`]. DCP runs the same block both ways
/// (obs → goal and goal → obs) with shared weights; call [`CrossAttentionBlock::forward`] twice.
#[derive(Module, Debug)]
pub struct CrossAttentionBlock {
    /// Encoder self-attention (DCP: `model.encoder.layers.0.self_attn`); `None` in a `Cross`
    /// block, as are the other optional sublayers.
    pub encoder_self_attn: Option<MultiHeadAttention>,
    /// Encoder feed-forward.
    pub encoder_feed_forward: Option<FeedForward>,
    /// Pre-norm of the encoder self-attention sublayer.
    pub encoder_norm_self: Option<DcpLayerNorm>,
    /// Pre-norm of the encoder feed-forward sublayer.
    pub encoder_norm_feed_forward: Option<DcpLayerNorm>,
    /// The encoder's final norm: the norm of the keys / values of the cross-attention.
    pub encoder_norm: DcpLayerNorm,
    /// Decoder self-attention.
    pub decoder_self_attn: Option<MultiHeadAttention>,
    /// Decoder cross-attention (DCP: `src_attn`).
    pub decoder_cross_attn: MultiHeadAttention,
    /// Decoder feed-forward.
    pub decoder_feed_forward: FeedForward,
    /// Pre-norm of the decoder self-attention sublayer.
    pub decoder_norm_self: Option<DcpLayerNorm>,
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
        let full = self.kind == BlockKind::Full;
        Ok(CrossAttentionBlock {
            encoder_self_attn: full.then(attention),
            encoder_feed_forward: full.then(feed_forward),
            encoder_norm_self: full.then(norm),
            encoder_norm_feed_forward: full.then(norm),
            encoder_norm: norm(),
            decoder_self_attn: full.then(attention),
            decoder_cross_attn: attention(),
            decoder_feed_forward: feed_forward(),
            decoder_norm_self: full.then(norm),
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

    /// Which sublayers the block has.
    pub fn kind(&self) -> BlockKind {
        if self.decoder_self_attn.is_some() { BlockKind::Full } else { BlockKind::Cross }
    }

    /// Encodes `other` `[B, M, d]` and decodes `own` `[B, N, d]` against it, returning the
    /// cross-attention weights too (this materialises the `[B, H, N, M]` weights).
    pub fn forward(&self, own: Tensor<3>, other: Tensor<3>) -> Result<AttentionOutput, LayerError> {
        let mut weights = None;
        let embedding = self.decode(own, other, |attn, queries, memory| {
            let (mixed, attention) = attn.forward(queries, memory)?;
            weights = Some(attention);
            Ok(mixed)
        })?;
        let attention =
            weights.ok_or(LayerError::Config("the block ran no cross-attention".into()))?;
        Ok(AttentionOutput { embedding, attention })
    }

    /// [`CrossAttentionBlock::forward`]'s embedding without the weights: every attention takes
    /// [`softmax_attention`] (no `N × M` tensor is kept, and its backward is cheaper).
    pub fn forward_embedding(
        &self,
        own: Tensor<3>,
        other: Tensor<3>,
    ) -> Result<Tensor<3>, LayerError> {
        self.decode(own, other, |attn, queries, memory| attn.forward_values(queries, memory))
    }

    fn decode(
        &self,
        own: Tensor<3>,
        other: Tensor<3>,
        cross_attention: impl FnOnce(
            &MultiHeadAttention,
            Tensor<3>,
            Tensor<3>,
        ) -> Result<Tensor<3>, LayerError>,
    ) -> Result<Tensor<3>, LayerError> {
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
        let e = self_attention(other, &self.encoder_self_attn, &self.encoder_norm_self)?;
        let e = match (&self.encoder_feed_forward, &self.encoder_norm_feed_forward) {
            (Some(feed_forward), Some(norm)) => residual(e, norm, |h| feed_forward.forward(h))?,
            _ => e,
        };
        let memory = self.encoder_norm.forward(e)?;
        let x = self_attention(own, &self.decoder_self_attn, &self.decoder_norm_self)?;
        let x = residual(x, &self.decoder_norm_cross, |h| {
            cross_attention(&self.decoder_cross_attn, h, memory)
        })?;
        let x =
            residual(x, &self.decoder_norm_feed_forward, |h| self.decoder_feed_forward.forward(h))?;
        self.decoder_norm.forward(x)
    }
}

/// DCP's pre-norm residual sublayer `x + f(LN(x))`.
fn residual(
    x: Tensor<3>,
    norm: &DcpLayerNorm,
    f: impl FnOnce(Tensor<3>) -> Result<Tensor<3>, LayerError>,
) -> Result<Tensor<3>, LayerError> {
    let normed = norm.forward(x.clone())?;
    Ok(x + f(normed)?)
}

/// The self-attention sublayer `x + SelfAttn(LN(x))`, or `x` in a block without one.
fn self_attention(
    x: Tensor<3>,
    attention: &Option<MultiHeadAttention>,
    norm: &Option<DcpLayerNorm>,
) -> Result<Tensor<3>, LayerError> {
    match (attention, norm) {
        (Some(attention), Some(norm)) => {
            residual(x, norm, |h| attention.forward_values(h.clone(), h))
        }
        _ => Ok(x),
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
    use burn::tensor::TensorData;

    /// A fixed pseudo-random tensor (not from the backend's generator, which other tests seed).
    fn fixed(dims: [usize; 3], salt: f32, device: &Device) -> Tensor<3> {
        let len = dims.iter().product();
        let values: Vec<f32> = (0..len).map(|i| (i as f32 * 0.618 + salt).sin() * 1.5).collect();
        Tensor::from_data(TensorData::new(values, dims), device)
    }

    /// A block with seeded weights (under the crate's seeding lock).
    fn block(config: CrossAttentionBlockConfig, device: &Device) -> CrossAttentionBlock {
        crate::models::init_seeded(device, 7, |d| Ok(config.init(d)?)).unwrap()
    }

    /// Value and gradients (inputs and weights) of the attention output under a random linear
    /// functional, via `forward` (explicit weights) or `forward_values` (blocked op).
    fn attention_and_grads(
        attention: &MultiHeadAttention,
        queries: &Tensor<3>,
        context: &Tensor<3>,
        r: &Tensor<3>,
        blocked: bool,
    ) -> Vec<Vec<f32>> {
        let (q, c) = (queries.clone().require_grad(), context.clone().require_grad());
        let out = if blocked {
            attention.forward_values(q.clone(), c.clone()).unwrap()
        } else {
            attention.forward(q.clone(), c.clone()).unwrap().0
        };
        let grads = (out.clone() * r.clone()).sum().backward();
        let flat = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        let weight =
            |l: &Linear| l.weight.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        vec![
            flat(out),
            flat(q.grad(&grads).unwrap()),
            flat(c.grad(&grads).unwrap()),
            weight(&attention.query),
            weight(&attention.key),
            weight(&attention.value),
        ]
    }

    #[test]
    fn blocked_attention_equals_the_explicit_path_in_value_and_gradient() {
        let device = Device::flex().autodiff();
        let block = block(CrossAttentionBlockConfig::new(16), &device);
        // 2 × 4 heads × 300 keys: blocks of 27 query rows, so 203 queries span eight blocks (the
        // last one partial) and the backward accumulates dK, dV over them.
        let queries = fixed([2, 203, 16], 0.1, &device);
        let context = fixed([2, 300, 16], 0.2, &device);
        let r = fixed([2, 203, 16], 0.3, &device);
        let attention = &block.decoder_cross_attn;
        let explicit = attention_and_grads(attention, &queries, &context, &r, false);
        let blocked = attention_and_grads(attention, &queries, &context, &r, true);
        let names = ["output", "d queries", "d context", "d W_q", "d W_k", "d W_v"];
        for ((name, a), b) in names.iter().zip(&explicit).zip(&blocked) {
            let scale = a.iter().fold(0f32, |m, x| m.max(x.abs()));
            let error = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(scale > 0.0, "{name} is all zero");
            assert!(error <= 1e-4 * scale, "{name}: error {error:e} at scale {scale:e}");
        }
        // Without autodiff (inference) the same op gives the same values.
        let plain = attention
            .valid()
            .forward_values(queries.without_autodiff(), context.without_autodiff())
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let error = explicit[0].iter().zip(&plain).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(error < 1e-5, "inference differs by {error:e}");
    }

    #[test]
    fn a_cross_block_has_one_attention_and_old_configs_read_as_full() {
        let device = Device::flex();
        let cross = block(CrossAttentionBlockConfig::new(8).with_kind(BlockKind::Cross), &device);
        let full = block(CrossAttentionBlockConfig::new(8), &device);
        assert_eq!((cross.kind(), full.kind()), (BlockKind::Cross, BlockKind::Full));
        assert!(cross.num_params() < full.num_params() / 2);
        let own = fixed([1, 5, 8], 0.4, &device);
        let other = fixed([1, 7, 8], 0.5, &device);
        let out = cross.forward(own.clone(), other.clone()).unwrap();
        assert_eq!((out.embedding.dims(), out.attention.dims()), ([1, 5, 8], [1, 4, 5, 7]));
        let values = cross.forward_embedding(own, other).unwrap();
        let error = (values - out.embedding).abs().max().into_scalar::<f32>();
        assert!(error < 1e-6, "forward and forward_embedding differ by {error:e}");

        let old: CrossAttentionBlockConfig =
            serde_json::from_str(r#"{"d_model": 8, "heads": 4, "d_ff": null}"#).unwrap();
        assert_eq!(old.kind, BlockKind::Full);
        let json =
            serde_json::to_string(&CrossAttentionBlockConfig::new(8).with_kind(BlockKind::Cross))
                .unwrap();
        assert!(json.contains(r#""kind":"cross""#), "{json}");
        let back: CrossAttentionBlockConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back.kind, BlockKind::Cross);
        assert!(
            serde_json::from_str::<CrossAttentionBlockConfig>(
                r#"{"d_model": 8, "heads": 4, "d_ff": null, "kind": "half"}"#
            )
            .is_err()
        );
    }
}
