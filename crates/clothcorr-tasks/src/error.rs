use std::path::PathBuf;

/// Errors of goals, suites, metrics, episodes and datasets. Each names the problem and the fix.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error(transparent)]
    Sim(#[from] clothcorr_sim::SimError),
    #[error(transparent)]
    Vision(#[from] clothcorr_vision::VisionError),
    #[error(transparent)]
    Geom(#[from] clothcorr_geom::GeomError),
    #[error(
        "{what}: got {got} particles but expected {expected}; compare states of the same towel"
    )]
    ParticleCountMismatch { what: &'static str, expected: usize, got: usize },
    #[error("{what} holds no particles; pass a state of the suite's towel")]
    Empty { what: &'static str },
    #[error(
        "{what} holds a non-finite coordinate at particle {index}; check the simulation that made it"
    )]
    NotFinite { what: &'static str, index: usize },
    #[error("unknown suite `{name}`; run `clothcorr suite list` for the names ({known})")]
    UnknownSuite { name: String, known: String },
    #[error("cannot {action} {path}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("malformed {path}: {problem}; delete it and it is regenerated")]
    Malformed { path: PathBuf, problem: String },
    #[error("policy `{policy}` failed: {source}")]
    Policy {
        policy: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("policy `{policy}`'s action {step} on case {case} was rejected: {source}")]
    ActionRejected {
        policy: String,
        step: usize,
        case: String,
        #[source]
        source: clothcorr_sim::SimError,
    },
    #[error("training data {path}: {problem}")]
    Data { path: PathBuf, problem: String },
    #[error("invalid dataset request: {problem}")]
    InvalidDataset { problem: String },
    #[error(
        "{dir} holds a dataset made with different settings ({problem}); use another --out or delete it"
    )]
    DatasetMismatch { dir: PathBuf, problem: String },
}

impl TaskError {
    pub(crate) fn io(action: &'static str, path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io { action, path: path.to_owned(), source }
    }
}
