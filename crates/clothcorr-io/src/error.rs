/// Errors of the `.npz` writer. A write's own errors are [`std::io::Error`]s (the callers name
/// the file); these say which part of an archive failed, and turn into an `io::Error` (with this
/// error inside) where a write closure needs one.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// An array could not be encoded or written into the archive.
    #[error("cannot add the array `{name}` to the .npz archive: {source}")]
    AddArray {
        /// The array's name in the archive (without `.npy`).
        name: String,
        /// What went wrong.
        #[source]
        source: ndarray_npy::WriteNpzError,
    },
    /// The archive's directory could not be written after its arrays.
    #[error("cannot finish the .npz archive: {source}")]
    FinishArchive {
        /// What went wrong.
        #[source]
        source: ndarray_npy::WriteNpzError,
    },
}

/// An `.npz` that [`crate::open_npz`] refuses before any array is read.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    /// The file cannot be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not an `.npz` clothcorr can read, or one of its arrays claims more data than
    /// it holds.
    #[error("{path} is not a readable .npz: {problem}")]
    Malformed {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong, and the fix where there is one.
        problem: String,
    },
}

impl NpzError {
    /// What is wrong, without the path (for callers whose own error names the file).
    pub fn problem(&self) -> String {
        match self {
            Self::Io { source, .. } => source.to_string(),
            Self::Malformed { problem, .. } => problem.clone(),
        }
    }
}

impl From<IoError> for std::io::Error {
    fn from(e: IoError) -> Self {
        std::io::Error::other(e)
    }
}
