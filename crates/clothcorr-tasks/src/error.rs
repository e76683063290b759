use std::path::PathBuf;

/// Errors of goals, suites, metrics, episodes and datasets. Each names the problem and the fix.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// A simulator error: an invalid towel, state or action, or a state file that cannot be read.
    #[error(transparent)]
    Sim(#[from] clothcorr_sim::SimError),
    /// A camera, rendering or point-cloud error.
    #[error(transparent)]
    Vision(#[from] clothcorr_vision::VisionError),
    /// A geometry error (alignment, neighbour search).
    #[error(transparent)]
    Geom(#[from] clothcorr_geom::GeomError),
    /// Two states (or a state and a per-particle array) whose particle counts differ, so they are
    /// not of the same towel.
    #[error(
        "{what}: got {got} particles but expected {expected}; compare states of the same towel"
    )]
    ParticleCountMismatch {
        /// What was compared (a state, a goal, a cloud).
        what: &'static str,
        /// The particle count of the towel.
        expected: usize,
        /// The count found.
        got: usize,
    },
    /// A policy asked to act on a real camera's clouds that reads what only a simulator knows.
    #[error(
        "policy {policy} reads {needs}, which a real camera does not give; plan with a policy \
         that needs no simulator state (ffan-corrnet, hac-fold-estimated, hac-fold-goal-points, \
         hac-smooth-none; docs/real-data.md)"
    )]
    NeedsSimulator {
        /// The policy's label.
        policy: String,
        /// What it reads, in words.
        needs: String,
    },
    /// A state, cloud or goal with no particles (or no points) where at least one is needed.
    #[error("{what} holds no particles; pass a state of the suite's towel")]
    Empty {
        /// What was empty.
        what: &'static str,
    },
    /// A state, cloud or flow with a NaN or infinite coordinate.
    #[error("{what} holds a non-finite coordinate at particle {index}; {}", not_finite_fix(what))]
    NotFinite {
        /// What held it.
        what: &'static str,
        /// The first particle (or point) with a non-finite coordinate.
        index: usize,
    },
    /// A smoothing case that drew no start under its suite's coverage ceiling.
    #[error(
        "suite `{suite}` case {case}: none of {draws} starts covers at most {ceiling} of the flat towel's area (the lowest covers {lowest}); raise the suite's max_start_coverage"
    )]
    StartTooFlat {
        /// The suite.
        suite: &'static str,
        /// The case's id.
        case: String,
        /// How many starts were drawn.
        draws: usize,
        /// The lowest covered fraction among them.
        lowest: f32,
        /// The suite's ceiling.
        ceiling: f32,
    },
    /// A suite name that is not one of the built-in suites.
    #[error("unknown suite `{name}`; run `clothcorr suite list` for the names ({known})")]
    UnknownSuite {
        /// The name asked for.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// A file that cannot be read or written.
    #[error("cannot {action} {path}: {source}")]
    Io {
        /// What was attempted (`read` or `write`).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A suite cache, dataset manifest or pick-bank file that cannot be parsed or disagrees with
    /// itself.
    #[error("malformed {path}: {problem}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// A suite cache whose index is current but whose files are not what it says (missing,
    /// changed, malformed, or named outside the folder), or one that must be regenerated in a
    /// folder holding someone else's files.
    #[error(
        "the suite cache {dir} is damaged: {problem}; restore the files, or remove the folder \
         and clothcorr generates the suite again"
    )]
    SuiteDamaged {
        /// The suite's folder.
        dir: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A policy that failed to plan (its own error, boxed).
    #[error("policy `{policy}` failed: {source}")]
    Policy {
        /// The policy's label.
        policy: String,
        /// The policy's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A pick-and-place action from a policy that the simulator refused (a pick off the cloth, a
    /// non-finite place).
    #[error("policy `{policy}`'s action {step} on case {case} was rejected: {source}")]
    ActionRejected {
        /// The policy's label.
        policy: String,
        /// The action's index in the episode, from 0.
        step: usize,
        /// The case's id.
        case: String,
        /// The simulator's reason.
        #[source]
        source: clothcorr_sim::SimError,
    },
    /// A fold-sample training folder whose manifest or sample files are missing, malformed or
    /// inconsistent.
    #[error("training data {path}: {problem}")]
    Data {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// The job was asked to stop ([`clothcorr_io::Cancel`]) and did at a unit boundary.
    #[error(transparent)]
    Cancelled(#[from] clothcorr_io::Cancelled),
    /// A dataset request that cannot make a dataset (no samples, a zero shard size, a rotate fraction
    /// outside 0 to 1, a shard index not below the shard count).
    #[error("invalid dataset request: {problem}")]
    InvalidDataset {
        /// What is wrong with the request.
        problem: String,
    },
    /// An output folder holding a dataset generated with other settings than the ones asked for.
    #[error(
        "{dir} holds a dataset made with different settings ({problem}); use another --out or delete it"
    )]
    DatasetMismatch {
        /// The output folder.
        dir: PathBuf,
        /// Which settings differ.
        problem: String,
    },
}

impl TaskError {
    pub(crate) fn io(action: &'static str, path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io { action, path: path.to_owned(), source }
    }
}

/// Where a non-finite value came from, by what held it: a network's output points at its
/// weights, a cloud at its source, a state at the simulation or file.
fn not_finite_fix(what: &str) -> &'static str {
    if what.starts_with("estimated") {
        "a network produced it: check its weights file for NaN or Inf (retrain it) and its input"
    } else if what.contains("cloud") {
        "check the observation or state file it came from"
    } else {
        "check the state file, or the simulation that made it"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_value_is_blamed_on_what_made_it() {
        let msg = |what| TaskError::NotFinite { what, index: 3 }.to_string();
        assert!(msg("estimated flow").contains("weights file"), "{}", msg("estimated flow"));
        assert!(msg("goal cloud").contains("observation"), "{}", msg("goal cloud"));
        assert!(msg("state").contains("simulation"), "{}", msg("state"));
    }
}
