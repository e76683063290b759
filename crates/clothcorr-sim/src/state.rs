use nalgebra::{Point3, Vector3};

use crate::{ClothMesh, SimError};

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
