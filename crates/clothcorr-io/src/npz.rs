//! `.npz` archives (numpy's `np.savez`) written atomically.

use std::fs::File;
use std::io;
use std::path::Path;

use crate::{IoError, write_atomic};

/// The arrays of an `.npz` being written by [`write_npz_atomic`].
pub struct NpzArrays<'a> {
    npz: ndarray_npy::NpzWriter<&'a mut File>,
}

impl NpzArrays<'_> {
    /// Adds `array` as `name` (`name.npy` in the archive).
    pub fn add<S, D>(&mut self, name: &str, array: &ndarray::ArrayBase<S, D>) -> Result<(), IoError>
    where
        S: ndarray::Data,
        S::Elem: ndarray_npy::WritableElement,
        D: ndarray::Dimension,
    {
        self.npz
            .add_array(name, array)
            .map_err(|source| IoError::AddArray { name: name.to_owned(), source })
    }
}

/// Writes the `.npz` at `path` atomically ([`write_atomic`]): `add` puts its arrays in, then
/// the archive is finished. Every `.npz` clothcorr writes goes through here. An [`IoError`] of
/// `add` or of the archive comes back as the [`io::Error`]'s inner error.
pub fn write_npz_atomic(
    path: &Path,
    add: impl FnOnce(&mut NpzArrays<'_>) -> Result<(), IoError>,
) -> io::Result<()> {
    write_atomic(path, |file| {
        let mut arrays = NpzArrays { npz: ndarray_npy::NpzWriter::new(file) };
        add(&mut arrays)?;
        arrays.npz.finish().map_err(|source| IoError::FinishArchive { source })?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array0, Array2};
    use ndarray_npy::NpzReader;

    #[test]
    fn arrays_read_back_under_their_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub").join("a.npz");
        let a = Array2::from_shape_fn((2, 3), |(i, j)| (i * 3 + j) as f32);
        write_npz_atomic(&path, |npz| {
            npz.add("a", &a)?;
            npz.add("n", &Array0::from_elem((), 7i32))
        })
        .unwrap();
        let mut npz = NpzReader::new(File::open(&path).unwrap()).unwrap();
        assert_eq!(npz.by_name::<ndarray::OwnedRepr<f32>, ndarray::Ix2>("a").unwrap(), a);
        let n: Array0<i32> = npz.by_name("n").unwrap();
        assert_eq!(n.into_scalar(), 7);
    }

    #[test]
    fn a_failed_archive_leaves_no_file_and_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npz");
        let e = write_npz_atomic(&path, |npz| {
            npz.add("a", &Array0::from_elem((), 1i32))?;
            // A second entry of one name is refused by the zip writer.
            npz.add("a", &Array0::from_elem((), 2i32))
        })
        .unwrap_err();
        assert!(e.to_string().contains("`a`"), "{e}");
        assert!(matches!(
            e.get_ref().and_then(|inner| inner.downcast_ref::<IoError>()),
            Some(IoError::AddArray { .. })
        ));
        assert!(!path.exists());
    }
}
