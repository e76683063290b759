//! What can go wrong in a policy: each error names the file, setting or input and the fix.

use std::path::PathBuf;

use clothcorr_geom::GeomError;
use clothcorr_nets::NetsError;
use clothcorr_tasks::TaskError;

use crate::ConfigError;

/// Errors of the policies. At the [`clothcorr_tasks::Policy`] boundary they become
/// [`TaskError::Policy`] with the policy's label ([`PolicyError::at`]).
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A weights or bank file that is not there.
    #[error("no {what} at {path}; {fix}")]
    Missing {
        /// What the file holds.
        what: &'static str,
        /// Where it was looked for.
        path: PathBuf,
        /// The command that makes it, or the setting that does without it.
        fix: &'static str,
    },
    /// A weights file that does not load.
    #[error("{what} {path}: {source}; {fix}")]
    Weights {
        /// What the file holds.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why it does not load.
        #[source]
        source: NetsError,
        /// The command that remakes it.
        fix: &'static str,
    },
    /// An ensemble member that does not fit the first pick nets.
    #[error(
        "the ensemble member {path} takes other inputs or outputs than the first pick nets; train it with the same --goal-layers and --pick-loss"
    )]
    MemberMismatch {
        /// The member's PickNet1 file.
        path: PathBuf,
    },
    /// A network that failed while running.
    #[error("{net}: {source}")]
    Net {
        /// Which network.
        net: &'static str,
        /// What failed.
        #[source]
        source: NetsError,
    },
    /// A network's output that could not be read back.
    #[error("{net}'s output could not be read: {problem}")]
    Output {
        /// Which network.
        net: &'static str,
        /// What burn said.
        problem: String,
    },
    /// A pick bank made for another towel.
    #[error(
        "the pick bank was built for a {bank_rows}×{bank_cols} towel and this one is {rows}×{cols}; rebuild it with `clothcorr train pickbank` on data of this towel"
    )]
    BankTowel {
        /// The bank's towel rows.
        bank_rows: usize,
        /// The bank's towel columns.
        bank_cols: usize,
        /// This towel's rows.
        rows: usize,
        /// This towel's columns.
        cols: usize,
    },
    /// A pick bank whose descriptor points a symmetry maps outside themselves.
    #[error(
        "the pick bank's points are not closed under the towel's symmetries; rebuild it with `clothcorr train pickbank`"
    )]
    BankSymmetry,
    /// A training example the bank cannot hold.
    #[error("pick bank example: {problem}")]
    BankExample {
        /// What is wrong with it.
        problem: String,
    },
    /// RANSAC alignment that failed.
    #[error("RANSAC: {0}")]
    Ransac(#[source] GeomError),
    /// A configuration given to the builder of another pipeline.
    #[error("{setting}: {fix}")]
    WrongBuilder {
        /// The configuration's label.
        setting: String,
        /// Which builder makes it.
        fix: &'static str,
    },
    /// Simulated lookahead over no candidates.
    #[error("no candidate actions to simulate")]
    NoCandidates,
    /// A HAC-Cloth input or action that cannot be used.
    #[error("{problem}")]
    BadAction {
        /// What is wrong and the fix.
        problem: String,
    },
}

impl PolicyError {
    /// This error as the [`TaskError`] of the policy labelled `policy`.
    pub fn at(self, policy: impl Into<String>) -> TaskError {
        TaskError::Policy { policy: policy.into(), source: Box::new(self) }
    }
}
