//! The cloth simulator of clothcorr: an XPBD towel on a table, with self-collision, up to two
//! pickers and FabricFlowNet's pick-and-place primitive. It takes the place of SoftGym / NVIDIA
//! FleX, runs on CPUs, and is deterministic: the same inputs and seed give bit-identical states.
//!
//! Conventions: right-handed, z up, table plane z = 0, metres, f32. Towel particle (i, j) has index
//! `i * cols + j`; particle 0 is the (−x, −y) corner of the flat towel.

pub mod io;
mod mesh;
mod state;

pub use mesh::ClothMesh;
pub use state::ClothState;

/// Errors of the simulator. Each names the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid towel size {rows} x {cols}: rows and cols must each be between 3 and 512")]
    InvalidSize { rows: usize, cols: usize },
    #[error("state has {got} particles but the mesh has {expected}; load the state with its own mesh")]
    ParticleCountMismatch { expected: usize, got: usize },
    #[error("{what} is not finite ({value:?}); pass finite coordinates in metres")]
    NotFinite { what: String, value: [f32; 3] },
}
