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

/// Reads every entry of the `.npz` at `path` to its end, which checks each entry's CRC-32
/// against the archive's, and returns the entry names (`x.npy`). An error says what is wrong:
/// the file is missing or truncated (no readable directory), or an entry's bytes differ from
/// what was written. This is what a resume trusts before it skips a file.
pub fn verify_npz(path: &Path) -> io::Result<Vec<String>> {
    let invalid = |what: String| io::Error::new(io::ErrorKind::InvalidData, what);
    let file = File::open(path)?;
    let mut archive = zip::ZipArchive::new(io::BufReader::new(file))
        .map_err(|e| invalid(format!("not a readable .npz archive ({e})")))?;
    let mut names = Vec::with_capacity(archive.len());
    for i in 0..archive.len() {
        let mut entry =
            archive.by_index(i).map_err(|e| invalid(format!("entry {i} unreadable ({e})")))?;
        let name = entry.name().map(|n| n.into_owned()).unwrap_or_else(|_| format!("#{i}"));
        io::copy(&mut entry, &mut io::sink())
            .map_err(|e| invalid(format!("entry `{name}`: {e} (its bytes are corrupt)")))?;
        names.push(name);
    }
    Ok(names)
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
    fn verify_finds_flipped_bytes_and_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npz");
        let a = Array2::from_shape_fn((20, 30), |(i, j)| (i * 30 + j) as f32);
        write_npz_atomic(&path, |npz| npz.add("a", &a)).unwrap();
        assert_eq!(verify_npz(&path).unwrap(), ["a.npy"]);
        let good = std::fs::read(&path).unwrap();
        // A byte of the array's data flipped: the CRC-32 no longer matches.
        let mut bad = good.clone();
        bad[good.len() / 2] ^= 0x40;
        std::fs::write(&path, &bad).unwrap();
        let err = verify_npz(&path).unwrap_err().to_string();
        assert!(err.contains("`a.npy`") && err.contains("corrupt"), "{err}");
        // Cut short: no directory at the end.
        std::fs::write(&path, &good[..good.len() - 10]).unwrap();
        assert!(verify_npz(&path).is_err());
        assert!(verify_npz(&dir.path().join("missing.npz")).is_err());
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
