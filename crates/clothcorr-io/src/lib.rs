//! What every clothcorr crate shares below its own job: files written atomically
//! ([`write_atomic`]), `.npz` archives written through it ([`write_npz_atomic`]), and the
//! run-time choice of instruction set for hot loops ([`dispatched!`], [`isa`]).
//!
//! ```
//! use ndarray::Array1;
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("a.npz");
//! clothcorr_io::write_npz_atomic(&path, |npz| npz.add("x", &Array1::<f32>::zeros(3)))?;
//! assert!(path.exists());
//! # Ok::<(), std::io::Error>(())
//! ```

mod atomic;
mod error;
#[allow(unsafe_code)]
pub mod isa;
mod npz;

pub use atomic::write_atomic;
pub use error::{IoError, NpzError};
pub use npz::{MAX_NPY_HEADER_BYTES, MAX_NPZ_ENTRIES, NpzArrays, open_npz, write_npz_atomic};
