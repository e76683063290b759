//! A seeded mutation fuzzer for clothcorr's file readers.
//!
//! Each [`Target`] is one reader (`load_state_npz`, `FoldData::load`, `read_suite`,
//! `load_model`, …) with a seed corpus of valid files that clothcorr itself writes
//! ([`Target::corpus`]). Execution `i` of a run with seed `s` mutates one corpus file by a
//! deterministic function of `(s, i)` ([`mutate::mutated`]): bit flips, interesting integers and
//! floats (NaN, ±Inf, 2³¹, 2⁶⁴ − 1), truncation, deleted, inserted and duplicated ranges, huge
//! numbers in text (declared shapes, JSON counts), swapped dtypes, and writes into the zip
//! directory. The reader must return, `Ok` or `Err`, and never panic, hang or allocate without
//! bound. Because inputs are a function of the index, a crash is reported by its index and the
//! input is rebuilt from it, so nothing is written per execution.
//!
//! [`driver`] runs executions in worker processes under an address-space limit and a time
//! limit, so an abort, an out-of-memory or a hang is caught, bisected to its index and
//! reported rather than taking the run down.

pub mod driver;
pub mod mutate;
pub mod targets;

pub use driver::{Finding, FindingKind, Limits, RunReport, WorkerReport, run_range, run_target};
pub use targets::{Corpus, Target};

/// Errors of the fuzzer itself (not of the readers under test, whose errors are expected).
#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    /// Building the seed corpus failed.
    #[error("building the seed corpus of `{target}`: {problem}")]
    Corpus {
        /// The target.
        target: &'static str,
        /// What failed.
        problem: String,
    },
    /// A file of the work folder could not be written or restored.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}
