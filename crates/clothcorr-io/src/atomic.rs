//! Writing files atomically: every file clothcorr writes goes through [`write_atomic`], so a
//! crash or a full disk leaves either the old file or the new one, never half of one.
//!
//! What a kill (SIGKILL, power loss) can leave is the temporary file of the write it cut short:
//! `.clothcorr-PID-XXXXXX.tmp` in the output's folder, PID the writer's process id. The long
//! jobs remove those of dead writers when they start ([`remove_stale_temps`]); no other file
//! name is ever touched.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The name every temporary file of [`write_atomic`] starts with.
const TEMP_PREFIX: &str = ".clothcorr-";
/// The name every temporary file of [`write_atomic`] ends with.
const TEMP_SUFFIX: &str = ".tmp";
/// Random characters `tempfile` puts between prefix and suffix (its default).
const TEMP_RANDOM_LEN: usize = 6;
/// A temporary file whose writer cannot be told (one named before the PID was in the name, or
/// no `/proc` to look the PID up in) counts as stale once it is this old: a write holds its
/// temporary file for the seconds it takes to serialise one file, never for an hour.
const UNKNOWN_WRITER_STALE_AFTER: Duration = Duration::from_secs(3600);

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
    // The PID in the name tells a later run whether the writer is still alive
    // ([`remove_stale_temps`]).
    let prefix = format!("{TEMP_PREFIX}{}-", std::process::id());
    builder.prefix(&prefix).suffix(TEMP_SUFFIX).rand_bytes(TEMP_RANDOM_LEN);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(dir).map_err(|e| {
        // tempfile names its random file in the error; the folder is what the user can act on.
        let text = e.to_string();
        let cause = text.split(" at path ").next().unwrap_or(&text);
        io::Error::new(e.kind(), format!("cannot create a file in {}: {cause}", dir.display()))
    })?;
    let value = write(tmp.as_file_mut())?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(value)
}

/// The writer's PID of a temporary file name of [`write_atomic`]: `Some(Some(pid))` for
/// `.clothcorr-PID-XXXXXX.tmp`, `Some(None)` for the older `.clothcorr-XXXXXX.tmp`, `None` for
/// any other name (never one of ours).
fn temp_writer(name: &str) -> Option<Option<u32>> {
    let middle = name.strip_prefix(TEMP_PREFIX)?.strip_suffix(TEMP_SUFFIX)?;
    let random_ok =
        |r: &str| r.len() == TEMP_RANDOM_LEN && r.bytes().all(|b| b.is_ascii_alphanumeric());
    if random_ok(middle) {
        return Some(None);
    }
    let (pid, random) = middle.split_once('-')?;
    if !random_ok(random) || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some(Some(pid.parse().ok()?))
}

/// Whether process `pid` is alive: `Some` where `/proc` can tell (a zombie is dead), `None`
/// where it cannot.
fn process_alive(pid: u32) -> Option<bool> {
    if !Path::new("/proc/self").exists() {
        return None;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state is the field after the command name, which is in parentheses.
        Ok(stat) => Some(
            stat.rsplit_once(')')
                .and_then(|(_, rest)| rest.split_whitespace().next())
                .is_none_or(|state| state != "Z" && state != "X"),
        ),
        Err(_) => Some(false),
    }
}

/// Whether the temporary file `path` (named by [`write_atomic`]) was left by a writer that is
/// gone: its PID names no live process, or, where that cannot be told, it is over an hour old.
/// This process's own files are never stale.
fn is_stale(path: &Path, writer: Option<u32>) -> bool {
    let own = std::process::id();
    match writer.map(|pid| (pid, process_alive(pid))) {
        Some((pid, _)) if pid == own => false,
        Some((_, Some(alive))) => !alive,
        _ => std::fs::symlink_metadata(path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age > UNKNOWN_WRITER_STALE_AFTER),
    }
}

/// Removes from `dir` (not its subfolders) the temporary files [`write_atomic`] left there when
/// a writer was killed mid-write, and returns their paths. Only regular files named
/// `.clothcorr-PID-XXXXXX.tmp` whose process is gone (or, without a PID, over an hour old) are
/// removed: a live writer's temporary file (another `gen --shard I/K` into the same folder) and
/// every other file stay. A missing `dir` has none.
pub fn remove_stale_temps(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut removed = Vec::new();
    for entry in entries {
        let entry = entry?;
        let Some(writer) = entry.file_name().to_str().and_then(temp_writer) else { continue };
        let path = entry.path();
        if !entry.file_type()?.is_file() || !is_stale(&path, writer) {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => removed.push(path),
            // Its writer renamed or removed it in the meantime: nothing left to clean.
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    removed.sort();
    Ok(removed)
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

    #[test]
    fn the_temporary_file_is_named_with_the_writers_pid() {
        let dir = tempfile::tempdir().unwrap();
        let names = write_atomic(&dir.path().join("a.txt"), |_| {
            Ok(std::fs::read_dir(dir.path())
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect::<Vec<_>>())
        })
        .unwrap();
        assert_eq!(names.len(), 1, "{names:?}");
        assert_eq!(temp_writer(&names[0]), Some(Some(std::process::id())), "{names:?}");
        // While it is being written, it is not stale.
        assert!(!is_stale(&dir.path().join(&names[0]), Some(std::process::id())));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn only_temporary_files_of_dead_writers_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        // A process that has exited (and been waited for): its PID names no live process.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let own = std::process::id();
        let stale = format!(".clothcorr-{dead}-aB3xY9.tmp");
        let keep = [
            format!(".clothcorr-{own}-aB3xY9.tmp"), // a live writer's (ours)
            ".clothcorr-1-aB3xY9.tmp".to_owned(),   // init is alive
            ".clothcorr-notes.tmp".to_owned(),      // not our pattern
            format!(".clothcorr-{dead}-ab.tmp"),    // not our pattern
            format!("clothcorr-{dead}-aB3xY9.tmp"), // not our pattern
            "shard_00000.npz".to_owned(),
            "x.tmp".to_owned(),
            ".clothcorr-Zq81aa.tmp".to_owned(), // an old-style name, but fresh
        ];
        for name in keep.iter().chain([&stale]) {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        // A folder with our pattern is not a file we made.
        std::fs::create_dir(dir.path().join(format!(".clothcorr-{dead}-Folder.tmp"))).unwrap();
        let removed = remove_stale_temps(dir.path()).unwrap();
        assert_eq!(removed, [dir.path().join(&stale)]);
        for name in &keep {
            assert!(dir.path().join(name).exists(), "{name} was removed");
        }
        assert!(remove_stale_temps(&dir.path().join("missing")).unwrap().is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn a_read_only_folder_is_a_clear_error_and_leaves_nothing() {
        use std::os::unix::fs::PermissionsExt;
        // /proc refuses new files even to root.
        let err = write_atomic(Path::new("/proc/clothcorr-test.json"), |f| f.write_all(b"x"))
            .unwrap_err();
        assert!(!Path::new("/proc/clothcorr-test.json").exists());
        assert!(!err.to_string().is_empty());
        let dir = tempfile::tempdir().unwrap();
        let ro = dir.path().join("ro");
        std::fs::create_dir(&ro).unwrap();
        std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
        let r = write_atomic(&ro.join("a.txt"), |f| f.write_all(b"x"));
        // Root writes into a 0o555 folder anyway; the refusal is checked where it applies.
        if std::fs::File::create(ro.join("probe")).is_err() {
            let err = r.unwrap_err();
            assert_eq!(err.kind(), io::ErrorKind::PermissionDenied, "{err}");
            assert!(err.to_string().contains("cannot create a file in"), "{err}");
            assert_eq!(std::fs::read_dir(&ro).unwrap().count(), 0);
        }
        std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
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
