//! Reinforcement learning for clothcorr (HAC-Cloth, thesis ch. 5): a cloth environment over
//! `clothcorr-sim` and a vectorised one stepped on rayon ([`env`]), a replay buffer saved with
//! its checkpoint ([`replay`]), TD3 with HACMan's hybrid update over per-point actor and critic
//! maps ([`td3`]), and the resumable training loop behind `clothcorr train hac` ([`trainer`]).
//!
//! What the policy reads is the camera's visible cloud and its goal input
//! ([`clothcorr_policies::hac`]); the reward and the demonstrator read the simulator's full
//! state (**privileged**, as every simulated reward is).

#![warn(missing_docs)]

pub mod curves;
pub mod env;
pub mod replay;
pub mod td3;
pub mod trainer;

use std::path::{Path, PathBuf};

pub use curves::CurveRow;
pub use env::{ClothEnv, EnvConfig, StepOutcome, VecEnv};
pub use replay::ReplayBuffer;
pub use td3::{Td3, Td3Config, Transition, UpdateStats, hybrid_target, hybrid_value};
pub use trainer::{HacTrainConfig, HacTrainState, RoundReport, RunFiles, train_hac, validate};

/// What can go wrong in training; each names the file, setting or value and the fix.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// A setting out of range or inconsistent.
    #[error("{0}")]
    Config(String),
    /// The run was asked to stop ([`HacTrainConfig::cancel`]) and did; its files are those of
    /// the last checkpoint.
    #[error(transparent)]
    Cancelled(#[from] clothcorr_io::Cancelled),
    /// The simulator, the camera or a policy failed.
    #[error(transparent)]
    Task(#[from] clothcorr_tasks::TaskError),
    /// A network failed.
    #[error("{what}: {source}")]
    Net {
        /// Which network.
        what: &'static str,
        /// What failed.
        #[source]
        source: clothcorr_nets::NetsError,
    },
    /// A tensor that could not be read back.
    #[error("a tensor could not be read: {0}")]
    Tensor(String),
    /// A loss that became NaN or infinite.
    #[error("the {what} became {value} at update {update}; lower the learning rates")]
    Diverged {
        /// Which loss.
        what: &'static str,
        /// Its value.
        value: f32,
        /// The update.
        update: u64,
    },
    /// A checkpoint record that does not load.
    #[error("{path}: {problem}; delete the checkpoint folder to start afresh")]
    Record {
        /// The file.
        path: PathBuf,
        /// burn's account.
        problem: String,
    },
    /// A malformed replay buffer or state file.
    #[error("{path}: {problem}")]
    Replay {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A file that could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
}

impl RlError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_owned(), source }
    }
}
