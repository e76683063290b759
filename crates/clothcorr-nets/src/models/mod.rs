//! Models assembled from the layers, with serde configs and safetensors weights.
//!
//! Every model takes batches as `[B, N, C]` tensors plus the index structures it needs (a
//! batched [`GraphEdges`](crate::layers::GraphEdges) over the `B·N` rows for the graph models),
//! checks them (shape, emptiness, NaN) and returns a [`NetsError`](crate::NetsError) on bad
//! input.

mod common;
mod corrnet;
mod flownet;
mod hac;
mod picknet;

pub use common::{clouds_tensor, init_seeded, knn_index, mesh_graph};
pub use corrnet::{CorrNet, CorrNetConfig, CorrNetOutput};
pub use flownet::{FlowNet3d, FlowNet3dConfig, weighted_flow_loss};
pub use hac::{
    ActorMap, CriticMap, HacMapConfig, PointNet2Config, PointNet2Index, PointNet2Segmentation,
};
pub use picknet::{PickNet3d, PickNet3dConfig};
