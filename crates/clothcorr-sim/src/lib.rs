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
pub mod soak;
mod solver;
mod state;

pub use collision::min_distance_between_non_neighbours;
pub use mesh::ClothMesh;
pub use npz::{load_state_npz, load_state_npz_with_spacing, save_state_npz};
pub use params::{FREE_FALL_DAMPING, SimParams, TowelParams};
pub use pick_place::{Arm, PickPlace, PickPlaceReport};
pub use solver::{ClothSim, MAX_PICKERS};
pub use state::{ClothState, MAX_EDGE_STRETCH, MIN_EDGE_RATIO};

/// SoftGym's particle radius and grid spacing of the towel, metres. A picker grasps the particles
/// within `picker_radius + PARTICLE_RADIUS` of it; the covered area marks this radius around
/// each particle.
pub const PARTICLE_RADIUS: f32 = 0.00625;

/// Errors of the simulator. Each names the problem and, where there is one, the fix.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A towel too small or too large.
    #[error("invalid towel size {rows} x {cols}: rows and cols must each be between 3 and 512")]
    InvalidSize {
        /// Particle rows asked for.
        rows: usize,
        /// Particle columns asked for.
        cols: usize,
    },
    /// A state of another towel than the mesh's.
    #[error(
        "state has {got} particles but the mesh has {expected}; load the state with its own mesh"
    )]
    ParticleCountMismatch {
        /// The mesh's particles.
        expected: usize,
        /// The state's.
        got: usize,
    },
    /// A point or vector with a NaN or infinite coordinate.
    #[error("{what} is not finite ({value:?}); pass finite coordinates in metres")]
    NotFinite {
        /// What it is (e.g. `arm 0 pick`).
        what: String,
        /// Its coordinates, m.
        value: [f32; 3],
    },
    /// A finite state no cloth can be in (far outside the workspace, torn or collapsed).
    #[error("the state cannot be simulated: {problem}; start from a state clothcorr made")]
    Implausible {
        /// What is wrong with it.
        problem: String,
    },
    /// A point outside the pickers' workspace.
    #[error(
        "{what} = {value:?} is outside the workspace [{min:?}, {max:?}] (metres); move it inside"
    )]
    OutOfWorkspace {
        /// What it is.
        what: String,
        /// Its coordinates, m.
        value: [f32; 3],
        /// The workspace's lower corner, m.
        min: [f32; 3],
        /// The workspace's upper corner, m.
        max: [f32; 3],
    },
    /// A pick-and-place with no arm or more than two.
    #[error("a pick-and-place needs 1 or 2 arms, got {got}; pass one or two pick/place pairs")]
    ArmCount {
        /// The arms given.
        got: usize,
    },
    /// A picker index beyond the two pickers.
    #[error("picker {index} does not exist; there are {MAX_PICKERS} pickers (0 and 1)")]
    NoSuchPicker {
        /// The index given.
        index: usize,
    },
    /// A particle index beyond the towel's.
    #[error("particle {index} does not exist; the towel has {count} particles (0..{count})")]
    NoSuchParticle {
        /// The index given.
        index: usize,
        /// The towel's particles.
        count: usize,
    },
    /// A simulation or towel parameter out of its range.
    #[error("invalid parameter {name} = {value}: {hint}")]
    InvalidParam {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Its range, or what to pass.
        hint: &'static str,
    },
    /// A state file that cannot be read or written.
    #[error("cannot {action} state file {path}: {source}")]
    Io {
        /// `read` or `write`.
        action: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A state file with missing keys, wrong dtypes or shapes, bad faces or non-finite values.
    #[error(
        "malformed state file {path}: {problem}; write it with `clothcorr sim scene` or save_state_npz"
    )]
    MalformedStateFile {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        problem: String,
    },
}
