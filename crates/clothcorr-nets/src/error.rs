//! The crate's error type, and the input checks the models run at their entry points.
//!
//! Every variant names the offending input (or file) and says how to fix it, so that a caller can
//! show the message as is.

use std::path::PathBuf;

/// Everything that can go wrong in `clothcorr-nets` on bad data or bad files.
#[derive(Debug, thiserror::Error)]
pub enum NetsError {
    /// A tensor or array has the wrong shape.
    #[error("{what} has shape {got:?}, expected {expected}; pass a tensor of that shape")]
    Shape {
        /// What the tensor is (e.g. "FlowNet3d obs_xyz").
        what: String,
        /// The expected shape in words (e.g. "[N, 3] with N = 64 (the goal's N)").
        expected: String,
        /// The shape that was passed.
        got: Vec<usize>,
    },
    /// A cloud, graph or batch has no points.
    #[error("{what} is empty; pass at least one point (and one edge list entry per node)")]
    Empty {
        /// What was empty.
        what: String,
    },
    /// An input holds NaN or ±inf.
    #[error(
        "{what} holds a non-finite value ({value}) at flat element {index}; clean the input (NaN \
         usually comes from a failed simulation step or an empty depth pixel)"
    )]
    NonFinite {
        /// What the tensor is.
        what: String,
        /// The flat (row-major) index of the first bad element.
        index: usize,
        /// The bad value.
        value: f32,
    },
    /// A graph or neighbour index points outside the node set.
    #[error(
        "{what} holds index {index}, but there are only {len} nodes; build the indices for the \
         cloud that is passed (batched graphs need per-sample offsets)"
    )]
    IndexOutOfRange {
        /// Which index array.
        what: String,
        /// The bad index.
        index: i64,
        /// The number of nodes.
        len: usize,
    },
    /// A model configuration is unusable (e.g. zero width, heads not dividing the embedding).
    #[error("invalid {model} config: {reason}")]
    Config {
        /// The model whose config it is.
        model: &'static str,
        /// What is wrong and what to use instead.
        reason: String,
    },
    /// A weights file does not exist or cannot be read.
    #[error(
        "cannot read weights file {path}: {source}; check the path (weights are written by \
         `clothcorr train …` or shipped under models/)"
    )]
    WeightsMissing {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A weights file is not a valid safetensors file or lacks the clothcorr metadata.
    #[error(
        "weights file {path} is corrupt: {reason}; re-download or re-train it (a truncated copy \
         is the usual cause)"
    )]
    WeightsCorrupt {
        /// The file.
        path: PathBuf,
        /// What the parser found.
        reason: String,
    },
    /// A weights file holds another model than the one asked for.
    #[error("weights file {path} holds a {found} model, not a {expected}; load it as a {found}")]
    WrongModel {
        /// The file.
        path: PathBuf,
        /// The model kind asked for.
        expected: &'static str,
        /// The model kind in the file.
        found: String,
    },
    /// A weights file's tensors do not fit the model built from its config.
    #[error(
        "weights file {path} does not fit its model: {details}; the file was written by a \
         different version of the model: re-train it or load it with the matching config"
    )]
    WeightsMismatch {
        /// The file.
        path: PathBuf,
        /// Each mismatching, missing or unexpected tensor.
        details: String,
    },
    /// A layer refused its input or config.
    #[error(transparent)]
    Layer(#[from] crate::layers::LayerError),
    /// Building an index (kNN, FPS, ball query) failed.
    #[error(transparent)]
    Geom(#[from] clothcorr_geom::GeomError),
    /// Writing a weights file failed.
    #[error("cannot write weights file {path}: {source}; check that the directory is writable")]
    WeightsWrite {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Shorthand for results in this crate.
pub type Result<T, E = NetsError> = std::result::Result<T, E>;

/// Checks that `values` (a flattened tensor) holds only finite numbers.
pub fn check_finite(what: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => {
            Err(NetsError::NonFinite { what: what.to_owned(), index, value: values[index] })
        }
        None => Ok(()),
    }
}

/// Checks that every index lies in `0..len`.
pub fn check_indices(what: &str, indices: &[i64], len: usize) -> Result<()> {
    match indices.iter().find(|&&i| i < 0 || i as usize >= len) {
        Some(&index) => Err(NetsError::IndexOutOfRange { what: what.to_owned(), index, len }),
        None => Ok(()),
    }
}

/// Checks a shape against an expected one; `None` entries match any size.
pub fn check_shape(what: &str, got: &[usize], expected: &[Option<usize>]) -> Result<()> {
    let fits = got.len() == expected.len()
        && got.iter().zip(expected).all(|(g, e)| e.is_none_or(|e| e == *g));
    if fits {
        Ok(())
    } else {
        let words: Vec<String> =
            expected.iter().map(|e| e.map_or_else(|| "_".to_owned(), |e| e.to_string())).collect();
        Err(NetsError::Shape {
            what: what.to_owned(),
            expected: format!("[{}]", words.join(", ")),
            got: got.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finite_check_names_first_bad_element() {
        assert!(check_finite("x", &[0.0, 1.0]).is_ok());
        let err = check_finite("obs", &[0.0, f32::NAN, f32::INFINITY]).unwrap_err();
        assert!(matches!(err, NetsError::NonFinite { index: 1, .. }));
        assert!(err.to_string().contains("obs"));
    }

    #[test]
    fn index_check_rejects_negative_and_too_large() {
        assert!(check_indices("e", &[0, 3], 4).is_ok());
        assert!(check_indices("e", &[-1], 4).is_err());
        assert!(matches!(
            check_indices("e", &[0, 4], 4),
            Err(NetsError::IndexOutOfRange { index: 4, len: 4, .. })
        ));
    }

    #[test]
    fn shape_check_accepts_wildcards() {
        assert!(check_shape("x", &[5, 3], &[None, Some(3)]).is_ok());
        let err = check_shape("x", &[5, 4], &[None, Some(3)]).unwrap_err();
        assert!(err.to_string().contains("[_, 3]"), "{err}");
        assert!(check_shape("x", &[5], &[None, Some(3)]).is_err());
    }
}
