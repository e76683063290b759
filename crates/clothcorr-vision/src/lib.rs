//! What a robot sees of the cloth: a pinhole depth camera, visible point clouds, RGB renders and
//! image grids, and the covered area.
//!
//! ```
//! use clothcorr_sim::{ClothMesh, ClothState};
//! use clothcorr_vision::{PinholeCamera, observe, ObserveOptions};
//!
//! let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
//! let state = ClothState::flat(&mesh, 0.00625);
//! let camera = PinholeCamera::fabricflownet(); // straight down from 0.65 m, 45°, 200 × 200
//! let obs = observe(&camera, &mesh, &state, &ObserveOptions { n: Some(400), ..Default::default() })?;
//! assert_eq!(obs.cloud.len(), 400);
//! assert!(obs.visible.iter().all(|&v| v)); // a flat towel is fully visible
//! # Ok::<(), clothcorr_vision::VisionError>(())
//! ```
//!
//! Frames: world right-handed, z up, table z = 0, metres; camera frame and pixel conventions
//! as in [`camera`].

pub mod camera;
mod cloud_file;
mod coverage;
mod depth;
mod error;
mod observation;
mod render;
mod table_frame;
mod visibility;

/// The most points a cloud may be resampled to (2²⁰): the camera sees about 12 000 points of the
/// default towel, so a larger `n` would only repeat them (and `observe --n 10⁸` would write
/// gigabytes).
pub const MAX_RESAMPLED_POINTS: usize = 1 << 20;

pub use camera::{CameraFile, CameraPreset, PinholeCamera, intrinsics_from_fov};
pub use cloud_file::{
    CloudFormat, DepthInput, DepthMap, Intrinsics, LoadedCloud, MAX_CLOUD_POINTS, PlyEncoding,
    depth_points, read_cloud, read_depth_npy, read_depth_png, read_float_npy, read_ply,
    read_points_npy, write_depth_png, write_ply,
};
pub use coverage::{
    COVERAGE_GRID, covered_area, normalized_coverage, normalized_improvement, softgym_flatten_area,
};
pub use depth::{DepthImage, DepthRenderer, NEAR_PLANE, NO_FACE, render_depth};
pub use error::VisionError;
pub use observation::{CameraView, CloudSource, ObserveOptions, observe, save_observation_npz};
pub use render::{
    PickPlaceMark, ReportRow, TABLE_COLOUR, TOP_COLOUR, UNDERSIDE_COLOUR, draw_pick_place,
    encode_gif, encode_png, render_cloud, render_report, render_rgb, save_episode_gif, save_gif,
    save_png, tile,
};
pub use table_frame::{
    TableFit, TableFrameCloud, TableFrameOptions, TableFrameReport, TableMode, to_table_frame,
};
pub use visibility::{
    SOFTGYM_DEPTH_TOLERANCE, VisibilityRule, VisiblePointCloud, visible_particles,
};
