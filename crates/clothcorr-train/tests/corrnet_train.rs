//! CorrNet's trainer learns on tiny data: a rigid motion and a small fold of a flat towel, each
//! from two clouds only (no mesh, no particle ids), and its measurement is the thesis' MSE.

use std::path::PathBuf;

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_tasks::CorrData;
use clothcorr_tasks::corr_data::{CorrGoals, CorrSample, CorrSpec, PairFamily};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec};
use clothcorr_train::{
    CorrNetConfig, DgcnnConfig, TrainConfig, corr_error, load_corrnet, train_corrnet,
};
use nalgebra::{Point3, Vector3};

const ROWS: usize = 8;

/// A sample whose observation is the flat 8 × 8 towel (every particle) and whose goal moves
/// particle k to `goal_of(p_k)`.
fn sample(goal_of: impl Fn(Point3<f32>) -> Point3<f32>) -> CorrSample {
    let mesh = ClothMesh::grid(ROWS, ROWS, 0.02).unwrap();
    let flat = ClothState::flat(&mesh, 0.0);
    let goal: Vec<Point3<f32>> = flat.positions.iter().map(|&p| goal_of(p)).collect();
    let flatten = |ps: &[Point3<f32>]| ps.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
    let flow: Vec<f32> = flat
        .positions
        .iter()
        .zip(&goal)
        .flat_map(|(p, g)| {
            let f = g - p;
            [f.x, f.y, f.z]
        })
        .collect();
    CorrSample {
        obs: flatten(&flat.positions),
        flow,
        particle: (0..mesh.len() as u32).collect(),
        goal: flatten(&goal),
        obs_positions: flatten(&flat.positions),
        family: PairFamily::SingleStep,
        picks: vec![],
        places: vec![],
        sample_index: 0,
    }
}

/// The same sample twice: the split trains on the first and validates on the second.
fn data(sample: CorrSample) -> CorrData {
    let mut spec = DatasetSpec::new(DatasetKind::Corr, 2, 0);
    spec.towel.rows = ROWS;
    spec.towel.cols = ROWS;
    spec.towel.spacing = 0.02;
    let corr = CorrSpec { goals: CorrGoals::SingleStep, complete: true, points: ROWS * ROWS };
    spec.corr = Some(corr);
    CorrData {
        dir: PathBuf::from("/tiny"),
        mesh: spec.towel.mesh().unwrap(),
        spec,
        corr,
        samples: vec![sample.clone(), sample],
    }
}

fn tiny_net() -> CorrNetConfig {
    CorrNetConfig::new()
        .with_encoder(DgcnnConfig::new().with_channels(vec![16, 16, 32]).with_emb_dims(32))
        .with_residual_hidden(vec![32, 16, 16])
        .with_knn(8)
        .with_points(ROWS * ROWS)
        .with_goal_points(ROWS * ROWS)
}

/// Trains `steps` on `data`; returns (the zero-flow MSE, the first and the last validation MSE).
fn learn(data: &CorrData, steps: usize) -> (f64, f64, f64) {
    let out = tempfile::tempdir().unwrap();
    let config = TrainConfig {
        steps,
        checkpoint_every: steps / 10,
        val_samples: 1,
        val_fraction: 0.5,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    let state =
        train_corrnet(data, out.path(), "corrnet", &config, &tiny_net(), &mut |_| {}).unwrap();
    let (model, saved) = load_corrnet(&out.path().join("corrnet.safetensors")).unwrap();
    assert_eq!(saved, tiny_net());
    let report = corr_error(&model, &saved, data, &[1]).unwrap();
    // To the last digits a JSON file keeps: the curve stores the nearest value serde_json
    // reads back to the same bits (a resume rewrites the rows).
    let val = state.curve.last().unwrap().val;
    assert!(
        (report.mse - val).abs() <= 1e-12 * report.mse.abs(),
        "the curve's val column is the MSE: {} vs {val}",
        report.mse
    );
    (report.zero_flow_mse, state.curve[0].val, report.mse)
}

#[test]
fn corrnet_learns_a_rigid_motion() {
    let data = data(sample(|p| p + Vector3::new(0.05, -0.03, 0.0)));
    let (zero, first, last) = learn(&data, 200);
    assert!(
        last < zero / 20.0 && last < first / 5.0,
        "zero {zero:.3e} first {first:.3e} last {last:.3e}"
    );
}

#[test]
fn corrnet_learns_a_small_fold() {
    // The corner triangle x + y > 0.06 (about a sixth of the towel) folded over the line
    // x + y = 0.06 and lifted by a layer's thickness.
    let fold = |p: Point3<f32>| {
        let s = (p.x + p.y - 0.06) / std::f32::consts::SQRT_2;
        if s > 0.0 {
            let d = 2.0 * s / std::f32::consts::SQRT_2;
            Point3::new(p.x - d, p.y - d, p.z + 0.005)
        } else {
            p
        }
    };
    let data = data(sample(fold));
    let (zero, first, last) = learn(&data, 300);
    assert!(
        last < zero / 5.0 && last < first / 3.0,
        "zero {zero:.3e} first {first:.3e} last {last:.3e}"
    );
}

#[test]
fn mismatched_points_are_a_clear_error() {
    let data = data(sample(|p| p));
    let out = tempfile::tempdir().unwrap();
    let config = TrainConfig { steps: 1, ..TrainConfig::default() };
    let err = train_corrnet(
        &data,
        out.path(),
        "corrnet",
        &config,
        &tiny_net().with_points(32),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("--points 64"), "{err}");
}
