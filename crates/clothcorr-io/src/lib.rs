//! What every clothcorr crate shares below its own job: files written atomically
//! ([`write_atomic`]) and the temporary files of killed writes cleaned up
//! ([`remove_stale_temps`]), `.npz` archives written through it ([`write_npz_atomic`]) and
//! checked whole ([`verify_npz`]), the stop request the long loops check ([`Cancel`]), and the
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
mod cancel;
mod error;
#[allow(unsafe_code)]
pub mod isa;
mod json;
mod npz;

pub use atomic::{remove_stale_temps, write_atomic};
pub use cancel::{Cancel, Cancelled};
pub use error::{IoError, NpzError};
pub use json::json_stable;
pub use npz::{
    MAX_NPY_HEADER_BYTES, MAX_NPZ_ENTRIES, NpzArrays, open_npy, open_npz, verify_npz,
    write_npz_atomic,
};
