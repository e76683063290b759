//! One observation of a state: depth image, visibility mask and visible point cloud, and its
//! `.npz` file.

use std::path::Path;

use clothcorr_sim::{ClothMesh, ClothState};
use ndarray::{Array1, Array2};

use crate::{
    DepthImage, DepthRenderer, PinholeCamera, VisibilityRule, VisiblePointCloud, VisionError,
    visible_particles,
};

/// Where the points of the visible cloud come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CloudSource {
    /// Back-projected depth pixels (what a real depth camera gives); the particle of a point is
    /// the nearest vertex of the triangle seen at that pixel.
    #[default]
    Pixels,
    /// The visible particles themselves.
    Particles,
}

/// How to observe a state.
#[derive(Debug, Clone, PartialEq)]
pub struct ObserveOptions {
    /// Where the points of the visible cloud come from (default: depth pixels).
    pub source: CloudSource,
    /// Resample the cloud to exactly this many points (`None`: keep all).
    pub n: Option<usize>,
    /// Seed of the resampling.
    pub seed: u64,
    /// Which particles count as visible.
    pub visibility: VisibilityRule,
}

impl Default for ObserveOptions {
    fn default() -> Self {
        Self {
            source: CloudSource::Pixels,
            n: None,
            seed: 0,
            visibility: VisibilityRule::default(),
        }
    }
}

/// What the camera gives of one state.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    /// The rendered depth image.
    pub depth: DepthImage,
    /// Visibility mask over particles.
    pub visible: Vec<bool>,
    /// The visible point cloud (world coordinates, metres), resampled if
    /// [`ObserveOptions::n`] says so.
    pub cloud: VisiblePointCloud,
}

/// Renders `state`, computes the visibility mask and the (optionally resampled) visible cloud.
pub fn observe(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    state: &ClothState,
    options: &ObserveOptions,
) -> Result<CameraView, VisionError> {
    let mut depth = DepthImage::new(camera.width(), camera.height());
    DepthRenderer::new().render_into(camera, mesh, state, &mut depth)?;
    let visible = visible_particles(camera, &depth, mesh, state, options.visibility)?;
    let cloud = match options.source {
        CloudSource::Pixels => VisiblePointCloud::from_depth(camera, &depth, mesh, state)?,
        CloudSource::Particles => VisiblePointCloud::from_particles(&state.positions, &visible)?,
    };
    let cloud = match options.n {
        Some(n) => cloud.resample(n, options.seed)?,
        None => cloud,
    };
    Ok(CameraView { depth, visible, cloud })
}

/// Writes an observation to `path` (atomically) with the keys
/// `depth` (H, W) f32 metres (0 = no cloth), `visible` (N,) bool, `points` (M, 3) f32 metres
/// (world frame), `point_particle` (M,) i32, `intrinsics` (3, 3) f32 and `world_from_camera`
/// (4, 4) f32.
pub fn save_observation_npz(
    path: &Path,
    camera: &PinholeCamera,
    obs: &CameraView,
) -> Result<(), VisionError> {
    let shape_err = |e: ndarray::ShapeError| VisionError::Image(e.to_string());
    let depth =
        Array2::from_shape_vec((obs.depth.height(), obs.depth.width()), obs.depth.depth().to_vec())
            .map_err(shape_err)?;
    let visible = Array1::from_vec(obs.visible.clone());
    let points = Array2::from_shape_vec(
        (obs.cloud.len(), 3),
        obs.cloud.points.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
    )
    .map_err(shape_err)?;
    let particle: Array1<i32> = obs.cloud.particle.iter().map(|&k| k as i32).collect();
    let k = camera.intrinsics();
    let t = camera.world_from_camera_matrix();
    let intrinsics = Array2::from_shape_fn((3, 3), |(r, c)| k[(r, c)]);
    let world_from_camera = Array2::from_shape_fn((4, 4), |(r, c)| t[(r, c)]);
    clothcorr_io::write_npz_atomic(path, |npz| {
        npz.add("depth", &depth)?;
        npz.add("visible", &visible)?;
        npz.add("points", &points)?;
        npz.add("point_particle", &particle)?;
        npz.add("intrinsics", &intrinsics)?;
        npz.add("world_from_camera", &world_from_camera)
    })
    .map_err(|source| VisionError::Io { path: path.display().to_string(), source })
}
