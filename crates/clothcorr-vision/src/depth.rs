//! Depth rendering: a software z-buffer rasterizer of the cloth's triangle mesh.
//!
//! Both sides of every triangle are drawn (no back-face culling: folds show the underside).
//! A pixel is covered when its centre lies inside the projected triangle; its depth is the
//! camera-frame z of the surface there, interpolated perspective-correctly (1/z is linear in
//! image space). Triangles with a vertex closer than [`NEAR_PLANE`] to the camera plane are
//! skipped rather than clipped: the cloth is never that close to a camera that sees it.
//! The output depends only on the inputs (one thread, fixed triangle order, strict depth test),
//! so the same state gives the same bits.

use clothcorr_sim::{ClothMesh, ClothState};
use nalgebra::Point3;

use crate::{PinholeCamera, VisionError};

/// Triangles with a vertex closer than this to the camera plane (metres) are not drawn.
pub const NEAR_PLANE: f32 = 1e-3;

/// Marks a pixel that no triangle covers in [`DepthImage::face`].
pub const NO_FACE: u32 = u32::MAX;

// Pixel centres this far outside a triangle (in barycentric units) still count as inside, so
// that a centre exactly on an edge shared by two triangles is never missed by both through
// rounding (which would leave a hole in the cloth).
const INSIDE_EPS: f32 = 1e-5;

/// A depth image, row-major `(height, width)`: depth in metres along the optical axis, 0 where
/// no cloth is seen, and for each pixel the mesh face seen there ([`NO_FACE`] if none).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: usize,
    height: usize,
    depth: Vec<f32>,
    face: Vec<u32>,
}

impl DepthImage {
    /// An empty (all background) image.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth: vec![0.0; width * height],
            face: vec![NO_FACE; width * height],
        }
    }

    /// Image width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Depths (metres, 0 = background), row-major: pixel `(u, v)` is at `v * width + u`.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// The face index seen at each pixel, row-major, [`NO_FACE`] for background.
    pub fn face(&self) -> &[u32] {
        &self.face
    }

    /// Depth at pixel `(u, v)`, or `None` outside the image.
    pub fn at(&self, u: usize, v: usize) -> Option<f32> {
        (u < self.width && v < self.height).then(|| self.depth[v * self.width + u])
    }

    /// Number of pixels that see cloth.
    pub fn covered_pixels(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }
}

/// Renders depth images, keeping its scratch buffers between calls so that rendering many
/// states allocates nothing.
#[derive(Debug, Default, Clone)]
pub struct DepthRenderer {
    // Per vertex: image u, image v, 1/z (0 marks a vertex too close to or behind the camera).
    projected: Vec<[f32; 3]>,
}

impl DepthRenderer {
    /// A renderer with empty scratch buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders `state` of `mesh` seen by `camera` into `out` (resized to the camera's image).
    pub fn render_into(
        &mut self,
        camera: &PinholeCamera,
        mesh: &ClothMesh,
        state: &ClothState,
        out: &mut DepthImage,
    ) -> Result<(), VisionError> {
        state.validate(mesh)?;
        self.render_positions(camera, mesh, &state.positions, out);
        Ok(())
    }

    /// As [`render_into`](Self::render_into) on already validated positions (finite, one per
    /// particle of `mesh`).
    pub(crate) fn render_positions(
        &mut self,
        camera: &PinholeCamera,
        mesh: &ClothMesh,
        positions: &[Point3<f32>],
        out: &mut DepthImage,
    ) {
        let (w, h) = (camera.width(), camera.height());
        out.width = w;
        out.height = h;
        out.depth.clear();
        out.depth.resize(w * h, 0.0);
        out.face.clear();
        out.face.resize(w * h, NO_FACE);

        // camera_from_world folded into K: q = K R^T (p - t), with u = q.x/q.z, v = q.y/q.z.
        let iso = camera.world_from_camera();
        let r_t = iso.rotation.to_rotation_matrix().matrix().transpose();
        let t = iso.translation.vector;
        let k = camera.intrinsics();
        let (fx, s, cx, fy, cy) = (k[(0, 0)], k[(0, 1)], k[(0, 2)], k[(1, 1)], k[(1, 2)]);
        self.projected.clear();
        self.projected.extend(positions.iter().map(|p| {
            let c = r_t * (p.coords - t);
            if c.z < NEAR_PLANE {
                return [0.0, 0.0, 0.0];
            }
            let inv_z = 1.0 / c.z;
            let (x, y) = (c.x * inv_z, c.y * inv_z);
            [fx * x + s * y + cx, fy * y + cy, inv_z]
        }));

        // The z-buffer holds 1/z: background is 0 and nearer is larger.
        let inv_depth = &mut out.depth;
        let face_buf = &mut out.face;
        let (wf, hf) = (w as f32, h as f32);
        for (fi, f) in mesh.faces.iter().enumerate() {
            let a = self.projected[f[0] as usize];
            let b = self.projected[f[1] as usize];
            let c = self.projected[f[2] as usize];
            if a[2] == 0.0 || b[2] == 0.0 || c[2] == 0.0 {
                continue;
            }
            let min_u = a[0].min(b[0]).min(c[0]);
            let max_u = a[0].max(b[0]).max(c[0]);
            let min_v = a[1].min(b[1]).min(c[1]);
            let max_v = a[1].max(b[1]).max(c[1]);
            if max_u < 0.0 || max_v < 0.0 || min_u > wf - 1.0 || min_v > hf - 1.0 {
                continue;
            }
            // Twice the signed area; its sign says which side faces the camera, both are drawn.
            let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            if area.abs() < 1e-12 {
                continue; // edge-on: covers no pixel centre
            }
            let inv_area = 1.0 / area;
            // Pixel centres inside the box. The bounds are ≥ 0 here, so truncation is floor and
            // `ceil_non_negative` avoids a libm call per triangle (no SSE4.1 `roundss` baseline).
            let u0 = ceil_non_negative(min_u.max(0.0));
            let u1 = max_u.min(wf - 1.0) as usize;
            let v0 = ceil_non_negative(min_v.max(0.0));
            let v1 = max_v.min(hf - 1.0) as usize;
            if u0 > u1 || v0 > v1 {
                continue;
            }
            // Barycentric weights as affine functions of (u, v): w = w_0 + du·(u − u0) + dv·(v − v0).
            let edge = |p: [f32; 3], q: [f32; 3]| {
                // weight of the vertex opposite edge p→q, at pixel (u0, v0), and its gradients
                let e0 = (q[0] - p[0]) * (v0 as f32 - p[1]) - (q[1] - p[1]) * (u0 as f32 - p[0]);
                (e0 * inv_area, -(q[1] - p[1]) * inv_area, (q[0] - p[0]) * inv_area)
            };
            let (wa0, wa_du, wa_dv) = edge(b, c);
            let (wb0, wb_du, wb_dv) = edge(c, a);
            let (wc0, wc_du, wc_dv) = edge(a, b);
            for (dv, v) in (v0..=v1).enumerate() {
                let dv = dv as f32;
                let row = v * w;
                let mut wa = wa0 + wa_dv * dv;
                let mut wb = wb0 + wb_dv * dv;
                let mut wc = wc0 + wc_dv * dv;
                let depth_row = &mut inv_depth[row + u0..=row + u1];
                let face_row = &mut face_buf[row + u0..=row + u1];
                for (d, f) in depth_row.iter_mut().zip(face_row.iter_mut()) {
                    // Branch-free: with triangles of a few pixels, mispredicted branches would
                    // cost more than the arithmetic.
                    let inside = (wa >= -INSIDE_EPS) & (wb >= -INSIDE_EPS) & (wc >= -INSIDE_EPS);
                    let iz = wa * a[2] + wb * b[2] + wc * c[2];
                    let take = inside & (iz > *d);
                    *d = if take { iz } else { *d };
                    *f = if take { fi as u32 } else { *f };
                    wa += wa_du;
                    wb += wb_du;
                    wc += wc_du;
                }
            }
        }
        for d in inv_depth.iter_mut() {
            if *d > 0.0 {
                *d = 1.0 / *d;
            }
        }
    }
}

#[inline]
fn ceil_non_negative(x: f32) -> usize {
    let t = x as usize;
    if (t as f32) < x { t + 1 } else { t }
}

/// Renders the depth image of `state` seen by `camera` (allocating; use [`DepthRenderer`] to
/// render many states).
pub fn render_depth(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    state: &ClothState,
) -> Result<DepthImage, VisionError> {
    let mut out = DepthImage::new(camera.width(), camera.height());
    DepthRenderer::new().render_into(camera, mesh, state, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CameraPreset;

    #[test]
    fn single_triangle_depth_is_perspective_correct() {
        // A tilted triangle: every covered pixel's back-projected point must lie on its plane.
        let mesh = ClothMesh::grid(3, 3, 0.05).unwrap();
        let mut state = ClothState::flat(&mesh, 0.0);
        for p in state.positions.iter_mut() {
            p.z = 0.3 * p.x + 0.1 * p.y;
        }
        let cam = CameraPreset::Oblique.camera(120, 90).unwrap();
        let img = render_depth(&cam, &mesh, &state).unwrap();
        assert!(img.covered_pixels() > 100);
        for v in 0..img.height() {
            for u in 0..img.width() {
                let d = img.at(u, v).unwrap();
                if d > 0.0 {
                    let p = cam.back_project(u as f32, v as f32, d);
                    assert!((p.z - (0.3 * p.x + 0.1 * p.y)).abs() < 1e-5, "pixel ({u}, {v})");
                }
            }
        }
    }

    #[test]
    fn nearer_layer_wins_and_background_is_zero() {
        let mesh = ClothMesh::grid(4, 4, 0.02).unwrap();
        let mut state = ClothState::flat(&mesh, 0.01);
        // Lift the first two rows into a second layer above the rest (towards the camera).
        for p in state.positions.iter_mut().take(8) {
            p.z = 0.05;
        }
        let cam = PinholeCamera::fabricflownet();
        let img = render_depth(&cam, &mesh, &state).unwrap();
        assert_eq!(img.at(0, 0), Some(0.0));
        assert_eq!(img.face()[0], NO_FACE);
        let min = img.depth().iter().copied().filter(|&d| d > 0.0).fold(f32::INFINITY, f32::min);
        assert!((min - 0.60).abs() < 1e-5, "{min}");
    }

    #[test]
    fn rejects_bad_states() {
        let mesh = ClothMesh::grid(4, 4, 0.02).unwrap();
        let mut state = ClothState::flat(&mesh, 0.01);
        state.positions[3].x = f32::NAN;
        let cam = PinholeCamera::fabricflownet();
        assert!(matches!(render_depth(&cam, &mesh, &state), Err(VisionError::Sim(_))));
        state.positions.pop();
        assert!(render_depth(&cam, &mesh, &state).is_err());
    }
}
