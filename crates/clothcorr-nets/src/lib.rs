//! Point-cloud network layers (GATConv, EdgeConv/DGCNN, cross-attention, PointNet++) and the
//! models built from them (FlowNet3d, PickNet3d, CorrNet, actor/critic maps), in burn.

pub mod layers;
pub mod loss;
