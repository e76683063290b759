//! The visible-cloud pick nets' trainer learns on tiny data: pairs of a flat 8 × 8 towel whose
//! goal pulls one corner inwards, the corner picked; the nets see points and flow only (a kNN
//! graph, no mesh), and must find the corner that moves. A rerun resumes; other settings into
//! the same folder are refused.

use std::path::PathBuf;

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_tasks::CorrData;
use clothcorr_tasks::corr_data::{CorrGoals, CorrSample, CorrSpec, PairFamily};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec};
use clothcorr_train::{
    PickNet3dConfig, PickOutput, TrainConfig, VisiblePickNetConfig, load_visible_picknets,
    train_picknet_visible, visible_pick_report,
};
use nalgebra::Point3;

const ROWS: usize = 8;

/// The flat towel with the particles within 3 spacings of corner `corner` pulled 60 % of the way
/// to the centre; that corner is the pick.
fn sample(corner: usize, index: i64) -> CorrSample {
    let mesh = ClothMesh::grid(ROWS, ROWS, 0.02).unwrap();
    let flat = ClothState::flat(&mesh, 0.0).positions;
    let k = [0, ROWS - 1, ROWS * (ROWS - 1), ROWS * ROWS - 1][corner];
    let centre = flat.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f32>>() / flat.len() as f32;
    let goal: Vec<Point3<f32>> = flat
        .iter()
        .map(|p| {
            if (p - flat[k]).norm() < 3.0 * 0.02 {
                p + (Point3::from(centre) - p) * 0.6
            } else {
                *p
            }
        })
        .collect();
    let flatten = |ps: &[Point3<f32>]| ps.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
    let flow: Vec<f32> = flat
        .iter()
        .zip(&goal)
        .flat_map(|(p, g)| (g - p).iter().copied().collect::<Vec<_>>())
        .collect();
    CorrSample {
        obs: flatten(&flat),
        flow,
        particle: (0..mesh.len() as u32).collect(),
        goal: flatten(&goal),
        obs_positions: flatten(&flat),
        family: PairFamily::SingleStep,
        picks: vec![k],
        places: vec![[centre.x, centre.y, 0.0]],
        sample_index: index,
    }
}

/// Each corner twice: the split holds out the last two pairs (corners 2 and 3 again).
fn data() -> CorrData {
    let mut spec = DatasetSpec::new(DatasetKind::Corr, 8, 0);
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
        samples: (0..8).map(|i| sample(i % 4, i as i64)).collect(),
    }
}

fn net() -> VisiblePickNetConfig {
    VisiblePickNetConfig::new(
        PickNet3dConfig::picknet1()
            .with_gat_layers(2)
            .with_head_channels(8)
            .with_global_context(clothcorr_train::GlobalContext(true))
            .with_output(PickOutput::Softmax),
    )
    .with_knn(6)
}

#[test]
fn the_visible_pick_nets_learn_which_corner_moves_and_resume() {
    let data = data();
    let out = tempfile::tempdir().unwrap();
    let config = TrainConfig {
        steps: 150,
        batch: 4,
        checkpoint_every: 50,
        val_samples: 2,
        val_fraction: 0.25,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    let state =
        train_picknet_visible(&data, out.path(), &config, &net(), None, &mut |_| ()).unwrap();
    let curve: Vec<(f64, f64)> = state.curve.iter().map(|r| (r.val, r.val_mm)).collect();
    assert_eq!(curve.len(), 3);
    let (net1, net2) = load_visible_picknets(out.path()).unwrap();
    let report = visible_pick_report(&net1, &net2, &data, &[6, 7], None, 10.0).unwrap();
    // The corner itself (the next point lies 20 mm away).
    assert!(report.first_mm < 10.0, "{report:?} after {curve:?}");
    assert!(curve[2].0 < curve[0].0, "the validation loss falls: {curve:?}");
    // One arm in every pair: PickNet2 learns to say "no pick".
    assert_eq!((report.two_arm_pairs, report.arms_right), (0, 1.0), "{report:?}");

    // A rerun with more steps resumes: 20 more steps, one more row.
    let more = TrainConfig { steps: 170, ..config.clone() };
    let state = train_picknet_visible(&data, out.path(), &more, &net(), None, &mut |_| ()).unwrap();
    assert_eq!((state.step, state.curve.len()), (170, 4));
    // Other settings into the same folder are refused, as is a net of another graph.
    let other = TrainConfig { seed: 9, ..more.clone() };
    assert!(train_picknet_visible(&data, out.path(), &other, &net(), None, &mut |_| ()).is_err());
    let more = TrainConfig { steps: 180, ..more };
    let e = train_picknet_visible(&data, out.path(), &more, &net().with_knn(5), None, &mut |_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("VisiblePickNet") && e.contains("knn: 5"), "{e}");
    // Pairs without a pick (crumpled) cannot train the nets.
    let mut crumpled = data.clone();
    for s in &mut crumpled.samples {
        s.picks.clear();
        s.family = PairFamily::Crumpled;
    }
    let e = train_picknet_visible(&crumpled, out.path(), &config, &net(), None, &mut |_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("single-step"), "{e}");
}
