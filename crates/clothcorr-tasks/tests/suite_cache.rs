//! The suite cache refuses what it did not write: changed or missing case files, paths leaving
//! the folder, links; it says why it regenerates, never overwrites someone's files, and two
//! processes generating one suite at once leave one intact copy.

use std::path::Path;

use clothcorr_sim::{SimParams, TowelParams};
use clothcorr_tasks::{
    CacheStatus, Suite, SuiteOnDisk, TaskError, generate_suite, load_or_generate_with, read_suite,
    save_suite, suite_spec, valid_case_id,
};

const SMALL_TOWEL: TowelParams = TowelParams { rows: 16, cols: 16, spacing: 0.00625, mass: 0.0054 };
/// The suite with the fewest cases (the named canonical folds), on a small towel: fast.
const NAME: &str = "fold-canonical";

fn fresh(root: &Path) -> Suite {
    let (suite, status) =
        load_or_generate_with(root, NAME, &SMALL_TOWEL, &SimParams::default()).unwrap();
    assert!(
        matches!(status, CacheStatus::Generated(ref why) if why.contains("no copy")),
        "{status:?}"
    );
    suite
}

fn load(root: &Path) -> Result<(Suite, CacheStatus), TaskError> {
    load_or_generate_with(root, NAME, &SMALL_TOWEL, &SimParams::default())
}

fn damaged(r: Result<(Suite, CacheStatus), TaskError>, what: &str) -> String {
    match r {
        Err(e @ TaskError::SuiteDamaged { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(what) && msg.contains("remove the folder"), "{msg}");
            msg
        }
        other => panic!("expected a damaged-suite error about {what}, got {other:?}"),
    }
}

fn index(root: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(root.join(NAME).join("index.json")).unwrap())
        .unwrap()
}

fn write_index(root: &Path, v: &serde_json::Value) {
    std::fs::write(root.join(NAME).join("index.json"), serde_json::to_string(v).unwrap()).unwrap();
}

#[test]
fn a_cached_suite_is_read_back_and_a_changed_case_file_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let made = fresh(root.path());
    let (again, status) = load(root.path()).unwrap();
    assert_eq!(status, CacheStatus::Loaded);
    assert_eq!(again, made);
    // A valid state file put in place of a case (another case's goal): same format, other bits.
    let dir = root.path().join(NAME);
    let first = &made.cases[0].id;
    let second = &made.cases[1].id;
    std::fs::copy(dir.join(format!("{second}_goal.npz")), dir.join(format!("{first}_goal.npz")))
        .unwrap();
    damaged(load(root.path()), "checksum");
    // Nothing was regenerated over it.
    assert_eq!(
        std::fs::read(dir.join(format!("{first}_goal.npz"))).unwrap(),
        std::fs::read(dir.join(format!("{second}_goal.npz"))).unwrap()
    );
}

#[test]
fn a_missing_case_file_is_reported_not_regenerated() {
    let root = tempfile::tempdir().unwrap();
    let made = fresh(root.path());
    let dir = root.path().join(NAME);
    let index_before = std::fs::read(dir.join("index.json")).unwrap();
    std::fs::remove_file(dir.join(format!("{}_start.npz", made.cases[2].id))).unwrap();
    damaged(load(root.path()), "missing");
    assert_eq!(std::fs::read(dir.join("index.json")).unwrap(), index_before);
}

#[test]
fn case_paths_never_leave_the_folder() {
    let root = tempfile::tempdir().unwrap();
    fresh(root.path());
    let good = index(root.path());
    // A case id that would make `suite render` write outside --out.
    let mut v = good.clone();
    v["cases"][0]["id"] = "../../x".into();
    write_index(root.path(), &v);
    damaged(load(root.path()), "not a plain name");
    // Case files named by path instead of the suite's own names.
    for path in ["/etc/passwd", "../fold-aligned/000_start.npz", "sub/000_start.npz"] {
        let mut v = good.clone();
        v["cases"][0]["start"] = path.into();
        write_index(root.path(), &v);
        damaged(load(root.path()), "in its own folder");
    }
    // A case file that is a symbolic link to a foreign (even valid) state file.
    write_index(root.path(), &good);
    #[cfg(unix)]
    {
        let dir = root.path().join(NAME);
        let name = format!("{}_start.npz", good["cases"][0]["id"].as_str().unwrap());
        let elsewhere = root.path().join("foreign.npz");
        std::fs::rename(dir.join(&name), &elsewhere).unwrap();
        std::os::unix::fs::symlink(&elsewhere, dir.join(&name)).unwrap();
        damaged(load(root.path()), "not a regular file");
    }
    assert!(valid_case_id("000") && valid_case_id("double-triangle") && valid_case_id("a_b"));
    for bad in ["", "..", "a/b", "a\\b", "C:x", "a.b", &"x".repeat(65)] {
        assert!(!valid_case_id(bad), "{bad:?}");
    }
}

#[test]
fn a_stale_copy_is_regenerated_with_its_reason_but_foreign_files_are_kept() {
    let root = tempfile::tempdir().unwrap();
    fresh(root.path());
    let mut v = index(root.path());
    v["fingerprint"] = "0000000000000000".into();
    write_index(root.path(), &v);
    let dir = root.path().join(NAME);
    std::fs::write(dir.join("my_notes.txt"), b"mine").unwrap();
    let msg = damaged(load(root.path()), "my_notes.txt");
    assert!(msg.contains("move them away"), "{msg}");
    assert_eq!(std::fs::read(dir.join("my_notes.txt")).unwrap(), b"mine");
    std::fs::remove_file(dir.join("my_notes.txt")).unwrap();
    let (_, status) = load(root.path()).unwrap();
    assert!(
        matches!(status, CacheStatus::Generated(ref why) if why.contains("stale") && why.contains("0000000000000000")),
        "{status:?}"
    );
    assert_eq!(load(root.path()).unwrap().1, CacheStatus::Loaded);
    // Only the suite folder and its lock are left at the root: no temporary folders.
    let mut names: Vec<String> = std::fs::read_dir(root.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, [format!(".{NAME}.lock"), NAME.to_owned()]);
}

#[test]
fn an_index_without_checksums_is_stale_and_a_broken_one_damaged() {
    let root = tempfile::tempdir().unwrap();
    let spec = suite_spec(NAME).unwrap();
    let params = SimParams::default();
    let suite = generate_suite(spec, &SMALL_TOWEL, &params, None).unwrap();
    let dir = root.path().join(NAME);
    save_suite(&dir, &suite).unwrap();
    let mut v = index(root.path());
    for c in v["cases"].as_array_mut().unwrap() {
        c.as_object_mut().unwrap().remove("start_sha256");
    }
    write_index(root.path(), &v);
    let r = read_suite(&dir, spec, &SMALL_TOWEL, &params).unwrap();
    assert!(matches!(r, SuiteOnDisk::Stale { ref why } if why.contains("checksums")), "{r:?}");
    std::fs::write(dir.join("index.json"), "{ not json").unwrap();
    let e = read_suite(&dir, spec, &SMALL_TOWEL, &params).unwrap_err();
    assert!(matches!(e, TaskError::SuiteDamaged { .. }), "{e}");
}

#[test]
fn two_processes_generating_one_suite_at_once_leave_one_intact_copy() {
    let root = tempfile::tempdir().unwrap();
    let path = root.path().to_owned();
    // Threads open the lock file separately, so they contend as two processes would.
    let runs: Vec<_> = (0..3)
        .map(|_| {
            let path = path.clone();
            std::thread::spawn(move || load(&path).unwrap())
        })
        .collect();
    let results: Vec<(Suite, CacheStatus)> = runs.into_iter().map(|h| h.join().unwrap()).collect();
    let generated = results.iter().filter(|(_, s)| matches!(s, CacheStatus::Generated(_))).count();
    assert_eq!(generated, 1, "exactly one generates, the others read its copy");
    assert!(results.iter().all(|(s, _)| *s == results[0].0));
    assert_eq!(load(&path).unwrap().1, CacheStatus::Loaded);
}
