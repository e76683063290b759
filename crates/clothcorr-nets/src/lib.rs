//! Point-cloud network layers (GATConv, EdgeConv/DGCNN, cross-attention, PointNet++) and the
//! models built from them (FlowNet3d, PickNet3d, CorrNet, actor/critic maps), in burn.

pub mod backend;
mod config_fields;
pub mod error;
pub mod layers;
pub mod loss;
pub mod models;
pub mod weights;

pub use error::NetsError;
