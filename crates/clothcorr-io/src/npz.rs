//! `.npz` archives (numpy's `np.savez`) written atomically.

use std::fs::File;
use std::io;
use std::path::Path;

use crate::{IoError, NpzError, write_atomic};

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

/// The longest `.npy` header [`open_npz`] reads (numpy writes about 128 bytes).
pub const MAX_NPY_HEADER_BYTES: usize = 1 << 16;
/// The most arrays an `.npz` [`open_npz`] opens may hold (clothcorr's files hold under 50).
pub const MAX_NPZ_ENTRIES: usize = 4096;

/// Opens the `.npz` at `path` for reading with `ndarray_npy`, after checking every array in it
/// without reading its data: each is stored uncompressed (`np.savez`, not
/// `np.savez_compressed`), has a well-formed `.npy` header of a fixed-size dtype, and declares
/// exactly as many bytes as the archive holds for it. So no array can claim 10¹² elements and
/// make a reader allocate them: what a reader allocates is bounded by the file's size.
pub fn open_npz(path: &Path) -> Result<ndarray_npy::NpzReader<File>, NpzError> {
    let io = |source: io::Error| NpzError::Io { path: path.to_owned(), source };
    let bad = |problem: String| NpzError::Malformed { path: path.to_owned(), problem };
    let file = File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len();
    let mut zip = zip::ZipArchive::new(&file)
        .map_err(|e| bad(format!("not a zip archive, as np.savez writes ({e})")))?;
    if zip.len() > MAX_NPZ_ENTRIES {
        return Err(bad(format!("{} entries (at most {MAX_NPZ_ENTRIES})", zip.len())));
    }
    for k in 0..zip.len() {
        let mut entry = zip.by_index_raw(k).map_err(|e| bad(format!("entry {k}: {e}")))?;
        let name = entry.name().map(|n| n.into_owned()).unwrap_or_else(|_| format!("entry {k}"));
        if entry.compression() != zip::CompressionMethod::Stored {
            return Err(bad(format!(
                "`{name}` is compressed ({}); clothcorr reads uncompressed archives: save \
                 with np.savez, not np.savez_compressed",
                entry.compression()
            )));
        }
        let size = entry.size();
        if size > file_len || entry.compressed_size() != size {
            return Err(bad(format!("`{name}` claims {size} bytes in a {file_len}-byte file")));
        }
        let (header_bytes, data_bytes) =
            npy_layout(&mut entry).map_err(|p| bad(format!("`{name}`: {p}")))?;
        if header_bytes.checked_add(data_bytes) != Some(size) {
            return Err(bad(format!(
                "`{name}` declares {data_bytes} bytes of data but holds {}",
                size.saturating_sub(header_bytes)
            )));
        }
    }
    drop(zip);
    // The zip reader seeks to the directory itself, so the checked file serves as it is.
    ndarray_npy::NpzReader::new(file).map_err(|e| bad(e.to_string()))
}

/// Opens the `.npy` at `path` for reading with `ndarray_npy::ReadNpyExt`, after checking its
/// header as [`open_npz`] checks an archive's entries: a well-formed header of a fixed-size dtype
/// that declares exactly the bytes the file holds after it. The file is returned at its start.
pub fn open_npy(path: &Path) -> Result<File, NpzError> {
    use std::io::Seek;
    let io = |source: io::Error| NpzError::Io { path: path.to_owned(), source };
    let bad = |problem: String| NpzError::Malformed { path: path.to_owned(), problem };
    let mut file = File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len();
    let (header_bytes, data_bytes) = npy_layout(&mut io::BufReader::new(&mut file)).map_err(bad)?;
    if header_bytes.checked_add(data_bytes) != Some(file_len) {
        return Err(bad(format!(
            "the header declares {data_bytes} bytes of data but the file holds {}",
            file_len.saturating_sub(header_bytes)
        )));
    }
    file.rewind().map_err(io)?;
    Ok(file)
}

/// Reads an `.npy` header; returns its length (magic and all) and the data bytes it declares.
fn npy_layout(r: &mut impl io::Read) -> Result<(u64, u64), String> {
    let mut lead = [0u8; 8];
    r.read_exact(&mut lead).map_err(|e| format!("no .npy header ({e})"))?;
    if &lead[..6] != b"\x93NUMPY" {
        return Err("not an .npy array (no \\x93NUMPY magic)".to_owned());
    }
    let len_bytes = match lead[6] {
        1 => 2usize,
        2 | 3 => 4,
        v => return Err(format!(".npy format version {v} (numpy writes 1 to 3)")),
    };
    let mut len = [0u8; 4];
    r.read_exact(&mut len[..len_bytes]).map_err(|e| format!("truncated .npy header ({e})"))?;
    let header_len = u32::from_le_bytes(len) as usize;
    if header_len > MAX_NPY_HEADER_BYTES {
        return Err(format!("a {header_len}-byte .npy header (at most {MAX_NPY_HEADER_BYTES})"));
    }
    let mut header = vec![0u8; header_len];
    r.read_exact(&mut header).map_err(|e| format!("truncated .npy header ({e})"))?;
    let text = std::str::from_utf8(&header).map_err(|_| "a .npy header not in text".to_owned())?;
    let item = dtype_size(dict_value(text, "descr")?)?;
    let shape = parse_shape(dict_value(text, "shape")?)?;
    let data = shape
        .iter()
        .try_fold(item, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    Ok((8 + len_bytes as u64 + header_len as u64, data))
}

/// The text after `'key':` in an .npy header dict, up to the next top-level comma or brace.
fn dict_value<'a>(text: &'a str, key: &str) -> Result<&'a str, String> {
    let pattern = format!("'{key}':");
    let start = text.find(&pattern).ok_or_else(|| format!("no `{key}` in the .npy header"))?;
    let rest = text[start + pattern.len()..].trim_start();
    let end =
        if rest.starts_with('(') { rest.find(')').map(|k| k + 1) } else { rest.find([',', '}']) };
    end.map(|e| rest[..e].trim()).ok_or_else(|| format!("`{key}` in the .npy header is cut off"))
}

/// The bytes of one element of a numpy dtype string such as `'<f4'` or `'|b1'`.
fn dtype_size(descr: &str) -> Result<u64, String> {
    let inner = descr
        .strip_prefix('\'')
        .and_then(|d| d.strip_suffix('\''))
        .ok_or_else(|| format!("dtype {descr} (expected a simple one such as '<f4')"))?;
    let mut chars = inner.chars();
    let order = chars.next();
    let kind = chars.next();
    let size: Option<u64> = chars.as_str().parse().ok();
    match (order, kind, size) {
        (Some('<' | '>' | '|' | '='), Some('f' | 'i' | 'u' | 'b' | 'c'), Some(s @ 1..=16)) => Ok(s),
        _ => Err(format!("dtype {descr} (expected a fixed-size number such as '<f4')")),
    }
}

/// A numpy shape tuple such as `(2304, 3)`, `(5,)` or `()`.
fn parse_shape(text: &str) -> Result<Vec<u64>, String> {
    let inner = text
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("shape {text} (expected a tuple)"))?;
    let dims: Vec<&str> = inner.split(',').map(str::trim).filter(|d| !d.is_empty()).collect();
    if dims.len() > 32 {
        return Err(format!("shape with {} dimensions (numpy allows 32)", dims.len()));
    }
    dims.iter().map(|d| d.parse::<u64>().map_err(|_| format!("shape {text}"))).collect()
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

    fn sample(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
        let path = dir.join("a.npz");
        let a = Array2::from_shape_fn((2, 3), |(i, j)| (i * 3 + j) as f32);
        write_npz_atomic(&path, |npz| {
            npz.add("a", &a)?;
            npz.add("n", &Array0::from_elem((), 7i32))
        })
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    }

    fn refused(path: &Path, bytes: &[u8], what: &str) {
        std::fs::write(path, bytes).unwrap();
        let e = open_npz(path).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains(what), "expected `{what}`, got `{e}`");
    }

    fn replace(bytes: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
        let k = bytes.windows(from.len()).position(|w| w == from).unwrap();
        [&bytes[..k], to, &bytes[k + from.len()..]].concat()
    }

    #[test]
    fn open_npz_checks_every_array_before_anything_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let (path, good) = sample(dir.path());
        let mut npz = open_npz(&path).unwrap();
        let a: Array2<f32> = npz.by_name("a").unwrap();
        assert_eq!(a.dim(), (2, 3));
        // A header claiming 10¹³ × 3 floats, in place of 2 × 3 (the padding keeps its length).
        let pad = |n: usize| [b"(2, 3)}".as_slice(), &vec![b' '; n]].concat();
        refused(&path, &replace(&good, &pad(12), b"(9999999999999, 3)}"), "declares");
        // A shape so large its byte count overflows.
        let overflow = replace(&good, &pad(21), b"(9999999999, 9999999999, 3)}");
        refused(&path, &overflow, "overflows");
        // An object dtype (pickled Python objects) is not read.
        refused(&path, &replace(&good, b"'<f4'", b"'|O8'"), "dtype");
        // A compressed entry (np.savez_compressed): the method field of both zip headers says
        // deflate.
        let mut deflated = good.clone();
        for (sig, at) in [(b"PK\x03\x04", 8), (b"PK\x01\x02", 10)] {
            let k = deflated.windows(4).position(|w| w == sig).unwrap();
            deflated[k + at] = 8;
        }
        refused(&path, &deflated, "np.savez_compressed");
        // Not a zip at all, truncated, empty.
        refused(&path, b"not a zip", "not a zip archive");
        refused(&path, &good[..good.len() / 2], "not a zip archive");
        refused(&path, b"", "not a zip archive");
        let e = open_npz(&dir.path().join("none.npz")).err().unwrap().to_string();
        assert!(e.contains("cannot read") && e.contains("none.npz"), "{e}");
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
