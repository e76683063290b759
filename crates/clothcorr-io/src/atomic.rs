//! Writing files atomically: every file clothcorr writes goes through [`write_atomic`], so a
//! crash or a full disk leaves either the old file or the new one, never half of one.

use std::fs::File;
use std::io;
use std::path::Path;

/// Writes `path` by calling `write` on a temporary file in the same directory, syncing it and
/// renaming it over `path`. The parent directory is created if missing. The file gets the
/// permissions a plain `File::create` would give it (0o666 less the umask), not the temporary
/// file's owner-only 0o600, so shipped weights and data stay readable to others.
///
/// Only a regular file (or nothing) at `path` is replaced: a device, a FIFO, a socket, a
/// symbolic link or a folder there is an error naming it, since renaming over it would replace
/// the special file with a regular one (`--out /dev/null` run as root).
pub fn write_atomic<T>(
    path: &Path,
    write: impl FnOnce(&mut File) -> io::Result<T>,
) -> io::Result<T> {
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        let kind = meta.file_type();
        if !kind.is_file() {
            let what = if kind.is_symlink() {
                "a symbolic link"
            } else if kind.is_dir() {
                "a folder"
            } else {
                "a device, FIFO or socket"
            };
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{} is {what}, not a regular file; clothcorr writes only regular files \
                     (atomically, by renaming over them): give another path",
                    path.display()
                ),
            ));
        }
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir)?;
    let mut builder = tempfile::Builder::new();
    builder.prefix(".clothcorr-").suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(dir)?;
    let value = write(tmp.as_file_mut())?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn failed_write_leaves_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_atomic(&path, |f| f.write_all(b"old")).unwrap();
        let r: io::Result<()> = write_atomic(&path, |f| {
            f.write_all(b"partial")?;
            Err(io::Error::other("disk full"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn special_files_and_links_are_refused_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.txt");
        std::fs::write(&target, b"keep").unwrap();
        let link = dir.path().join("link.txt");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let err = write_atomic(&link, |f| f.write_all(b"x")).unwrap_err().to_string();
        assert!(err.contains("symbolic link"), "{err}");
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"keep");
        let folder = dir.path().join("folder");
        std::fs::create_dir(&folder).unwrap();
        let err = write_atomic(&folder, |f| f.write_all(b"x")).unwrap_err().to_string();
        assert!(err.contains("a folder"), "{err}");
        // A character device: /dev/null stays a device.
        let err = write_atomic(Path::new("/dev/null"), |f| f.write_all(b"x")).unwrap_err();
        assert!(err.to_string().contains("device"), "{err}");
        assert!(!std::fs::metadata("/dev/null").unwrap().file_type().is_file());
    }

    #[cfg(unix)]
    #[test]
    fn written_files_get_plain_file_permissions() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain.txt");
        File::create(&plain).unwrap();
        let atomic = dir.path().join("atomic.txt");
        write_atomic(&atomic, |f| f.write_all(b"x")).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&atomic), mode(&plain));
    }
}
