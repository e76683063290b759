//! The nearest training goal of each suite case, on a tiny generated dataset of a small towel.

use clothcorr_sim::{ClothState, SimParams, TowelParams};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec, ShardSelection, generate_dataset};
use clothcorr_tasks::{
    FoldData, JudgedOn, SuiteSpec, TaskError, generate_suite, grid_symmetries,
    nearest_training_goals, particle_distance_mm, suite_spec,
};
use nalgebra::{Point3, Vector3};

const SMALL_TOWEL: TowelParams = TowelParams { rows: 16, cols: 16, spacing: 0.00625, mass: 0.0054 };

fn state(flat: &[f32]) -> ClothState {
    let positions: Vec<Point3<f32>> =
        flat.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect();
    ClothState { velocities: vec![Vector3::zeros(); positions.len()], positions }
}

fn tiny_dataset(dir: &std::path::Path, towel: TowelParams) -> FoldData {
    let mut spec = DatasetSpec::new(DatasetKind::Fold, 5, 11);
    spec.shard_size = 2;
    spec.towel = towel;
    generate_dataset(dir, &spec, ShardSelection::default(), None, &|| {}).unwrap();
    FoldData::load(dir, None).unwrap()
}

#[test]
fn nearest_goal_is_the_minimum_and_zero_for_a_goal_in_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_dataset(dir.path(), SMALL_TOWEL);
    assert_eq!(data.samples.len(), 5);
    let params = SimParams::default();
    let spec = SuiteSpec { count: 3, ..*suite_spec("fold-aligned").unwrap() };
    let mut suite = generate_suite(&spec, &SMALL_TOWEL, &params, None).unwrap();
    // Case 1's goal is training sample 3's.
    suite.cases[1].goal = state(&data.samples[3].goal);

    let report = nearest_training_goals(&suite, &data).unwrap();
    assert_eq!((report.suite.as_str(), report.samples), ("fold-aligned", 5));
    assert_eq!(report.judged_on, JudgedOn::ParticleDistance);
    assert_eq!(report.cases.len(), 3);
    assert_eq!(report.cases[1].nearest_mm, 0.0);
    assert_eq!(report.cases[1].nearest_sample, 3);
    for (case, near) in suite.cases.iter().zip(&report.cases) {
        assert_eq!(case.id, near.id);
        let brute = data
            .samples
            .iter()
            .map(|s| particle_distance_mm(&suite.mesh, &state(&s.goal), &case.goal).unwrap())
            .fold(f32::INFINITY, f32::min);
        assert_eq!(near.nearest_mm, brute, "{}", case.id);
    }
    let mut sorted: Vec<f64> = report.cases.iter().map(|c| c.nearest_mm as f64).collect();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(report.median_nearest_mm, sorted[1]);
    assert_eq!((report.min_nearest_mm, report.max_nearest_mm), (0.0, sorted[2]));

    // Judged up to symmetry, a training goal relabelled by a mirror is as near as itself.
    let mirror = &grid_symmetries(&suite.mesh)[1];
    let goal = state(&data.samples[0].goal);
    suite.cases[0].goal = ClothState {
        positions: mirror.iter().map(|&k| goal.positions[k as usize]).collect(),
        velocities: goal.velocities.clone(),
    };
    let plain = nearest_training_goals(&suite, &data).unwrap();
    assert!(plain.cases[0].nearest_mm > 1.0, "{}", plain.cases[0].nearest_mm);
    suite.spec.judged_on = JudgedOn::Symmetric;
    let sym = nearest_training_goals(&suite, &data).unwrap();
    assert!(sym.cases[0].nearest_mm < 1e-4, "{}", sym.cases[0].nearest_mm);
    assert_eq!(sym.cases[0].nearest_sample, 0);
}

#[test]
fn training_data_of_another_towel_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = tiny_dataset(dir.path(), TowelParams { rows: 12, cols: 12, ..SMALL_TOWEL });
    let spec = SuiteSpec { count: 1, ..*suite_spec("fold-aligned").unwrap() };
    let suite = generate_suite(&spec, &SMALL_TOWEL, &SimParams::default(), None).unwrap();
    let err = nearest_training_goals(&suite, &data).unwrap_err();
    assert!(matches!(err, TaskError::Data { .. }), "{err}");
    assert!(err.to_string().contains("12 x 12"), "{err}");
}
