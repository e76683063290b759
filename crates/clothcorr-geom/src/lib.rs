//! Geometry shared by the clothcorr crates: rigid transforms, Kabsch fits, RANSAC alignment,
//! nearest neighbours, farthest point sampling, ball query and Gaussian heatmaps.
//!
//! Conventions: right-handed, z up, metres, `f32` points as [`nalgebra::Point3`]. Functions take
//! slices of points and return indices into them; bad input (empty clouds, NaN, mismatched
//! lengths, impossible parameters) is a [`GeomError`], never a panic. Everything random takes a
//! seed and draws from a `ChaCha8Rng`, so the same seed gives the same bits.

mod cloud;
mod error;
mod neighbours;
mod ransac;
mod rigid;
mod sampling;

pub use cloud::{Aabb, bounding_box, centroid, gaussian_heatmap, mean_centred};
pub use error::GeomError;
pub use neighbours::{
    BallQuery, InterpolationWeights, Neighbours, SelfMatch, ball_query, interpolation_weights, knn,
    knn_self,
};
pub use ransac::{
    RansacConfig, RigidAlignment, ransac_rigid, ransac_rigid_from_flow, ransac_rigid_planar,
    ransac_rigid_planar_from_flow,
};
pub use rigid::{fit_rigid, fit_rigid_planar};
pub use sampling::farthest_point_sampling;
