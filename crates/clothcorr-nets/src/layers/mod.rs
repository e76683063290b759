//! Layers: each a burn [`Module`](burn::module::Module) whose docs give its formula and shapes.
//!
//! Conventions shared by every layer here:
//! - Point features are 2-D `[points, channels]` tensors; a batch of `B` clouds of `N` points is
//!   the row-major stack `[B * N, channels]` (cloud `b`, point `i` is row `b * N + i`), and a batch
//!   of graphs is their disjoint union. Keeping the hot tensors 2-D is deliberate: burn flex's
//!   `select`/`select_assign` on 2-D tensors are fast, its ≥ 3-D path is a per-element loop.
//! - Neighbour indices (kNN, ball query, 3-NN, edge lists) are inputs built once in plain Rust
//!   (`clothcorr-geom`) and wrapped in small validated index types ([`GraphEdges`],
//!   [`NeighbourIndex`]), so one graph serves several layers.
//! - Bad shapes or indices give a [`LayerError`] naming the problem, never a panic.
//! - The parameter names and layouts follow burn (`Linear` weights are `[in, out]`); the reference
//!   script `scripts/reference/make_fixtures.py` writes PyTorch weights under these names.

mod attention;
mod edge_conv;
mod edge_ops;
mod fused_attention;
mod gat;
mod graph_attention;
mod index;
mod mlp;
mod pointnet2;
mod simd;
mod softmax;

pub use attention::{
    AttentionOutput, BlockKind, CrossAttentionBlock, CrossAttentionBlockConfig, DcpLayerNorm,
    FeedForward, MultiHeadAttention,
};
pub use edge_conv::{Dgcnn, DgcnnConfig, EdgeConv, EdgeConvConfig, edge_features};
pub use edge_ops::EdgeOpsBackend;
pub use fused_attention::{SoftmaxAttentionBackend, softmax_attention};
pub use gat::{GatConv, GatConvConfig};
pub use graph_attention::GraphAttentionBackend;
pub use index::{GraphEdges, NeighbourIndex};
pub use mlp::{Mlp, MlpConfig, MlpNorm};
pub use pointnet2::{
    FeaturePropagation, FeaturePropagationConfig, InterpolationIndex, SetAbstraction,
    SetAbstractionConfig, SetAbstractionIndex,
};
pub use softmax::softmax_last_dim;

/// What went wrong when a layer was given input it cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayerError {
    /// A tensor has the wrong shape.
    #[error("{what}: expected shape {expected}, got {got:?}; {fix}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The shape given.
        got: Vec<usize>,
        /// How to fix it.
        fix: &'static str,
    },
    /// An index points outside the rows it indexes.
    #[error("{what}: index {index} is out of range for {len} rows; build the index for this cloud")]
    IndexOutOfRange {
        /// Which index array.
        what: &'static str,
        /// The offending index.
        index: usize,
        /// The number of rows it indexes.
        len: usize,
    },
    /// Something that must not be empty is.
    #[error("{what} is empty; {fix}")]
    Empty {
        /// What is empty.
        what: &'static str,
        /// How to fix it.
        fix: &'static str,
    },
    /// A layer configuration that cannot be built.
    #[error("invalid layer config: {0}")]
    Config(String),
}

/// Checks that a 2-D tensor has `channels` columns.
pub(crate) fn expect_channels(
    what: &'static str,
    dims: [usize; 2],
    rows: Option<usize>,
    channels: usize,
) -> Result<(), LayerError> {
    let rows_ok = rows.is_none_or(|r| r == dims[0]);
    if dims[1] != channels || !rows_ok {
        let expected = match rows {
            Some(r) => format!("[{r}, {channels}]"),
            None => format!("[_, {channels}]"),
        };
        return Err(LayerError::Shape {
            what,
            expected,
            got: dims.to_vec(),
            fix: "check the layer config against the input",
        });
    }
    Ok(())
}
