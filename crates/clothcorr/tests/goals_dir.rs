//! `clothcorr suite export` + `clothcorr eval --goals DIR`: a named suite written as a goals
//! folder evaluates as the suite does, and `plan` on a case's state files gives the action
//! `eval` takes from the simulator's own observation.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn clothcorr(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_clothcorr"))
        .args(args)
        .current_dir(dir)
        .env("CLOTHCORR_MODELS", Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"))
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("the binary runs")
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let out = clothcorr(dir, args);
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: PathBuf) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The results of a case without its timings.
fn untimed(case: &Value) -> Value {
    let mut c = case.clone();
    c.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_ms"));
    c
}

#[test]
fn an_exported_suite_evaluates_as_the_suite_and_plans_as_eval_acts() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(d, &["suite", "export", "fold-canonical", "--out", "folder", "--data", "suites"]);
    assert!(d.join("folder/goals.toml").is_file());
    let common = ["--cases", "3", "--no-picture"];
    for policy in ["oracle-replay", "ffan-corrnet"] {
        let mut by_suite =
            vec!["eval", "--policy", policy, "--suite", "fold-canonical", "--data", "suites"];
        by_suite.extend(common);
        by_suite.extend(["--json", "suite.json"]);
        ok(d, &by_suite);
        let mut by_folder =
            vec!["eval", "--policy", policy, "--goals", "folder", "--json", "folder.json"];
        by_folder.extend(common);
        ok(d, &by_folder);
        let (a, b) = (json(d.join("suite.json")), json(d.join("folder.json")));
        assert_eq!(b["suite"], "goals");
        assert_eq!(b["goals_dir"], "folder");
        let cases =
            |v: &Value| v["cases"].as_array().unwrap().iter().map(untimed).collect::<Vec<_>>();
        assert_eq!(cases(&a), cases(&b), "{policy}: the folder evaluates as the suite");
    }
    // eval's first action on case 0 came from the simulator's observation of its start; plan
    // reads the same state files (and gets case 0's episode seed).
    let first = json(d.join("folder.json"))["cases"][0]["action_list"][0].clone();
    let id = json(d.join("folder.json"))["cases"][0]["id"].as_str().unwrap().to_owned();
    let (start, goal) = (format!("folder/{id}_start.npz"), format!("folder/{id}_goal.npz"));
    let seed = 0x9e37_79b9_7f4a_7c15u64.to_string();
    ok(
        d,
        &[
            "plan",
            "--obs",
            &start,
            "--goal",
            &goal,
            "--policy",
            "ffan-corrnet",
            "--seed",
            &seed,
            "--json",
            "plan.json",
        ],
    );
    assert_eq!(json(d.join("plan.json"))["arms"], first["arms"]);
}

#[test]
fn bad_goal_folders_and_flags_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("empty")).unwrap();
    let out = clothcorr(d, &["eval", "--policy", "random", "--goals", "empty"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("holds no case"), "{err}");
    let out = clothcorr(
        d,
        &["eval", "--policy", "random", "--goals", "empty", "--suite", "fold-aligned"],
    );
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr).contains("cannot be used with")
    );
    let out = clothcorr(d, &["eval", "--policy", "random"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--suite"));
}
