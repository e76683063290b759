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

impl From<IoError> for std::io::Error {
    fn from(e: IoError) -> Self {
        std::io::Error::other(e)
    }
}
