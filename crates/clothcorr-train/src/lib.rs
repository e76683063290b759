//! Training of the networks (`clothcorr train flownet|picknet|picknet-visible|corrnet|pickbank`): one supervised loop
//! ([`train_supervised`]: seeded batches, Adam's learning-rate schedule, a validation split,
//! atomic safetensors checkpoints, loss curves as CSV and PNG, resumable runs) that every
//! trainer shares, and the trainers on it: 3DFlowNet with the thesis' weighted L2 on the mesh
//! graph ([`train_flownet`]), 3DPickNet1/2 with weighted BCE ([`train_picknet`]), the same pick
//! nets on a camera's visible points ([`train_picknet_visible`]), CorrNet ([`train_corrnet`]);
//! besides them the pick nets' flows as a trained 3DFlowNet estimates them
//! ([`estimate_pick_flows_cached`]) and the pick bank ([`build_pick_bank`]).
//!
//! Determinism: the sample of step `s` is drawn from a `ChaCha8Rng` seeded by (seed, s), so a
//! resumed run sees the samples an uninterrupted run would. What a resume does not restore is
//! Adam's moment estimates (they restart from zero), so resumed weights are close to, not the
//! same bits as, an uninterrupted run's.
//!
//! Privileged information: 3DFlowNet and 3DPickNet1/2 run on the simulator's mesh graph (its
//! edges), as the thesis does; a real camera gives no such graph. CorrNet and the visible-cloud
//! pick nets run on the camera's points, and read the simulator's state only for their labels.

#![warn(missing_docs)]

mod checkpoint;
mod config;
mod corr_picture;
mod corrnet;
mod flownet;
mod pick_flows;
mod pickbank;
mod picknet;
mod picknet_visible;
mod plot;
mod supervised;
mod tensors;

pub use checkpoint::{LossRow, TrainState, run_files};
pub use clothcorr_nets::layers::{BlockKind, DgcnnConfig};
pub use clothcorr_nets::models::{
    CorrNetConfig, FlowHead, FlowNet3dConfig, GlobalContext, NodeDegree, Octaves, PickNet3dConfig,
    PickOutput, VisiblePickNetConfig,
};
pub use config::TrainConfig;
pub use corr_picture::write_corr_picture;
pub use corrnet::{
    CorrErrorReport, Dihedral, FamilyError, corr_error, load_corrnet, train_corrnet,
};
pub use flownet::{
    SYMMETRY_TOLERANCE_M, flow_error, flow_error_vs_k, load_flownet, train_flownet,
    train_flownet_as,
};
pub use pick_flows::{estimate_pick_flows, estimate_pick_flows_cached};
pub use pickbank::build_pick_bank;
pub use picknet::{pick_error, train_picknet};
pub use picknet_visible::{
    VISIBLE_PICK_RUN, VisiblePickReport, load_visible_picknets, pick_pairs, train_picknet_visible,
    visible_pick_configs, visible_pick_report, visible_pick_val,
};
pub use plot::write_loss_png;
pub use supervised::{Progress, SupervisedRun, SupervisedTask, TaskStart, train_supervised};

use std::path::{Path, PathBuf};

use burn::module::Module;
use clothcorr_nets::NetsError;

/// Errors of training: each names the file or setting and the fix.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A sample of the dataset at `path` cannot be used.
    #[error("training data {path}: {problem}")]
    Data {
        /// The dataset's folder.
        path: PathBuf,
        /// What is wrong, and with which sample.
        problem: String,
    },
    /// A network could not be built, run, loaded or saved.
    #[error(transparent)]
    Nets(#[from] NetsError),
    /// A setting (or what it names, e.g. `--init`'s weights) is unusable, or the loss diverged.
    #[error("invalid training setting: {0}")]
    Config(String),
    /// An output file could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A network's output could not be read back as `f32`s.
    #[error("reading a network's output: {0}")]
    Tensor(String),
    /// The run was asked to stop ([`TrainConfig::cancel`]) and did before a step; its files
    /// are those of the last checkpoint.
    #[error(transparent)]
    Cancelled(#[from] clothcorr_io::Cancelled),
    /// A run's state cannot be read or was made by another run.
    #[error("checkpoint {path}: {problem}; delete the output folder to start afresh")]
    Checkpoint {
        /// The state file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

pub(crate) fn write_err(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Write { path: path.to_owned(), source }
}

/// Number of parameters of a module (for the manifest).
pub fn parameter_count<M: Module>(m: &M) -> usize {
    m.num_params()
}
