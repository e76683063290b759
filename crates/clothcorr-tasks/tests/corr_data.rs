//! CorrNet's correspondence pairs: labels right by construction (checked against the
//! simulator's particles), resampling, determinism, resume, the reader, and bad requests.

use clothcorr_sim::TowelParams;
use clothcorr_tasks::TaskError;
use clothcorr_tasks::corr_data::{CorrGoals, CorrSpec, PairFamily, goal_cloud, make_pair};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec, ShardSelection, generate_dataset};
use clothcorr_tasks::{CorrData, FoldData, FoldGenerator};

/// A 16 × 16 towel of 0.19 m: the camera sees about 4000 pixels of it.
const TOWEL: TowelParams = TowelParams { rows: 16, cols: 16, spacing: 0.0125, mass: 0.0054 };

fn spec(goals: CorrGoals, complete: bool, points: usize, count: usize) -> DatasetSpec {
    let mut spec = DatasetSpec::new(DatasetKind::Corr, count, 5);
    spec.towel = TOWEL;
    spec.shard_size = 2;
    spec.generator = FoldGenerator::Wide;
    spec.corr = Some(CorrSpec { goals, complete, points });
    spec
}

#[test]
fn labels_follow_the_particle_under_each_point() {
    for (goals, complete) in [
        (CorrGoals::SingleStep, false),
        (CorrGoals::SingleStep, true),
        (CorrGoals::Crumpled, false),
    ] {
        let spec = spec(goals, complete, 300, 4);
        for index in 0..2 {
            let pair = make_pair(&spec, index).unwrap();
            assert_eq!((pair.points.len(), pair.particle.len(), pair.flow.len()), (300, 300, 300));
            assert_eq!(pair, make_pair(&spec, index).unwrap(), "same spec and index, same bits");
            for ((p, &k), f) in pair.points.iter().zip(&pair.particle).zip(&pair.flow) {
                let particle = pair.obs_state.positions[k as usize];
                // A pixel's point lies on a triangle of its particle: within a spacing of it.
                let off = (p - particle).norm();
                if complete {
                    assert_eq!(off, 0.0);
                } else {
                    assert!(off <= TOWEL.spacing, "{off}");
                }
                assert_eq!(*f, pair.goal_state.positions[k as usize] - p);
            }
            let moved = pair.flow.iter().filter(|f| f.norm() > 0.01).count();
            assert!(moved > 0, "{goals:?} pair {index}: nothing moved");
            let family = if goals == CorrGoals::Crumpled {
                PairFamily::Crumpled
            } else {
                PairFamily::SingleStep
            };
            assert_eq!(pair.family, family);
        }
    }
}

#[test]
fn visible_clouds_see_only_the_top_and_mixed_draws_both_families() {
    // A single-step goal from a folded start hides the folded-under layer: some particles are
    // under no point of the visible cloud, while the complete cloud has every one.
    let visible = spec(CorrGoals::SingleStep, false, 4000, 8);
    let hidden = (0..8)
        .map(|i| {
            let pair = make_pair(&visible, i).unwrap();
            let mut seen = vec![false; TOWEL.rows * TOWEL.cols];
            pair.particle.iter().for_each(|&k| seen[k as usize] = true);
            seen.iter().filter(|s| !**s).count()
        })
        .max()
        .unwrap();
    assert!(hidden > 10, "{hidden}");
    let mixed = spec(CorrGoals::Mixed, false, 100, 12);
    let crumpled =
        (0..12).filter(|&i| make_pair(&mixed, i).unwrap().family == PairFamily::Crumpled).count();
    assert!((2..=10).contains(&crumpled), "{crumpled} of 12 crumpled");
}

#[test]
fn goal_clouds_are_resampled_deterministically() {
    let pair = make_pair(&spec(CorrGoals::SingleStep, false, 50, 1), 0).unwrap();
    let goal = &pair.goal_state.positions;
    let down = goal_cloud(goal, 100, 3).unwrap();
    assert_eq!(down.len(), 100);
    assert_eq!(down, goal_cloud(goal, 100, 3).unwrap());
    assert!(down.iter().all(|p| goal.contains(p)));
    // More points than particles: every particle, then repeats.
    let up = goal_cloud(goal, goal.len() + 7, 3).unwrap();
    assert_eq!(&up[..goal.len()], &goal[..]);
    assert!(goal_cloud(&[], 10, 0).is_err());
    assert!(goal_cloud(goal, 0, 0).is_err());
}

#[test]
fn pairs_round_trip_through_shards_and_resume() {
    let spec = spec(CorrGoals::Mixed, false, 64, 5);
    let whole = tempfile::tempdir().unwrap();
    let r = generate_dataset(whole.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_written, r.samples_made), (3, 5));
    let resumed = tempfile::tempdir().unwrap();
    generate_dataset(resumed.path(), &spec, ShardSelection::default(), Some(1), &|| {}).unwrap();
    let r =
        generate_dataset(resumed.path(), &spec, ShardSelection::default(), None, &|| {}).unwrap();
    assert_eq!((r.shards_written, r.shards_skipped), (2, 1));
    let (a, b) = (
        CorrData::load(whole.path(), None).unwrap(),
        CorrData::load(resumed.path(), None).unwrap(),
    );
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.samples.len(), 5);
    for (i, s) in a.samples.iter().enumerate() {
        let pair = make_pair(&spec, i).unwrap();
        assert_eq!(s.obs_points(), pair.points);
        assert_eq!(s.particle, pair.particle);
        assert_eq!(s.goal_points(), pair.goal_state.positions);
        assert_eq!(s.family, pair.family);
        assert_eq!(s.picks.is_empty(), pair.family == PairFamily::Crumpled);
    }
    // Each reader refuses the other's folders, naming the command that makes the right one.
    let err = FoldData::load(whole.path(), None).unwrap_err();
    assert!(err.to_string().contains("--kind fold"), "{err}");
    let fold = tempfile::tempdir().unwrap();
    let mut fold_spec = DatasetSpec::new(DatasetKind::Fold, 1, 1);
    fold_spec.towel = TOWEL;
    generate_dataset(fold.path(), &fold_spec, ShardSelection::default(), None, &|| {}).unwrap();
    let err = CorrData::load(fold.path(), None).unwrap_err();
    assert!(err.to_string().contains("--kind corr"), "{err}");
    // A shard with other shapes than the manifest's N is refused, not misread.
    let mut other = spec.clone();
    other.corr = Some(CorrSpec { points: 65, ..spec.corr.unwrap() });
    std::fs::write(whole.path().join("manifest.json"), serde_json::to_string(&other).unwrap())
        .unwrap();
    let err = CorrData::load(whole.path(), None).unwrap_err();
    assert!(err.to_string().contains("N = 65"), "{err}");
}

#[test]
fn bad_corr_requests_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let run = |spec: &DatasetSpec| {
        generate_dataset(dir.path(), spec, ShardSelection::default(), None, &|| {}).unwrap_err()
    };
    let zero = spec(CorrGoals::SingleStep, false, 0, 2);
    assert!(matches!(run(&zero), TaskError::InvalidDataset { .. }));
    let mut missing = spec(CorrGoals::SingleStep, false, 10, 2);
    missing.corr = None;
    assert!(run(&missing).to_string().contains("--goals"));
    let mut fold = spec(CorrGoals::SingleStep, false, 10, 2);
    fold.kind = DatasetKind::Fold;
    assert!(run(&fold).to_string().contains("--kind corr"));
    assert!(!dir.path().join("manifest.json").exists(), "nothing written for a bad request");
}

#[test]
fn absurd_counts_and_shard_sizes_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    for (count, shard) in [(usize::MAX, 256), (1 << 40, 256), (16, usize::MAX), (16, 1 << 20)] {
        let mut spec = DatasetSpec::new(DatasetKind::Fold, count, 0);
        spec.shard_size = shard;
        let err = generate_dataset(dir.path(), &spec, ShardSelection::default(), None, &|| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains("more than"), "{count} / {shard}: {err}");
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "nothing written");
}
