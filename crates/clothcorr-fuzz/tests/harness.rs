//! The fuzzer's seeds load, a short run of every reader finds nothing, and the harness does
//! catch panics, aborts and slow executions (so a clean report means something).

use std::time::Duration;

use clothcorr_fuzz::driver::{Limits, run_range_with};
use clothcorr_fuzz::targets::TARGETS;
use clothcorr_fuzz::{FindingKind, Target, run_range, run_target};

#[test]
fn every_reader_survives_a_short_run() {
    for target in TARGETS {
        let corpus = target.corpus().unwrap();
        let report = run_range(&corpus, 7, 0, 300, &|_| {}).unwrap();
        assert_eq!(report.execs, 300);
        assert!(report.findings.is_empty(), "{}: {:?}", target.name(), report.findings);
        // The files are back as they were: the seeds still load.
        corpus.read().unwrap();
        // Mutations are mostly refused, never all accepted.
        assert!(report.accepted < report.execs, "{}", target.name());
    }
}

#[test]
fn the_harness_catches_panics_and_slow_executions() {
    let corpus = Target::Camera.corpus().unwrap();
    let read = |index: u64| {
        if index == 5 {
            panic!("planted");
        }
        if index == 9 {
            std::thread::sleep(Duration::from_millis(1100));
        }
        Ok(())
    };
    let report = run_range_with(&corpus, 0, 0, 12, &read, &|_| {}).unwrap();
    let kinds: Vec<(u64, FindingKind)> =
        report.findings.iter().map(|f| (f.index, f.kind)).collect();
    assert_eq!(kinds, [(5, FindingKind::Panic), (9, FindingKind::Hang)]);
    assert!(report.findings[0].message.contains("planted"));
}

#[test]
fn a_worker_that_aborts_is_bisected_to_the_execution() {
    let limits = Limits {
        worker: (env!("CARGO_BIN_EXE_fuzz").into(), vec!["--abort-at".into(), "37".into()]),
        chunk: 50,
        jobs: 2,
        memory_mib: 2048,
        timeout: Duration::from_secs(120),
    };
    let report = run_target(Target::Camera, 100, 0, &limits, &|_| {});
    assert_eq!(report.execs, 100, "{report:?}");
    assert_eq!(report.crashes, 1, "{:?}", report.findings);
    assert_eq!(report.findings[0].index, 37);
    assert_eq!(report.panics + report.hangs, 0);
}
