//! Suites are deterministic and cached faithfully; datasets resume without losing or duplicating
//! samples. Small towels and few cases keep this fast.

use clothcorr_sim::{ClothState, SimParams, TowelParams};
use clothcorr_tasks::dataset::{
    DatasetKind, DatasetSpec, ShardSelection, generate_dataset, generate_dataset_until, shard_path,
};
use clothcorr_tasks::{
    SMOOTH_START_CEILING, Suite, SuiteSpec, TaskError, covered_fraction, fingerprint,
    generate_suite, load_suite, particle_distance_mm, save_suite, suite_spec,
};
use ndarray::{Array1, Array2, Array3};
use ndarray_npy::NpzReader;

fn bits(s: &ClothState) -> Vec<u32> {
    let p =
        s.positions.iter().flat_map(|p| p.coords.iter().map(|c| c.to_bits()).collect::<Vec<_>>());
    let v = s.velocities.iter().flat_map(|v| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>());
    p.chain(v).collect()
}

fn suite_bits(s: &Suite) -> Vec<(String, Vec<u32>, Vec<u32>)> {
    s.cases.iter().map(|c| (c.id.clone(), bits(&c.start), bits(&c.goal))).collect()
}

fn small(name: &str, count: usize) -> SuiteSpec {
    SuiteSpec { count, ..*suite_spec(name).unwrap() }
}

const SMALL_TOWEL: TowelParams = TowelParams { rows: 16, cols: 16, spacing: 0.00625, mass: 0.0054 };

#[test]
fn suites_are_bitwise_identical_across_runs() {
    let params = SimParams::default();
    let towel = TowelParams::default();
    let spec = small("fold-aligned", 2);
    let a = generate_suite(&spec, &towel, &params, None).unwrap();
    let b = generate_suite(&spec, &towel, &params, None).unwrap();
    assert_eq!(suite_bits(&a), suite_bits(&b));
    for c in &a.cases {
        // Every goal is a real fold: it moved the towel.
        assert!(particle_distance_mm(&a.mesh, &c.start, &c.goal).unwrap() >= 10.0);
        assert_eq!(c.goal_actions.len(), 1);
    }
    // The rotated suites turn the same goals and keep their shape.
    let hard = generate_suite(&small("fold-hard", 2), &towel, &params, Some(&a)).unwrap();
    for (h, c) in hard.cases.iter().zip(&a.cases) {
        assert!((0.0..360.0).contains(&h.goal_rotation_deg));
        let d = clothcorr_tasks::particle_distance_aligned_mm(&a.mesh, &h.goal, &c.goal).unwrap();
        assert!(d < 1e-3, "a rotated goal aligns back onto its original: {d} mm");
    }
    // The turned validation suites turn fold-val's goals, not fold-aligned's: made without a
    // base, they make fold-val's themselves.
    let val = generate_suite(&small("fold-val", 2), &towel, &params, None).unwrap();
    let val_hard = generate_suite(&small("fold-val-hard", 2), &towel, &params, None).unwrap();
    for (h, c) in val_hard.cases.iter().zip(&val.cases) {
        let d = clothcorr_tasks::particle_distance_aligned_mm(&a.mesh, &h.goal, &c.goal).unwrap();
        assert!(d < 1e-3, "a turned validation goal aligns back onto fold-val's: {d} mm");
    }
    let d = particle_distance_mm(&a.mesh, &val.cases[0].goal, &a.cases[0].goal).unwrap();
    assert!(d > 1.0, "fold-val's goals are not fold-aligned's ({d} mm)");
    for name in ["smooth-crumpled", "smooth-flipped", "smooth-align"] {
        let spec = small(name, 1);
        let a = generate_suite(&spec, &SMALL_TOWEL, &params, None).unwrap();
        let b = generate_suite(&spec, &SMALL_TOWEL, &params, None).unwrap();
        assert_eq!(suite_bits(&a), suite_bits(&b), "{name}");
        let c = &a.cases[0];
        assert!(
            particle_distance_mm(&a.mesh, &c.start, &c.goal).unwrap() > 5.0,
            "{name}: start is not the goal"
        );
    }
}

/// The covered fractions of the first `count` starts of the suite `name` (on the real towel),
/// after checking that each lies under the suite's ceiling and is still a smoothing start, not
/// a crumple (more than a third of the towel shows).
fn starts_under_ceiling(name: &str, count: usize) -> Vec<f32> {
    let spec = small(name, count);
    assert_eq!(spec.max_start_coverage, Some(SMOOTH_START_CEILING), "{name}");
    let suite =
        generate_suite(&spec, &TowelParams::default(), &SimParams::default(), None).unwrap();
    suite
        .cases
        .iter()
        .map(|c| {
            let f = covered_fraction(&suite.mesh, &c.start).unwrap();
            assert!((0.35..=SMOOTH_START_CEILING).contains(&f), "{name} {}: covers {f}", c.id);
            f
        })
        .collect()
}

#[test]
fn smoothing_starts_leave_room_to_improve() {
    // The first cases whose first draw covers more than the ceiling: smooth-align 000 and 001
    // (0.98 and 1.07 of the flat area), smooth-flipped 004 (0.91); about 4 s in release.
    starts_under_ceiling("smooth-align", 3);
    starts_under_ceiling("smooth-flipped", 5);
    let params = SimParams::default();
    let towel = TowelParams::default();
    let align = suite_spec("smooth-align").unwrap();
    // Without the ceiling the same generator keeps a start that is nearly flat.
    let unbounded = SuiteSpec { count: 2, max_start_coverage: None, ..*align };
    let suite = generate_suite(&unbounded, &towel, &params, None).unwrap();
    let first = covered_fraction(&suite.mesh, &suite.cases[0].start).unwrap();
    assert!(first > SMOOTH_START_CEILING, "{first}");
    // The ceiling is part of the suite's fingerprint, so a cache made without it is stale; a
    // suite without one serializes as before and keeps its cache.
    assert_ne!(
        fingerprint(align, &towel, &params).unwrap(),
        fingerprint(&SuiteSpec { max_start_coverage: None, ..*align }, &towel, &params).unwrap()
    );
    let crumpled = serde_json::to_string(suite_spec("smooth-crumpled").unwrap()).unwrap();
    assert!(!crumpled.contains("max_start_coverage"), "{crumpled}");
}

/// All 20 starts of both suites, and what they would cover without the ceiling (about 25 s in
/// release on 2 busy cores):
/// `cargo test -p clothcorr-tasks --release --test suites_and_datasets -- --ignored --nocapture`.
#[test]
#[ignore]
fn every_smoothing_start_is_under_the_ceiling() {
    let summary = |f: &[f32]| {
        let (lo, hi) = f.iter().fold((f32::INFINITY, 0.0f32), |(l, h), &x| (l.min(x), h.max(x)));
        let mean = f.iter().sum::<f32>() / f.len() as f32;
        let flat = f.iter().filter(|&&x| x >= 0.97).count();
        format!("{lo:.3}..{hi:.3}, mean {mean:.3}, {flat} at 0.97 or more")
    };
    for name in ["smooth-align", "smooth-flipped"] {
        let with = starts_under_ceiling(name, 20);
        let spec = SuiteSpec { max_start_coverage: None, ..*suite_spec(name).unwrap() };
        let suite =
            generate_suite(&spec, &TowelParams::default(), &SimParams::default(), None).unwrap();
        let without: Vec<f32> =
            suite.cases.iter().map(|c| covered_fraction(&suite.mesh, &c.start).unwrap()).collect();
        let redrawn = without.iter().filter(|&&x| x > SMOOTH_START_CEILING).count();
        println!(
            "{name}: start coverage {} ({redrawn} redrawn); without the ceiling {}",
            summary(&with),
            summary(&without)
        );
    }
}

#[test]
fn named_multistep_goal_on_a_small_towel() {
    let params = SimParams::default();
    let (actions, goal) =
        clothcorr_tasks::goals::named_multistep_goal("double-triangle", &SMALL_TOWEL, &params)
            .unwrap()
            .unwrap();
    assert_eq!(actions.len(), 2);
    let mesh = SMALL_TOWEL.mesh().unwrap();
    let flat = ClothState::flat(&mesh, params.table_offset);
    let area =
        clothcorr_vision::covered_area(&goal.positions, clothcorr_sim::PARTICLE_RADIUS).unwrap();
    let flat_area =
        clothcorr_vision::covered_area(&flat.positions, clothcorr_sim::PARTICLE_RADIUS).unwrap();
    // Two diagonal folds leave about a quarter of the towel's area; SoftGym's grid marks a
    // particle radius around each particle, a wide border on a 16-particle towel.
    assert!(area < 0.6 * flat_area, "area {area} of {flat_area}");
    assert!(
        clothcorr_tasks::goals::named_multistep_goal("no-such", &SMALL_TOWEL, &params)
            .unwrap()
            .is_none()
    );
}

#[test]
fn suite_cache_round_trip_and_staleness() {
    let dir = tempfile::tempdir().unwrap();
    let params = SimParams::default();
    let spec = small("smooth-align", 2);
    let suite = generate_suite(&spec, &SMALL_TOWEL, &params, None).unwrap();
    save_suite(dir.path(), &suite).unwrap();
    let loaded = load_suite(dir.path(), &spec, &SMALL_TOWEL, &params).unwrap().unwrap();
    assert_eq!(suite_bits(&loaded), suite_bits(&suite));
    // Other simulator parameters: a stale cache, not used.
    let other = SimParams { damping: 3.0, ..params.clone() };
    assert!(load_suite(dir.path(), &spec, &SMALL_TOWEL, &other).unwrap().is_none());
    // A broken index is an error naming the file, not a panic.
    std::fs::write(dir.path().join("index.json"), "{ not json").unwrap();
    let err = load_suite(dir.path(), &spec, &SMALL_TOWEL, &params).unwrap_err();
    assert!(matches!(err, TaskError::SuiteDamaged { .. }), "{err}");
    assert!(suite_spec("fold-sideways").is_err());
}

fn read_all(dir: &std::path::Path, shards: usize) -> Vec<Vec<u8>> {
    (0..shards).map(|k| std::fs::read(shard_path(dir, k)).unwrap()).collect()
}

#[test]
fn gen_resumed_after_a_kill_gives_the_same_samples() {
    let mut spec = DatasetSpec::new(DatasetKind::Fold, 5, 42);
    spec.shard_size = 2;
    spec.towel = SMALL_TOWEL;
    spec.rotate_fraction = 0.5;
    let whole = tempfile::tempdir().unwrap();
    let r = generate_dataset(whole.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_written, r.samples_made), (3, 5));

    let resumed = tempfile::tempdir().unwrap();
    // Killed after two shards…
    let r = generate_dataset(resumed.path(), &spec, ShardSelection::default(), Some(2), &|| {})
        .unwrap();
    assert_eq!(r.shards_written, 2);
    // …and the second one lost (a kill during its write leaves no file: writes are atomic).
    std::fs::remove_file(shard_path(resumed.path(), 1)).unwrap();
    let r =
        generate_dataset(resumed.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_written, r.shards_skipped, r.samples_made), (2, 1, 3));
    assert_eq!(read_all(whole.path(), 3), read_all(resumed.path(), 3));
    // A complete folder: nothing to do.
    let r =
        generate_dataset(resumed.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_written, r.shards_skipped), (0, 3));
    // Sharded across two processes: the same files again.
    let split = tempfile::tempdir().unwrap();
    for index in 0..2 {
        generate_dataset(split.path(), &spec, ShardSelection { index, of: 2 }, None, &|| {})
            .unwrap();
    }
    assert_eq!(read_all(whole.path(), 3), read_all(split.path(), 3));
    // Other settings into the same folder are refused.
    let other = DatasetSpec { seed: 43, ..spec.clone() };
    let err = generate_dataset(whole.path(), &other, ShardSelection::default(), None, &|| {})
        .unwrap_err();
    assert!(matches!(err, TaskError::DatasetMismatch { .. }), "{err}");

    // The keys and shapes the README documents.
    let mut npz =
        NpzReader::new(std::fs::File::open(shard_path(whole.path(), 2)).unwrap()).unwrap();
    let obs: Array3<f32> = npz.by_name("obs_positions").unwrap();
    assert_eq!(obs.dim(), (1, 256, 3));
    let vis: Array2<bool> = npz.by_name("obs_visible").unwrap();
    assert_eq!(vis.dim(), (1, 256));
    assert!(vis.iter().any(|&v| v));
    let pick: Array2<i32> = npz.by_name("pick_index").unwrap();
    let arms: Array1<i32> = npz.by_name("arms").unwrap();
    assert!((1..=2).contains(&arms[0]));
    assert!(pick[[0, 0]] >= 0 && (arms[0] == 2) == (pick[[0, 1]] >= 0));
    let index: Array1<i64> = npz.by_name("sample_index").unwrap();
    assert_eq!(index.to_vec(), vec![4]);
    let edges: Array2<i32> = npz.by_name("edges").unwrap();
    assert_eq!(edges.dim(), (SMALL_TOWEL.mesh().unwrap().edges.len(), 2));
    // The recorded pick is where the picked particle was.
    let pos: Array3<f32> = npz.by_name("pick_positions").unwrap();
    let k = pick[[0, 0]] as usize;
    // (The pick height is clamped to the table, z >= 0.)
    assert_eq!(pos[[0, 0, 0]], obs[[0, k, 0]]);
    assert_eq!(pos[[0, 0, 1]], obs[[0, k, 1]]);
    assert_eq!(pos[[0, 0, 2]], obs[[0, k, 2]].max(0.0));
}

/// Defect 7 of the reliability issue: a resume trusted any shard whose `sample_index` read
/// back, so one with corrupt bytes elsewhere counted as complete (and training failed on its
/// checksum later), and the temporary files of killed writes were never removed.
#[test]
fn a_resume_regenerates_corrupt_shards_and_removes_stale_temporary_files() {
    let mut spec = DatasetSpec::new(DatasetKind::Fold, 4, 7);
    spec.shard_size = 1;
    spec.towel = SMALL_TOWEL;
    let whole = tempfile::tempdir().unwrap();
    generate_dataset(whole.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    let want = read_all(whole.path(), 4);

    let dir = tempfile::tempdir().unwrap();
    generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    // Shard 1: one byte of obs_positions (the first entry, after its header) flipped; its
    // sample_index still reads back as the shard's.
    let mut bytes = want[1].clone();
    bytes[200] ^= 0x10;
    std::fs::write(shard_path(dir.path(), 1), &bytes).unwrap();
    assert!(clothcorr_tasks::dataset::read_shard_indices(&shard_path(dir.path(), 1)).is_some());
    // Shard 2: cut short. Shard 3: another shard's file.
    std::fs::write(shard_path(dir.path(), 2), &want[2][..want[2].len() / 2]).unwrap();
    std::fs::write(shard_path(dir.path(), 3), &want[0]).unwrap();
    // A killed write's temporary file (its writer, an exited process, is gone) and files of
    // the user's that look alike.
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let stale = dir.path().join(format!(".clothcorr-{dead}-Ab12Cd.tmp"));
    std::fs::write(&stale, b"half a shard").unwrap();
    let mine = [dir.path().join("notes.tmp"), dir.path().join(".clothcorr-notes.tmp")];
    for p in &mine {
        std::fs::write(p, b"keep").unwrap();
    }
    let r = generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_skipped, r.shards_regenerated, r.shards_written), (1, 3, 3));
    assert_eq!(r.temps_removed, 1);
    assert_eq!(read_all(dir.path(), 4), want);
    assert!(!stale.exists());
    assert!(mine.iter().all(|p| p.exists()));
    // Now complete: nothing is regenerated.
    let r = generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_skipped, r.shards_regenerated, r.temps_removed), (4, 0, 0));
}

#[test]
fn a_stop_request_abandons_the_shard_being_made_and_a_rerun_resumes() {
    let mut spec = DatasetSpec::new(DatasetKind::Smooth, 6, 3);
    spec.shard_size = 2;
    spec.towel = SMALL_TOWEL;
    let whole = tempfile::tempdir().unwrap();
    generate_dataset(whole.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let cancel = clothcorr_io::Cancel::new();
    let made = std::sync::atomic::AtomicUsize::new(0);
    // The request comes during the third sample (shard 1's first).
    let on_sample = || {
        if made.fetch_add(1, std::sync::atomic::Ordering::SeqCst) == 2 {
            cancel.cancel();
        }
    };
    let err = generate_dataset_until(
        dir.path(),
        &spec,
        ShardSelection::default(),
        None,
        &on_sample,
        &cancel,
    )
    .unwrap_err();
    assert!(matches!(err, TaskError::Cancelled(_)), "{err}");
    assert!(err.to_string().contains("rerun the same command"), "{err}");
    // Shard 0 is whole, shard 1 was abandoned: no file of it, no temporary file.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    let mut names = names;
    names.sort();
    assert_eq!(names, ["manifest.json", "shard_00000.npz"]);
    let r = generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_skipped, r.shards_written), (1, 2));
    assert_eq!(read_all(dir.path(), 3), read_all(whole.path(), 3));
}

#[test]
fn bad_dataset_requests_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let spec = DatasetSpec::new(DatasetKind::Smooth, 0, 1);
    assert!(matches!(
        generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}),
        Err(TaskError::InvalidDataset { .. })
    ));
    let spec = DatasetSpec::new(DatasetKind::Smooth, 3, 1);
    assert!(
        generate_dataset(dir.path(), &spec, ShardSelection { index: 2, of: 2 }, None, &|| {})
            .is_err()
    );
}

#[test]
fn gen_and_suites_give_the_same_bits_on_one_and_two_threads() {
    // Samples and cases are made in parallel (rayon), each with its own seeded simulation, so
    // the pool's size must not change a byte of the shards or a bit of the cases.
    let mut spec = DatasetSpec::new(DatasetKind::Fold, 4, 7);
    spec.shard_size = 2;
    spec.towel = SMALL_TOWEL;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let dir = tempfile::tempdir().unwrap();
            generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
            let suite = generate_suite(
                &small("fold-aligned", 3),
                &SMALL_TOWEL,
                &SimParams::default(),
                None,
            )
            .unwrap();
            (read_all(dir.path(), 2), suite_bits(&suite))
        })
    };
    let one = run(1);
    assert_eq!(one, run(2));
}
