//! HAC-Cloth's inputs and action map: the `gt` input's flow by construction, the goal-points
//! layout, the action map's inverse, and bad input as clear errors.

use clothcorr_policies::hac::{ActionMap, HacInput, HacObserver};
use clothcorr_sim::{SimParams, TowelParams, scene};
use clothcorr_vision::PinholeCamera;
use nalgebra::{Point3, Vector3};

fn setup() -> (PinholeCamera, clothcorr_sim::ClothMesh, clothcorr_sim::ClothState) {
    let towel = TowelParams::default();
    let mesh = towel.mesh().unwrap();
    let flat = scene::flat(&mesh, &SimParams::default());
    (PinholeCamera::fabricflownet(), mesh, flat)
}

#[test]
fn the_gt_input_is_each_points_particle_goal_minus_the_point() {
    let (camera, mesh, flat) = setup();
    let shift = Vector3::new(0.05, -0.02, 0.0);
    let goal = scene::translate(&flat, shift);
    let obs = HacObserver::new(HacInput::Gt, 400, None)
        .unwrap()
        .observe(&camera, &mesh, &flat, &goal, 0)
        .unwrap();
    assert_eq!((obs.len(), obs.pickable, obs.channels), (400, 400, 6));
    for (p, f) in obs.positions.iter().zip(obs.features.chunks_exact(6)) {
        assert_eq!([f[0], f[1], f[2]], [p.x, p.y, p.z]);
        // A pixel's point lies within a particle spacing of its particle.
        let d = (Vector3::new(f[3], f[4], f[5]) - shift).norm();
        assert!(d < 0.0063, "flow off by {d} m");
    }
    let gp = HacObserver::new(HacInput::GoalPoints, 400, None)
        .unwrap()
        .observe(&camera, &mesh, &flat, &goal, 0)
        .unwrap();
    assert_eq!((gp.len(), gp.pickable, gp.channels), (800, 400, 4));
    assert!(gp.features.chunks_exact(4).take(400).all(|c| c[3] == 0.0));
    assert!(gp.features.chunks_exact(4).skip(400).all(|c| c[3] == 1.0));
    let none = HacObserver::new(HacInput::None, 400, None)
        .unwrap()
        .observe(&camera, &mesh, &flat, &goal, 0)
        .unwrap();
    assert_eq!((none.len(), none.channels), (400, 3));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let (camera, mesh, flat) = setup();
    // A towel out of the camera's view: no visible cloud.
    let away = scene::translate(&flat, Vector3::new(5.0, 5.0, 0.0));
    let err = HacObserver::new(HacInput::Gt, 400, None)
        .unwrap()
        .observe(&camera, &mesh, &away, &flat, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("sees no cloth"), "{err}");
    // A goal of another towel size.
    let small = TowelParams { rows: 20, cols: 20, ..TowelParams::default() };
    let small_flat = scene::flat(&small.mesh().unwrap(), &SimParams::default());
    let err = HacObserver::new(HacInput::Gt, 400, None)
        .unwrap()
        .observe(&camera, &mesh, &flat, &small_flat, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("goal state"), "{err}");
    // `estimated` without CorrNet, N = 0.
    let err = HacObserver::new(HacInput::Estimated, 400, None).err().unwrap().to_string();
    assert!(err.contains("corrnet-weights"), "{err}");
    assert!(HacObserver::new(HacInput::Gt, 0, None).is_err());
    // A non-finite motion.
    let map = ActionMap::for_towel(0.3);
    let err = map
        .pick_place(Point3::origin(), [f32::NAN, 0.0, 0.0], &SimParams::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not finite"), "{err}");
}

#[test]
fn the_action_map_inverts_inside_its_range_and_clamps_outside() {
    let map = ActionMap::for_towel(0.3);
    let params = SimParams::default();
    let pick = Point3::new(0.02, -0.03, 0.001);
    for motion in [[0.3f32, -0.2, -1.0], [-0.5, 0.1, 0.2], [0.0, 0.0, 0.0]] {
        let action = map.pick_place(pick, motion, &params).unwrap();
        let back = map.motion(pick, action.arms[0].place);
        for (a, b) in motion.iter().zip(back) {
            assert!((a - b).abs() < 1e-5, "{motion:?} came back as {back:?}");
        }
    }
    // Out of range: clamped to [−1, 1] and into the workspace.
    let far = map.pick_place(pick, [7.0, -3.0, 2.0], &params).unwrap();
    let place = far.arms[0].place;
    assert!(place.x <= params.workspace_max[0] && place.y >= params.workspace_min[1]);
    assert!((place.z - map.max_height).abs() < 1e-6);
}
