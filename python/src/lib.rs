//! `clothcorr._clothcorr`: the Rust core of the `clothcorr` Python package.
//!
//! The gymnasium classes (`clothcorr.ClothEnv`, `clothcorr.VectorEnv`) are Python
//! (`python/clothcorr/`), each wrapping one core object here: [`env::CoreEnv`] or
//! [`env::CoreVecEnv`], which step the Rust environment with the GIL released. The simulator
//! ([`sim`]), the suites, policies and evaluation ([`tasks`]) and the metrics ([`metrics`]) are
//! exposed as they are. Every error the Rust libraries return becomes a
//! `clothcorr.ClothcorrError` (a `ValueError`) carrying the Rust message; input is checked
//! before it reaches code that could panic.

use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

mod arrays;
mod env;
mod metrics;
mod sim;
mod tasks;

create_exception!(
    _clothcorr,
    ClothcorrError,
    PyValueError,
    "An error of the Rust library (bad input, a missing file, a failed simulation), with its message."
);

/// `e`'s message followed by those of its sources not already in it.
fn message(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let more = s.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = s.source();
    }
    text
}

/// A Rust error as a `ClothcorrError`.
pub(crate) fn py_err(e: impl std::error::Error) -> PyErr {
    ClothcorrError::new_err(message(&e))
}

/// A `ClothcorrError` with `text`.
pub(crate) fn bad(text: impl Into<String>) -> PyErr {
    ClothcorrError::new_err(text.into())
}

#[pymodule]
fn _clothcorr(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ClothcorrError", m.py().get_type::<ClothcorrError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    env::register(m)?;
    sim::register(m)?;
    tasks::register(m)?;
    metrics::register(m)?;
    Ok(())
}
