use clothcorr_geom::GeomError;
use clothcorr_sim::SimError;

/// Errors of the vision crate. Each names the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    #[error("invalid image size {width} x {height}: each side must be 1 to 8192 pixels")]
    InvalidImageSize { width: usize, height: usize },
    #[error(
        "invalid field of view {0}°: pass a vertical field of view strictly between 0 and 180 degrees"
    )]
    InvalidFieldOfView(f32),
    #[error("invalid camera intrinsics: {0}")]
    InvalidIntrinsics(String),
    #[error("invalid camera pose (world_from_camera): {0}")]
    InvalidPose(String),
    #[error(
        "invalid camera file: {0}; expected JSON {{\"width\", \"height\", \"intrinsics\": 3x3, \"world_from_camera\": 4x4}}"
    )]
    CameraFile(String),
    #[error("unknown camera {0:?}: use `ffn`, `oblique` or the path of a camera JSON file")]
    UnknownCamera(String),
    #[error(
        "the depth image is {}x{} but the camera's is {}x{}; render with the same camera",
        image.0, image.1, camera.0, camera.1
    )]
    ImageSizeMismatch { image: (usize, usize), camera: (usize, usize) },
    #[error("invalid state: {0}")]
    Sim(#[from] SimError),
    #[error("{what} is not finite; pass finite coordinates in metres")]
    NotFinite { what: String },
    #[error(
        "the mask (or goal) has {got} entries but there are {expected} particles; pass one per particle"
    )]
    MaskLength { expected: usize, got: usize },
    #[error(
        "the depth image names face {face} but the mesh has {faces} faces; use the mesh it was rendered with"
    )]
    FaceOutOfRange { face: u32, faces: usize },
    #[error("point cloud names particle {particle} but there are {particles} particles")]
    ParticleOutOfRange { particle: u32, particles: usize },
    #[error(
        "the point cloud is empty (the camera sees no cloth); check the camera pose and the state"
    )]
    EmptyCloud,
    #[error("cannot resample to 0 points; pass n >= 1")]
    InvalidSampleCount,
    #[error("invalid depth tolerance {0} m; pass a finite value >= 0")]
    InvalidTolerance(f32),
    #[error("invalid particle radius {0} m; pass a finite value >= 0")]
    InvalidRadius(f32),
    #[error(
        "the particles' xy footprint is degenerate ({width} x {depth} m), so the covered-area grid \
         has zero-sized cells; covered area needs particles spread in both x and y"
    )]
    DegenerateFootprint { width: f32, depth: f32 },
    #[error("no images given; pass at least one")]
    NoImages,
    #[error("image encoding failed: {0}")]
    Image(String),
    #[error("writing {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error(transparent)]
    Geom(#[from] GeomError),
}
