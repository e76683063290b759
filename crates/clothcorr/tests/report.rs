//! `clothcorr report` and `eval --html` end to end, on the built binary: two tiny evaluations
//! become one page; bad input is refused with the problem and the fix named.

use std::path::Path;
use std::process::{Command, Output};

fn clothcorr(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clothcorr"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the clothcorr binary runs")
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let out = clothcorr(dir, args);
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn refused(dir: &Path, args: &[&str]) -> String {
    let out = clothcorr(dir, args);
    assert!(!out.status.success(), "{args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

const TINY: [&str; 9] = [
    "--suite",
    "fold-aligned",
    "--cases",
    "2",
    "--horizon",
    "2",
    "--data",
    "suites",
    "--no-picture",
];

#[test]
fn two_evaluations_become_one_page() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let eval = |policy: &str, extra: &[&str]| {
        let mut args = vec!["eval", "--policy", policy];
        args.extend_from_slice(&TINY);
        args.extend_from_slice(extra);
        ok(dir, &args)
    };
    eval("oracle-replay", &["--json", "oracle.json"]);
    let printed = eval("random", &["--seed", "1", "--json", "random.json", "--html", "eval.html"]);
    assert!(printed.contains("wrote eval.html (1 runs, 2 cases"), "{printed}");
    ok(dir, &["report", "oracle.json", "random.json", "--out", "report.html", "--data", "suites"]);

    let page = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert_eq!(page.matches("<tr data-i=").count(), 4, "a row per case of each run");
    assert_eq!(page.matches("<img ").count(), 16);
    assert_eq!(page.matches("<img src=\"data:image/").count(), 16, "pictures are embedded");
    assert!(page.contains("<th>oracle-replay on fold-aligned</th><th>random on fold-aligned</th>"));
    assert!(page.contains("id=\"distance-plot\"") && page.contains("id=\"ni-per-horizon\""));
    // The replayed oracle reaches its goals: 0 mm in the table.
    assert!(page.contains("<td class=\"n\" data-v=\"0\">0.00</td>"));

    // Same inputs, same bytes.
    ok(dir, &["report", "oracle.json", "random.json", "--out", "again.html", "--data", "suites"]);
    assert_eq!(page, std::fs::read_to_string(dir.join("again.html")).unwrap());
    // `eval --html` and `report` of the same JSON show the same run.
    let direct = std::fs::read_to_string(dir.join("eval.html")).unwrap();
    assert_eq!(direct.matches("<tr data-i=").count(), 2);

    // Results that the replay does not reproduce are refused.
    let text = std::fs::read_to_string(dir.join("random.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["cases"][0]["particle_distance_mm"] = serde_json::json!(1.5);
    std::fs::write(dir.join("tampered.json"), json.to_string()).unwrap();
    let err = refused(dir, &["report", "tampered.json", "--out", "t.html", "--data", "suites"]);
    assert!(err.contains("replaying its 2 recorded actions") && err.contains("rerun"), "{err}");
    assert!(!dir.join("t.html").exists(), "nothing written");

    // Results naming a suite that does not exist.
    json["suite"] = serde_json::json!("no-such-suite");
    std::fs::write(dir.join("unknown.json"), json.to_string()).unwrap();
    let err = refused(dir, &["report", "unknown.json", "--out", "u.html", "--data", "suites"]);
    assert!(err.contains("names suite `no-such-suite`, which cannot be loaded"), "{err}");
    assert!(err.contains("--data"), "{err}");
}

#[test]
fn bad_input_is_refused_with_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let err = refused(dir, &["report", "--out", "r.html"]);
    assert!(err.contains("RESULTS.json"), "no results: {err}");
    let err = refused(dir, &["report", "missing.json", "--out", "r.html"]);
    assert!(err.contains("reading missing.json") && err.contains("eval --json"), "{err}");
    std::fs::write(dir.join("camera.json"), br#"{"width": 200, "height": 200}"#).unwrap();
    let err = refused(dir, &["report", "camera.json", "--out", "r.html"]);
    assert!(err.contains("camera.json is not a results file of `clothcorr eval --json`"), "{err}");
    let err = refused(dir, &["report", "camera.json", "--out", "r.png"]);
    assert!(err.contains("ending in .html"), "{err}");
    let mut args = vec!["eval", "--policy", "random"];
    args.extend_from_slice(&TINY);
    args.extend_from_slice(&["--html", "page.txt"]);
    let err = refused(dir, &args);
    assert!(err.contains("--html page.txt") && err.contains(".html"), "{err}");
    assert!(!dir.join("suites").exists(), "refused before loading anything");
}
