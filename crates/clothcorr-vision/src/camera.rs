//! The pinhole depth camera.
//!
//! Frames and conventions (the same as OpenCV and ROS optical frames, so a calibrated real camera
//! plugs in unchanged):
//! - **camera frame**: origin at the optical centre, +x to the right of the image, +y down the
//!   image, +z along the optical axis (into the scene);
//! - **depth** is the z coordinate in the camera frame (distance along the optical axis, not
//!   along the ray), in metres;
//! - **pixels**: column `u` (0 at the left), row `v` (0 at the top); pixel `(u, v)` is centred on
//!   image coordinates `(u, v)`, so a centred principal point is `((W − 1)/2, (H − 1)/2)`;
//! - `[u, v, 1]ᵀ · z = K · p_camera` with `K` = [`PinholeCamera::intrinsics`], and
//!   `p_world = world_from_camera · p_camera`.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::VisionError;

/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: usize = 8192;

/// A pinhole camera: image size, intrinsics `K` and pose `world_from_camera`.
#[derive(Debug, Clone, PartialEq)]
pub struct PinholeCamera {
    width: usize,
    height: usize,
    intrinsics: Matrix3<f32>,
    world_from_camera: Isometry3<f32>,
}

/// The cameras known by name (`--camera NAME`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraPreset {
    /// FabricFlowNet's: straight down from 0.65 m above the table centre, 45° field of view,
    /// image x along world +x and image up along world +y.
    FabricFlowNet,
    /// An oblique view for pictures: from (0, −0.5, 0.5) m looking at the table centre, 45° field
    /// of view.
    Oblique,
}

impl CameraPreset {
    /// All presets with their names, for help texts.
    pub const ALL: [(&'static str, CameraPreset); 2] =
        [("ffn", CameraPreset::FabricFlowNet), ("oblique", CameraPreset::Oblique)];

    /// Looks a preset up by name (`ffn`, `oblique`).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|(_, p)| *p)
    }

    /// The camera of this preset at `width × height` pixels.
    pub fn camera(self, width: usize, height: usize) -> Result<PinholeCamera, VisionError> {
        match self {
            CameraPreset::FabricFlowNet => PinholeCamera::look_at(
                width,
                height,
                45.0,
                Point3::new(0.0, 0.0, 0.65),
                Point3::origin(),
                Vector3::y(),
            ),
            CameraPreset::Oblique => PinholeCamera::look_at(
                width,
                height,
                45.0,
                Point3::new(0.0, -0.5, 0.5),
                Point3::origin(),
                Vector3::z(),
            ),
        }
    }
}

/// A camera as stored in a JSON file (`--camera file.json`): row-major matrices.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CameraFile {
    /// Image width, pixels (1 to 8192).
    pub width: usize,
    /// Image height, pixels (1 to 8192).
    pub height: usize,
    /// `K`, row-major, pixels.
    pub intrinsics: [[f32; 3]; 3],
    /// Homogeneous `world_from_camera`, row-major, metres.
    pub world_from_camera: [[f32; 4]; 4],
}

impl PinholeCamera {
    /// FabricFlowNet's camera ([`CameraPreset::FabricFlowNet`]) at 200 × 200.
    pub fn fabricflownet() -> Self {
        // The preset's numbers are valid by construction.
        Self::look_at(200, 200, 45.0, Point3::new(0.0, 0.0, 0.65), Point3::origin(), Vector3::y())
            .expect("valid preset camera")
    }

    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image;
    /// square pixels, principal point at the image centre, vertical field of view `fov_y_deg`.
    pub fn look_at(
        width: usize,
        height: usize,
        fov_y_deg: f32,
        eye: Point3<f32>,
        target: Point3<f32>,
        up: Vector3<f32>,
    ) -> Result<Self, VisionError> {
        let intrinsics = intrinsics_from_fov(width, height, fov_y_deg)?;
        let finite = |v: &[f32]| v.iter().all(|c| c.is_finite());
        if !finite(eye.coords.as_slice())
            || !finite(target.coords.as_slice())
            || !finite(up.as_slice())
        {
            return Err(VisionError::InvalidPose("eye, target and up must be finite".into()));
        }
        let forward = target - eye;
        let Some(z) = forward.try_normalize(1e-9) else {
            return Err(VisionError::InvalidPose(
                "eye and target coincide; place the camera away from what it looks at".into(),
            ));
        };
        let up_perp = up - z * up.dot(&z);
        let Some(neg_y) = up_perp.try_normalize(1e-6) else {
            return Err(VisionError::InvalidPose(
                "`up` is parallel to the viewing direction; pass another up vector".into(),
            ));
        };
        let y = -neg_y;
        let x = y.cross(&z);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let world_from_camera = Isometry3::from_parts(
            Translation3::from(eye.coords),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        Ok(Self { width, height, intrinsics, world_from_camera })
    }

    /// A camera from explicit matrices, e.g. a calibrated real camera: `intrinsics` is `K`
    /// (upper triangular, `K[2][2] = 1`, positive focal lengths), `world_from_camera` a rigid
    /// homogeneous transform of the camera frame described in the module docs.
    pub fn from_matrices(
        width: usize,
        height: usize,
        intrinsics: Matrix3<f32>,
        world_from_camera: Matrix4<f32>,
    ) -> Result<Self, VisionError> {
        check_size(width, height)?;
        if !intrinsics.iter().all(|v| v.is_finite()) {
            return Err(VisionError::InvalidIntrinsics("entries must be finite".into()));
        }
        let k = &intrinsics;
        if k[(1, 0)] != 0.0
            || k[(2, 0)] != 0.0
            || k[(2, 1)] != 0.0
            || (k[(2, 2)] - 1.0).abs() > 1e-6
        {
            return Err(VisionError::InvalidIntrinsics(
                "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]".into(),
            ));
        }
        if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
            return Err(VisionError::InvalidIntrinsics(
                "focal lengths fx and fy must be positive".into(),
            ));
        }
        if !world_from_camera.iter().all(|v| v.is_finite()) {
            return Err(VisionError::InvalidPose("entries must be finite".into()));
        }
        let last_row = world_from_camera.fixed_view::<1, 4>(3, 0);
        if last_row.iter().zip([0.0, 0.0, 0.0, 1.0]).any(|(a, b)| (a - b).abs() > 1e-6) {
            return Err(VisionError::InvalidPose("the last row must be [0, 0, 0, 1]".into()));
        }
        let r: Matrix3<f32> = world_from_camera.fixed_view::<3, 3>(0, 0).into_owned();
        let orthonormal_error = (r.transpose() * r - Matrix3::identity()).abs().max();
        if orthonormal_error > 1e-4 || r.determinant() < 0.0 {
            return Err(VisionError::InvalidPose(format!(
                "the rotation block must be a proper rotation (orthonormality error {orthonormal_error:.2e}, \
                 determinant {:.4}); right-handed frames only",
                r.determinant()
            )));
        }
        let t = world_from_camera.fixed_view::<3, 1>(0, 3).into_owned();
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let world_from_camera = Isometry3::from_parts(Translation3::from(t), rotation);
        Ok(Self { width, height, intrinsics, world_from_camera })
    }

    /// Parses a [`CameraFile`] JSON document.
    pub fn from_json(text: &str) -> Result<Self, VisionError> {
        let file: CameraFile =
            serde_json::from_str(text).map_err(|e| VisionError::CameraFile(e.to_string()))?;
        Self::from_matrices(
            file.width,
            file.height,
            Matrix3::from_fn(|r, c| file.intrinsics[r][c]),
            Matrix4::from_fn(|r, c| file.world_from_camera[r][c]),
        )
    }

    /// This camera as a [`CameraFile`] (for writing it out as JSON).
    pub fn to_file(&self) -> CameraFile {
        let k = self.intrinsics;
        let t = self.world_from_camera_matrix();
        CameraFile {
            width: self.width,
            height: self.height,
            intrinsics: std::array::from_fn(|r| std::array::from_fn(|c| k[(r, c)])),
            world_from_camera: std::array::from_fn(|r| std::array::from_fn(|c| t[(r, c)])),
        }
    }

    /// The same camera pose and field of view at another resolution (intrinsics scaled so that
    /// the image covers the same view).
    pub fn with_resolution(&self, width: usize, height: usize) -> Result<Self, VisionError> {
        check_size(width, height)?;
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        let k = self.intrinsics;
        // Scale about pixel edges, not centres: image coordinate −0.5 stays the left edge.
        let intrinsics = Matrix3::new(
            k[(0, 0)] * sx,
            k[(0, 1)] * sx,
            (k[(0, 2)] + 0.5) * sx - 0.5,
            0.0,
            k[(1, 1)] * sy,
            (k[(1, 2)] + 0.5) * sy - 0.5,
            0.0,
            0.0,
            1.0,
        );
        Ok(Self { width, height, intrinsics, world_from_camera: self.world_from_camera })
    }

    /// Image width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// `K` (3 × 3, pixels).
    pub fn intrinsics(&self) -> Matrix3<f32> {
        self.intrinsics
    }

    /// The camera pose as an isometry.
    pub fn world_from_camera(&self) -> Isometry3<f32> {
        self.world_from_camera
    }

    /// The camera pose as a homogeneous 4 × 4 matrix.
    pub fn world_from_camera_matrix(&self) -> Matrix4<f32> {
        self.world_from_camera.to_homogeneous()
    }

    /// The optical centre in the world frame.
    pub fn eye(&self) -> Point3<f32> {
        Point3::from(self.world_from_camera.translation.vector)
    }

    /// Projects a world point to image coordinates and its depth (camera z, metres). Points at
    /// or behind the optical centre give `None`.
    pub fn project(&self, p_world: &Point3<f32>) -> Option<(Point2<f32>, f32)> {
        let p = self.world_from_camera.inverse_transform_point(p_world);
        if p.z <= 0.0 {
            return None;
        }
        let q = self.intrinsics * p.coords;
        Some((Point2::new(q.x / q.z, q.y / q.z), p.z))
    }

    /// The world point seen at image coordinates `(u, v)` at depth `depth` (camera z, metres).
    pub fn back_project(&self, u: f32, v: f32, depth: f32) -> Point3<f32> {
        let k = &self.intrinsics;
        let (fx, s, cx, fy, cy) = (k[(0, 0)], k[(0, 1)], k[(0, 2)], k[(1, 1)], k[(1, 2)]);
        let y = (v - cy) / fy;
        let x = (u - cx - s * y) / fx;
        self.world_from_camera.transform_point(&Point3::new(x * depth, y * depth, depth))
    }

    /// The unit viewing direction (world) through image coordinates `(u, v)`.
    pub fn ray_direction(&self, u: f32, v: f32) -> Vector3<f32> {
        (self.back_project(u, v, 1.0) - self.eye()).normalize()
    }
}

/// `K` for square pixels, the principal point at the image centre and vertical field of view
/// `fov_y_deg`: `f = (H / 2) / tan(fov / 2)`.
pub fn intrinsics_from_fov(
    width: usize,
    height: usize,
    fov_y_deg: f32,
) -> Result<Matrix3<f32>, VisionError> {
    check_size(width, height)?;
    if !(fov_y_deg.is_finite() && fov_y_deg > 0.0 && fov_y_deg < 180.0) {
        return Err(VisionError::InvalidFieldOfView(fov_y_deg));
    }
    let f = 0.5 * height as f32 / (0.5 * fov_y_deg.to_radians()).tan();
    let cx = 0.5 * (width as f32 - 1.0);
    let cy = 0.5 * (height as f32 - 1.0);
    Ok(Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0))
}

fn check_size(width: usize, height: usize) -> Result<(), VisionError> {
    if width == 0 || height == 0 || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(VisionError::InvalidImageSize { width, height });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ffn_camera_looks_straight_down() {
        let cam = PinholeCamera::fabricflownet();
        let (uv, z) = cam.project(&Point3::origin()).unwrap();
        assert!((uv.x - 99.5).abs() < 1e-4 && (uv.y - 99.5).abs() < 1e-4);
        assert!((z - 0.65).abs() < 1e-6);
        // World +x goes right, world +y goes up the image.
        let (right, _) = cam.project(&Point3::new(0.1, 0.0, 0.0)).unwrap();
        let (up, _) = cam.project(&Point3::new(0.0, 0.1, 0.0)).unwrap();
        assert!(right.x > 99.5 + 30.0 && (right.y - 99.5).abs() < 1e-3);
        assert!(up.y < 99.5 - 30.0 && (up.x - 99.5).abs() < 1e-3);
        // 45° field of view: the image edge at the table is 0.65 tan(22.5°) from the centre.
        let half = 0.65 * 22.5f32.to_radians().tan();
        let (edge, _) = cam.project(&Point3::new(half, 0.0, 0.0)).unwrap();
        assert!((edge.x - 199.5).abs() < 1e-3, "{}", edge.x);
    }

    #[test]
    fn back_projection_inverts_projection() {
        for cam in [
            CameraPreset::FabricFlowNet.camera(200, 200).unwrap(),
            CameraPreset::Oblique.camera(320, 240).unwrap(),
        ] {
            let p = Point3::new(0.05, -0.03, 0.02);
            let (uv, z) = cam.project(&p).unwrap();
            let q = cam.back_project(uv.x, uv.y, z);
            assert!((p - q).norm() < 1e-5, "{p} vs {q}");
        }
    }

    #[test]
    fn matrices_round_trip_and_bad_ones_are_rejected() {
        let cam = CameraPreset::Oblique.camera(64, 48).unwrap();
        let again =
            PinholeCamera::from_matrices(64, 48, cam.intrinsics(), cam.world_from_camera_matrix())
                .unwrap();
        assert!(
            (again.world_from_camera_matrix() - cam.world_from_camera_matrix()).abs().max() < 1e-6
        );
        let json = serde_json::to_string(&cam.to_file()).unwrap();
        let from_json = PinholeCamera::from_json(&json).unwrap();
        assert!((from_json.intrinsics() - cam.intrinsics()).abs().max() < 1e-6);

        let mut bad_k = cam.intrinsics();
        bad_k[(0, 0)] = -1.0;
        assert!(matches!(
            PinholeCamera::from_matrices(64, 48, bad_k, cam.world_from_camera_matrix()),
            Err(VisionError::InvalidIntrinsics(_))
        ));
        let mut mirrored = cam.world_from_camera_matrix();
        mirrored[(0, 0)] = -mirrored[(0, 0)];
        mirrored[(1, 0)] = -mirrored[(1, 0)];
        mirrored[(2, 0)] = -mirrored[(2, 0)];
        assert!(matches!(
            PinholeCamera::from_matrices(64, 48, cam.intrinsics(), mirrored),
            Err(VisionError::InvalidPose(_))
        ));
        assert!(PinholeCamera::from_json("{\"width\": 3}").is_err());
        assert!(matches!(
            intrinsics_from_fov(0, 10, 45.0),
            Err(VisionError::InvalidImageSize { .. })
        ));
        assert!(matches!(
            intrinsics_from_fov(10, 10, f32::NAN),
            Err(VisionError::InvalidFieldOfView(_))
        ));
        assert!(
            PinholeCamera::look_at(10, 10, 45.0, Point3::origin(), Point3::origin(), Vector3::z())
                .is_err()
        );
    }

    #[test]
    fn resolution_change_keeps_the_view() {
        let small = PinholeCamera::fabricflownet();
        let large = small.with_resolution(720, 720).unwrap();
        let p = Point3::new(0.1, 0.07, 0.0);
        let (a, _) = small.project(&p).unwrap();
        let (b, _) = large.project(&p).unwrap();
        assert!(((a.x + 0.5) * 3.6 - (b.x + 0.5)).abs() < 1e-3);
        assert!(((a.y + 0.5) * 3.6 - (b.y + 0.5)).abs() < 1e-3);
        let direct = CameraPreset::FabricFlowNet.camera(720, 720).unwrap();
        assert!((direct.intrinsics() - large.intrinsics()).abs().max() < 1e-3);
    }
}
