//! Goal generators, named benchmark suites, metrics (particle distance, coverage, NI), the
//! [`Policy`] trait with its episode runner and evaluation, and datasets on disk.
//!
//! ```no_run
//! use clothcorr_tasks::{load_or_generate, default_suite_root};
//!
//! let (suite, _status) = load_or_generate(&default_suite_root(), "fold-aligned")?;
//! assert_eq!(suite.cases.len(), 40);
//! # Ok::<(), clothcorr_tasks::TaskError>(())
//! ```
//!
//! Conventions are the simulator's: right-handed, z up, table z = 0, metres, f32; distances are
//! reported in mm.

pub mod canonical;
pub mod corr_data;
mod error;
mod fold_data;
mod fold_generators;
pub mod goals;
pub mod goals_dir;
pub mod metrics;
mod nearest;
mod policy;
mod suite;

pub use canonical::{CANONICAL_FOLDS, canonical_fold_action, canonical_fold_goal};
pub use corr_data::{CorrData, CorrGoals, CorrSample, CorrSpec};
pub use error::TaskError;
pub use fold_data::{FoldData, FoldSample};
pub use fold_generators::{FoldGenerator, wide_fold_action};
pub use goals_dir::{GOALS_FILE, GoalsCase, GoalsFile, export_goals_dir, load_goals_dir};
pub use metrics::{
    EpisodeMetrics, JudgedOn, SUCCESS_THRESHOLDS_MM, Stats, covered_fraction, flat_covered_area,
    grid_symmetries, particle_distance_aligned_mm, particle_distance_aligned_sym_mm,
    particle_distance_mm, particle_distance_sym_mm,
};
pub use nearest::{NearestGoal, NearestReport, nearest_training_goals};
pub use policy::{
    CaseResult, CloudObservation, Decision, Episode, EpisodeOptions, Evaluation, Observation,
    Policy, Privilege, PrivilegedState, SuccessRates, Summary, case_seed, evaluate, run_episode,
};
pub use suite::{
    CacheStatus, Case, GENERATOR_VERSION, MAX_START_DRAWS, SMOOTH_START_CEILING, SUITES, Suite,
    SuiteKind, SuiteOnDisk, SuiteSpec, default_suite_root, fingerprint, fold_goal, generate_suite,
    load_or_generate, load_or_generate_with, load_suite, read_suite, save_suite, suite_spec,
    valid_case_id,
};
pub mod dataset;
