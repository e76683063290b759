use clothcorr_geom::GeomError;
use clothcorr_sim::SimError;

/// Errors of the vision crate. Each names the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// A camera or image size with a side of 0 or more than 8192 pixels.
    #[error("invalid image size {width} x {height}: each side must be 1 to 8192 pixels")]
    InvalidImageSize {
        /// The width asked for, in pixels.
        width: usize,
        /// The height asked for, in pixels.
        height: usize,
    },
    /// A vertical field of view (degrees) that is not strictly between 0 and 180.
    #[error(
        "invalid field of view {0}°: pass a vertical field of view strictly between 0 and 180 degrees"
    )]
    InvalidFieldOfView(f32),
    /// An intrinsics matrix K that is not finite, not upper triangular with `K[2][2] = 1`, or
    /// has a focal length that is not positive.
    #[error("invalid camera intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// A camera pose that is not finite, not a proper rigid transform, or (for a look-at pose) has
    /// the eye on the target or `up` along the viewing direction.
    #[error("invalid camera pose (world_from_camera): {0}")]
    InvalidPose(String),
    /// A camera JSON document that does not parse.
    #[error(
        "invalid camera file: {0}; expected JSON {{\"width\", \"height\", \"intrinsics\": 3x3, \"world_from_camera\": 4x4}}"
    )]
    CameraFile(String),
    /// A camera name that is neither a built-in camera nor a camera JSON file.
    #[error("unknown camera {0:?}: use `ffn`, `oblique` or the path of a camera JSON file")]
    UnknownCamera(String),
    /// A depth image whose size differs from its camera's, or images to tile or animate that
    /// differ in size from the first.
    #[error(
        "the depth image is {}x{} but the camera's is {}x{}; render with the same camera",
        image.0, image.1, camera.0, camera.1
    )]
    ImageSizeMismatch {
        /// The image's (width, height) in pixels.
        image: (usize, usize),
        /// The (width, height) in pixels it should have: the camera's, or the first image's.
        camera: (usize, usize),
    },
    /// A cloth state that does not fit its mesh or holds non-finite positions.
    #[error("invalid state: {0}")]
    Sim(#[from] SimError),
    /// A particle position (metres) that is NaN or infinite.
    #[error("{what} is not finite; pass finite coordinates in metres")]
    NotFinite {
        /// Which value, e.g. `position of particle 3`.
        what: String,
    },
    /// A visibility mask or goal whose length is not the particle count.
    #[error(
        "the mask (or goal) has {got} entries but there are {expected} particles; pass one per particle"
    )]
    MaskLength {
        /// The particle count.
        expected: usize,
        /// The mask's (or goal's) length.
        got: usize,
    },
    /// A depth image whose face buffer names a face the mesh lacks.
    #[error(
        "the depth image names face {face} but the mesh has {faces} faces; use the mesh it was rendered with"
    )]
    FaceOutOfRange {
        /// The face index in the image.
        face: u32,
        /// The mesh's face count.
        faces: usize,
    },
    /// A point cloud naming a particle the state lacks.
    #[error("point cloud names particle {particle} but there are {particles} particles")]
    ParticleOutOfRange {
        /// The particle index in the cloud.
        particle: u32,
        /// The state's particle count.
        particles: usize,
    },
    /// An empty point cloud or particle set where at least one point is needed (the camera sees no
    /// cloth, or covered area of no particles).
    #[error(
        "the point cloud is empty (the camera sees no cloth); check the camera pose and the state"
    )]
    EmptyCloud,
    /// A resample to 0 points, or to more than [`crate::MAX_RESAMPLED_POINTS`].
    #[error(
        "cannot resample to {0} points; pass 1 to {max} (a camera sees at most a few tens of \
         thousands; more would only repeat points)",
        max = crate::MAX_RESAMPLED_POINTS
    )]
    InvalidSampleCount(usize),
    /// A depth tolerance (metres) for visibility that is negative or not finite.
    #[error("invalid depth tolerance {0} m; pass a finite value >= 0")]
    InvalidTolerance(f32),
    /// A particle radius (metres) for covered area that is negative or not finite.
    #[error("invalid particle radius {0} m; pass a finite value >= 0")]
    InvalidRadius(f32),
    /// Particles lying on a line or a point in xy, so the covered-area grid has no area.
    #[error(
        "the particles' xy footprint is degenerate ({width} x {depth} m), so the covered-area grid \
         has zero-sized cells; covered area needs particles spread in both x and y"
    )]
    DegenerateFootprint {
        /// The footprint's extent in x, metres.
        width: f32,
        /// The footprint's extent in y, metres.
        depth: f32,
    },
    /// No images to tile or animate.
    #[error("no images given; pass at least one")]
    NoImages,
    /// An image or array that cannot be encoded (PNG, GIF or npz).
    #[error("image encoding failed: {0}")]
    Image(String),
    /// A file that cannot be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A cloud file (PLY, `.npy`, `.npz`, depth image) that cannot be read as one.
    #[error("{path}: {problem}")]
    CloudFile {
        /// The file.
        path: String,
        /// What is wrong with it, and the fix.
        problem: String,
    },
    /// A real camera's cloud in which no cloth is left once the table (and clutter) are
    /// removed.
    #[error("no cloth found in the cloud: {0}")]
    NoCloth(String),
    /// A geometry error (farthest-point sampling of a cloud).
    #[error(transparent)]
    Geom(#[from] GeomError),
}
