use nalgebra::{Point3, Vector3};

use crate::{ClothMesh, SimError};

/// The longest a grid edge of a state a simulation starts from may be, × its rest length.
pub const MAX_EDGE_STRETCH: f32 = 10.0;
/// A grid edge shorter than this × its rest length counts as collapsed; a state most of whose
/// edges are is refused.
pub const MIN_EDGE_RATIO: f32 = 0.05;

/// The state of a cloth: particle positions (metres) and velocities (m/s), indexed as the
/// [`ClothMesh`] it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub struct ClothState {
    /// Particle positions, m, one per particle of the mesh.
    pub positions: Vec<Point3<f32>>,
    /// Particle velocities, m/s.
    pub velocities: Vec<Vector3<f32>>,
}

impl ClothState {
    /// The flat towel resting on the table, centred at the origin, edges along x and y,
    /// particle 0 at the (−x, −y) corner, at height `z` (use the particle radius to rest on z = 0).
    pub fn flat(mesh: &ClothMesh, z: f32) -> Self {
        let w = (mesh.cols - 1) as f32 * mesh.spacing;
        let h = (mesh.rows - 1) as f32 * mesh.spacing;
        let mut positions = Vec::with_capacity(mesh.len());
        for i in 0..mesh.rows {
            for j in 0..mesh.cols {
                positions.push(Point3::new(
                    j as f32 * mesh.spacing - 0.5 * w,
                    i as f32 * mesh.spacing - 0.5 * h,
                    z,
                ));
            }
        }
        Self { velocities: vec![Vector3::zeros(); positions.len()], positions }
    }

    /// Checks that a simulation can start from this (already [validated](Self::validate)) state:
    /// every particle within `margin` metres of the workspace `[min, max]`, and the towel
    /// neither torn (a grid edge over [`MAX_EDGE_STRETCH`] × its rest length) nor collapsed
    /// (most grid edges under [`MIN_EDGE_RATIO`] × rest, e.g. every particle at one point). The
    /// bounds are far outside what pick-and-places make (crumpled suite starts span 0.33 to
    /// 2.0 × rest), so only states no cloth can be in are refused; from those the solver's
    /// corrections are huge and its speed cap would not hold.
    pub fn check_plausible(
        &self,
        mesh: &ClothMesh,
        workspace: ([f32; 3], [f32; 3]),
        margin: f32,
    ) -> Result<(), SimError> {
        let (min, max) = workspace;
        for (k, p) in self.positions.iter().enumerate() {
            let inside = (0..3).all(|a| p[a] >= min[a] - margin && p[a] <= max[a] + margin);
            if !inside {
                return Err(SimError::Implausible {
                    problem: format!(
                        "particle {k} is at {:?}, more than {margin} m outside the workspace \
                         [{min:?}, {max:?}]",
                        [p.x, p.y, p.z]
                    ),
                });
            }
        }
        let (rows, cols) = (mesh.rows, mesh.cols);
        let mut edges = 0usize;
        let mut collapsed = 0usize;
        for r in 0..rows {
            for c in 0..cols {
                let k = r * cols + c;
                for j in [(c + 1 < cols).then(|| k + 1), (r + 1 < rows).then(|| k + cols)]
                    .into_iter()
                    .flatten()
                {
                    let ratio = (self.positions[j] - self.positions[k]).norm() / mesh.spacing;
                    if ratio > MAX_EDGE_STRETCH {
                        return Err(SimError::Implausible {
                            problem: format!(
                                "particles {k} and {j} are {ratio:.1} × their rest distance apart \
                                 (a torn cloth; at most {MAX_EDGE_STRETCH} ×)"
                            ),
                        });
                    }
                    edges += 1;
                    collapsed += usize::from(ratio < MIN_EDGE_RATIO);
                }
            }
        }
        if edges > 0 && 2 * collapsed > edges {
            return Err(SimError::Implausible {
                problem: format!(
                    "{collapsed} of {edges} grid edges are shorter than {MIN_EDGE_RATIO} × their \
                     rest length (a collapsed cloth, e.g. every particle at one point)"
                ),
            });
        }
        Ok(())
    }

    /// Checks that this state fits `mesh` and holds only finite numbers.
    pub fn validate(&self, mesh: &ClothMesh) -> Result<(), SimError> {
        for got in [self.positions.len(), self.velocities.len()] {
            if got != mesh.len() {
                return Err(SimError::ParticleCountMismatch { expected: mesh.len(), got });
            }
        }
        for (k, p) in self.positions.iter().enumerate() {
            if !p.coords.iter().all(|v| v.is_finite()) {
                return Err(SimError::NotFinite {
                    what: format!("position of particle {k}"),
                    value: [p.x, p.y, p.z],
                });
            }
        }
        for (k, v) in self.velocities.iter().enumerate() {
            if !v.iter().all(|c| c.is_finite()) {
                return Err(SimError::NotFinite {
                    what: format!("velocity of particle {k}"),
                    value: [v.x, v.y, v.z],
                });
            }
        }
        Ok(())
    }
}
