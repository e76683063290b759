//! Geometry shared by the clothcorr crates: rigid transforms, Kabsch fits, RANSAC alignment,
//! nearest neighbours, farthest point sampling, ball query, Gaussian heatmaps, and the planes
//! and clusters of a real camera's cloud.
//!
//! Conventions: right-handed, z up, metres, `f32` points as [`nalgebra::Point3`]. Functions take
//! slices of points and return indices into them; bad input (empty clouds, NaN, mismatched
//! lengths, impossible parameters) is a [`GeomError`], never a panic. Everything random takes a
//! seed and draws from a `ChaCha8Rng`, so the same seed gives the same bits.
//!
//! ```
//! use clothcorr_geom::{RansacConfig, SelfMatch, farthest_point_sampling, knn_self, ransac_rigid_from_flow};
//! use nalgebra::{Isometry3, Point3, Vector3};
//!
//! // A 10 × 10 patch of towel, turned by 90° in the goal; a quarter of the flow is wrong.
//! let obs: Vec<Point3<f32>> =
//!     (0..100).map(|k| Point3::new((k / 10) as f32 * 0.01, (k % 10) as f32 * 0.01, 0.0)).collect();
//! let goal_from_obs = Isometry3::new(Vector3::new(0.1, 0.0, 0.0), Vector3::z() * 1.5708);
//! let flow: Vec<Vector3<f32>> = obs
//!     .iter()
//!     .enumerate()
//!     .map(|(i, p)| if i % 4 == 0 { Vector3::new(0.2, 0.1, 0.0) } else { goal_from_obs * p - p })
//!     .collect();
//! let found = ransac_rigid_from_flow(&obs, &flow, &RansacConfig::default())?;
//! assert!(found.transform.rotation.angle_to(&goal_from_obs.rotation) < 1e-3);
//! assert_eq!(found.inlier_count, 75);
//!
//! let graph = knn_self(&obs, 5, SelfMatch::Include)?; // row i: [i, 4 nearest others]
//! assert_eq!(graph.row(55), &[55, 45, 54, 56, 65]);
//! let picked = farthest_point_sampling(&obs, 4, 0)?;
//! assert_eq!(picked.len(), 4);
//! # Ok::<(), clothcorr_geom::GeomError>(())
//! ```

mod cloud;
mod error;
mod fold;
mod neighbours;
mod plane;
mod ransac;
mod registration;
mod rigid;
mod sampling;

pub use cloud::{Aabb, bounding_box, centroid, gaussian_heatmap, mean_centred};
pub use error::GeomError;
pub use fold::{FoldFit, FoldLine, ransac_fold_line, ransac_fold_line_from_flow};
pub use neighbours::{
    BallQuery, InterpolationWeights, NearestPoints, Neighbours, SelfMatch, ball_query,
    interpolation_weights, knn, knn_self,
};
pub use plane::{Plane, PlaneFit, PlaneRansacConfig, euclidean_clusters, ransac_plane};
pub use ransac::{
    RansacConfig, RigidAlignment, ransac_rigid, ransac_rigid_from_flow, ransac_rigid_planar,
    ransac_rigid_planar_from_flow,
};
pub use registration::{IcpConfig, PartFit, icp_rigid_parts};
pub use rigid::{fit_rigid, fit_rigid_planar};
pub use sampling::farthest_point_sampling;
