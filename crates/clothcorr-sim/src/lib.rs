//! The cloth simulator of clothcorr: an XPBD towel on a table, with self-collision, up to two
//! pickers and FabricFlowNet's pick-and-place primitive. It takes the place of SoftGym / NVIDIA
//! FleX, runs on CPUs, and is deterministic: the same inputs and seed give bit-identical states.
//!
//! Conventions: right-handed, z up, table plane z = 0, metres, f32. Towel particle (i, j) has index
//! `i * cols + j`; particle 0 is the (−x, −y) corner of the flat towel.
//!
//! ```
//! use clothcorr_sim::{Arm, ClothSim, PickPlace, SimParams, TowelParams};
//! use nalgebra::Point3;
//!
//! let mut sim = ClothSim::flat(&TowelParams::default(), SimParams::default()).unwrap();
//! let fold = PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), Point3::new(0.147, 0.147, 0.0));
//! let report = sim.pick_place(&fold).unwrap();
//! assert!(report.steps_simulated > 0);
//! ```

// SIMD kernels: the unsafe blocks load lanes and call target-feature intrinsics, each with a SAFETY note.
#[allow(unsafe_code)]
mod collision;
mod mesh;
mod npz;
mod params;
mod pick_place;
pub mod scene;
#[allow(unsafe_code)]
mod simd;
mod solver;
mod state;

pub use collision::min_distance_between_non_neighbours;
pub use mesh::ClothMesh;
pub use npz::{load_state_npz, load_state_npz_with_spacing, save_state_npz};
pub use params::{FREE_FALL_DAMPING, SimParams, TowelParams};
pub use pick_place::{Arm, PickPlace, PickPlaceReport};
pub use solver::{ClothSim, MAX_PICKERS};
pub use state::ClothState;

/// SoftGym's particle radius and grid spacing of the towel, metres. A picker grasps the particles
/// within `picker_radius + PARTICLE_RADIUS` of it; the covered area marks this radius around
/// each particle.
pub const PARTICLE_RADIUS: f32 = 0.00625;

/// Errors of the simulator. Each names the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid towel size {rows} x {cols}: rows and cols must each be between 3 and 512")]
    InvalidSize { rows: usize, cols: usize },
    #[error(
        "state has {got} particles but the mesh has {expected}; load the state with its own mesh"
    )]
    ParticleCountMismatch { expected: usize, got: usize },
    #[error("{what} is not finite ({value:?}); pass finite coordinates in metres")]
    NotFinite { what: String, value: [f32; 3] },
    #[error(
        "{what} = {value:?} is outside the workspace [{min:?}, {max:?}] (metres); move it inside"
    )]
    OutOfWorkspace { what: String, value: [f32; 3], min: [f32; 3], max: [f32; 3] },
    #[error("a pick-and-place needs 1 or 2 arms, got {got}; pass one or two pick/place pairs")]
    ArmCount { got: usize },
    #[error("picker {index} does not exist; there are {MAX_PICKERS} pickers (0 and 1)")]
    NoSuchPicker { index: usize },
    #[error("particle {index} does not exist; the towel has {count} particles (0..{count})")]
    NoSuchParticle { index: usize, count: usize },
    #[error("invalid parameter {name} = {value}: {hint}")]
    InvalidParam { name: &'static str, value: f64, hint: &'static str },
    #[error("cannot {action} state file {path}: {source}")]
    Io {
        action: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "malformed state file {path}: {problem}; write it with `clothcorr sim scene` or save_state_npz"
    )]
    MalformedStateFile { path: std::path::PathBuf, problem: String },
}
