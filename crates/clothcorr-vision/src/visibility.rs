//! Which particles the camera sees, and the visible point cloud.

use clothcorr_sim::{ClothMesh, ClothState};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{DepthImage, NO_FACE, PinholeCamera, VisionError};

/// SoftGym's rule: a particle is visible if its depth agrees with the depth image within this
/// many metres.
pub const SOFTGYM_DEPTH_TOLERANCE: f32 = 0.01;

/// How [`visible_particles`] decides that a particle is seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VisibilityRule {
    /// SoftGym's: the particle's depth agrees with the depth image within `tolerance` metres.
    /// A layer lying less than `tolerance` under another counts as visible: in this simulator
    /// folded layers rest 5 mm apart, so after a fold this rule sees every particle.
    Depth {
        /// The depth tolerance, metres (finite, ≥ 0).
        tolerance: f32,
    },
    /// SoftGym's depth test, and the surface seen there must be one of the particle's own
    /// triangles, so that a layer under another is hidden however close it lies (the default,
    /// with SoftGym's 0.01 m).
    OwnSurface {
        /// The depth tolerance, metres (finite, ≥ 0).
        tolerance: f32,
    },
}

impl Default for VisibilityRule {
    fn default() -> Self {
        VisibilityRule::OwnSurface { tolerance: SOFTGYM_DEPTH_TOLERANCE }
    }
}

impl VisibilityRule {
    fn tolerance(&self) -> f32 {
        match *self {
            VisibilityRule::Depth { tolerance } | VisibilityRule::OwnSurface { tolerance } => {
                tolerance
            }
        }
    }
}

/// The visibility mask over particles: `mask[k]` says whether particle `k` of `state` is seen
/// in `depth` (rendered from `state` by `camera`).
///
/// A particle is visible when it projects inside the image and `rule` holds at one of the
/// (up to) four pixel centres around its projection. SoftGym reads the one nearest pixel; we
/// read the 2 × 2 around it because a particle on the cloth's outline sits exactly on the mesh
/// boundary, where the nearest pixel centre is background half of the time, which would hide
/// the whole outline of a flat towel.
pub fn visible_particles(
    camera: &PinholeCamera,
    depth: &DepthImage,
    mesh: &ClothMesh,
    state: &ClothState,
    rule: VisibilityRule,
) -> Result<Vec<bool>, VisionError> {
    check_image(camera, depth)?;
    state.validate(mesh)?;
    let tolerance = rule.tolerance();
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(VisionError::InvalidTolerance(tolerance));
    }
    let own_surface = matches!(rule, VisibilityRule::OwnSurface { .. });
    let (w, h) = (depth.width() as f32, depth.height() as f32);
    Ok(state
        .positions
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let Some((uv, z)) = camera.project(p) else { return false };
            // Outside the image (pixel centres span −0.5 .. W − 0.5): not visible.
            if !(uv.x >= -0.5 && uv.y >= -0.5 && uv.x < w - 0.5 && uv.y < h - 0.5) {
                return false;
            }
            let (u0, v0) = (uv.x.floor(), uv.y.floor());
            let mut seen = false;
            for (du, dv) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                let (u, v) = (u0 + du, v0 + dv);
                if u < 0.0 || v < 0.0 || u > w - 1.0 || v > h - 1.0 {
                    continue;
                }
                let px = v as usize * depth.width() + u as usize;
                let d = depth.depth()[px];
                let depth_ok = d > 0.0 && (d - z).abs() <= tolerance;
                let surface_ok = !own_surface
                    || mesh
                        .faces
                        .get(depth.face()[px] as usize)
                        .is_some_and(|f| f.contains(&(k as u32)));
                seen |= depth_ok && surface_ok;
            }
            seen
        })
        .collect())
}

/// A visible point cloud, and for each point the particle it belongs to (so that ground-truth
/// flow is defined: `goal[particle[i]] − obs[particle[i]]`).
#[derive(Debug, Clone, PartialEq)]
pub struct VisiblePointCloud {
    /// Points in the world frame, metres.
    pub points: Vec<Point3<f32>>,
    /// Particle index of each point.
    pub particle: Vec<u32>,
}

impl VisiblePointCloud {
    /// The visible particles themselves: `positions[k]` for every `k` with `mask[k]`.
    pub fn from_particles(positions: &[Point3<f32>], mask: &[bool]) -> Result<Self, VisionError> {
        if mask.len() != positions.len() {
            return Err(VisionError::MaskLength { expected: positions.len(), got: mask.len() });
        }
        let (points, particle) = positions
            .iter()
            .zip(mask)
            .enumerate()
            .filter(|(_, (_, seen))| **seen)
            .map(|(k, (p, _))| (*p, k as u32))
            .unzip();
        Ok(Self { points, particle })
    }

    /// Every cloth pixel of `depth` back-projected to the world, in row-major pixel order. The
    /// particle of a point is the vertex of the mesh triangle hit at that pixel nearest to the
    /// point (`state` must be the state `depth` was rendered from).
    pub fn from_depth(
        camera: &PinholeCamera,
        depth: &DepthImage,
        mesh: &ClothMesh,
        state: &ClothState,
    ) -> Result<Self, VisionError> {
        check_image(camera, depth)?;
        state.validate(mesh)?;
        let mut points = Vec::new();
        let mut particle = Vec::new();
        for (px, (&d, &f)) in depth.depth().iter().zip(depth.face()).enumerate() {
            if d <= 0.0 {
                continue;
            }
            let Some(face) = (f != NO_FACE).then(|| mesh.faces.get(f as usize)).flatten() else {
                return Err(VisionError::FaceOutOfRange { face: f, faces: mesh.faces.len() });
            };
            let (u, v) = ((px % depth.width()) as f32, (px / depth.width()) as f32);
            let p = camera.back_project(u, v, d);
            let nearest = face
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    let da = (state.positions[a as usize] - p).norm_squared();
                    let db = (state.positions[b as usize] - p).norm_squared();
                    da.total_cmp(&db)
                })
                .unwrap_or(face[0]);
            points.push(p);
            particle.push(nearest);
        }
        Ok(Self { points, particle })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Exactly `n` points (1 to [`crate::MAX_RESAMPLED_POINTS`]): farthest point sampling when there are more than `n` (start chosen
    /// by `seed`), all points plus `n − len` repeats drawn uniformly with replacement (by `seed`)
    /// when there are fewer, the cloud unchanged when there are `n`. Deterministic for a seed.
    pub fn resample(&self, n: usize, seed: u64) -> Result<Self, VisionError> {
        if n == 0 || n > crate::MAX_RESAMPLED_POINTS {
            return Err(VisionError::InvalidSampleCount(n));
        }
        if self.is_empty() {
            return Err(VisionError::EmptyCloud);
        }
        let indices: Vec<usize> = if self.len() > n {
            clothcorr_geom::farthest_point_sampling(&self.points, n, seed)?
        } else {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut idx: Vec<usize> = (0..self.len()).collect();
            idx.extend((self.len()..n).map(|_| rng.random_range(0..self.len())));
            idx
        };
        Ok(Self {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            particle: indices.iter().map(|&i| self.particle[i]).collect(),
        })
    }

    /// Ground-truth flow of each point: the displacement of its particle from `obs` to `goal`
    /// (both indexed by particle).
    pub fn flow(
        &self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<Vec<Vector3<f32>>, VisionError> {
        if obs.len() != goal.len() {
            return Err(VisionError::MaskLength { expected: obs.len(), got: goal.len() });
        }
        self.particle
            .iter()
            .map(|&k| match (obs.get(k as usize), goal.get(k as usize)) {
                (Some(o), Some(g)) => Ok(g - o),
                _ => Err(VisionError::ParticleOutOfRange { particle: k, particles: obs.len() }),
            })
            .collect()
    }
}

fn check_image(camera: &PinholeCamera, depth: &DepthImage) -> Result<(), VisionError> {
    if (depth.width(), depth.height()) != (camera.width(), camera.height()) {
        return Err(VisionError::ImageSizeMismatch {
            image: (depth.width(), depth.height()),
            camera: (camera.width(), camera.height()),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render_depth;

    fn towel() -> (ClothMesh, ClothState) {
        let mesh = ClothMesh::grid(10, 10, 0.02).unwrap();
        let state = ClothState::flat(&mesh, 0.005);
        (mesh, state)
    }

    #[test]
    fn particle_outside_the_image_is_not_visible() {
        let (mesh, mut state) = towel();
        let cam = PinholeCamera::fabricflownet();
        let depth = render_depth(&cam, &mesh, &state).unwrap();
        state.positions[0].x = 5.0;
        for rule in [VisibilityRule::default(), VisibilityRule::Depth { tolerance: 0.01 }] {
            let mask = visible_particles(&cam, &depth, &mesh, &state, rule).unwrap();
            assert!(!mask[0]);
            assert!(mask[1..].iter().all(|&m| m));
        }
        let bad = VisibilityRule::Depth { tolerance: f32::NAN };
        assert!(visible_particles(&cam, &depth, &mesh, &state, bad).is_err());
    }

    #[test]
    fn resample_counts_and_determinism() {
        let (mesh, state) = towel();
        let cam = PinholeCamera::fabricflownet();
        let depth = render_depth(&cam, &mesh, &state).unwrap();
        let cloud = VisiblePointCloud::from_depth(&cam, &depth, &mesh, &state).unwrap();
        assert!(cloud.len() > 400, "{}", cloud.len());
        let down = cloud.resample(400, 7).unwrap();
        assert_eq!(down.len(), 400);
        assert_eq!(down, cloud.resample(400, 7).unwrap());
        assert_ne!(down, cloud.resample(400, 8).unwrap());
        let up = cloud.resample(cloud.len() + 50, 3).unwrap();
        assert_eq!(up.len(), cloud.len() + 50);
        assert_eq!(up.points[..cloud.len()], cloud.points[..]);
        let empty = VisiblePointCloud { points: vec![], particle: vec![] };
        assert!(matches!(empty.resample(10, 0), Err(VisionError::EmptyCloud)));
        assert!(matches!(cloud.resample(0, 0), Err(VisionError::InvalidSampleCount(0))));
        let huge = crate::MAX_RESAMPLED_POINTS + 1;
        assert!(
            matches!(cloud.resample(huge, 0), Err(VisionError::InvalidSampleCount(n)) if n == huge)
        );
    }

    #[test]
    fn flow_uses_particle_displacement() {
        let (_, state) = towel();
        let mask = vec![true; state.positions.len()];
        let cloud = VisiblePointCloud::from_particles(&state.positions, &mask).unwrap();
        let goal: Vec<_> =
            state.positions.iter().map(|p| p + Vector3::new(0.0, 0.0, 0.1)).collect();
        let flow = cloud.flow(&state.positions, &goal).unwrap();
        assert!(flow.iter().all(|f| (f.z - 0.1).abs() < 1e-6 && f.x == 0.0));
        assert!(VisiblePointCloud::from_particles(&state.positions, &mask[1..]).is_err());
    }
}
