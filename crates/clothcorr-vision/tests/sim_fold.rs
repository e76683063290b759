//! Observations of towels folded by the simulator (not by hand).

use clothcorr_sim::{Arm, ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams};
use clothcorr_vision::{
    PinholeCamera, VisibilityRule, VisiblePointCloud, covered_area, normalized_improvement,
    render_depth, visible_particles,
};
use nalgebra::Point3;

const R: f32 = clothcorr_sim::PARTICLE_RADIUS;

fn simulate(action: &PickPlace) -> (ClothMesh, ClothState, ClothState) {
    let towel = TowelParams::default();
    let mut sim = ClothSim::flat(&towel, SimParams::default()).unwrap();
    let flat = sim.state();
    sim.pick_place(action).unwrap();
    (sim.mesh().clone(), flat, sim.state())
}

fn visible_fraction(mesh: &ClothMesh, state: &ClothState) -> f32 {
    visible_fraction_by(mesh, state, VisibilityRule::default())
}

fn visible_fraction_by(mesh: &ClothMesh, state: &ClothState, rule: VisibilityRule) -> f32 {
    let cam = PinholeCamera::fabricflownet();
    let depth = render_depth(&cam, mesh, state).unwrap();
    let mask = visible_particles(&cam, &depth, mesh, state, rule).unwrap();
    mask.iter().filter(|&&v| v).count() as f32 / mask.len() as f32
}

#[test]
fn corner_to_corner_fold_hides_about_half() {
    let c = 23.5 * R;
    let (mesh, flat, folded) =
        simulate(&PickPlace::one_arm(Point3::new(-c, -c, 0.0), Point3::new(c, c, 0.0)));
    assert!((visible_fraction(&mesh, &flat) - 1.0).abs() < 1e-6);
    let visible = visible_fraction(&mesh, &folded);
    let a_flat = covered_area(&flat.positions, R).unwrap();
    let a_fold = covered_area(&folded.positions, R).unwrap();
    eprintln!(
        "corner fold: visible {visible:.3}, covered area {a_fold:.5} / {a_flat:.5} = {:.3}",
        a_fold / a_flat
    );
    assert!((visible - 0.5).abs() < 0.1, "visible fraction {visible}");
    // SoftGym's depth test alone sees the lower layer too: it lies closer than 1 cm below.
    let depth_only = visible_fraction_by(&mesh, &folded, VisibilityRule::Depth { tolerance: 0.01 });
    eprintln!("corner fold: visible by SoftGym's depth test alone {depth_only:.3}");
    assert!(depth_only > visible);
    // A triangle over the bounding box of the whole towel: the box is unchanged, half the cells.
    assert!((a_fold / a_flat - 0.5).abs() < 0.1, "{a_fold} / {a_flat}");
    assert_eq!(normalized_improvement(a_flat, a_fold, a_flat), 1.0);

    let cam = PinholeCamera::fabricflownet();
    let depth = render_depth(&cam, &mesh, &folded).unwrap();
    let cloud = VisiblePointCloud::from_depth(&cam, &depth, &mesh, &folded).unwrap();
    let worst = cloud
        .points
        .iter()
        .zip(&cloud.particle)
        .map(|(p, &k)| (p - folded.positions[k as usize]).norm())
        .fold(0.0, f32::max);
    // Each point is within a cell diagonal of its particle (the cloth may stretch a little).
    assert!(worst < 2.0 * R, "{worst}");
}

#[test]
fn two_arm_half_fold_halves_the_covered_area() {
    let c = 23.5 * R;
    let action = PickPlace::two_arms(
        Arm { pick: Point3::new(-c, c, 0.0), place: Point3::new(-c, -c, 0.0) },
        Arm { pick: Point3::new(c, c, 0.0), place: Point3::new(c, -c, 0.0) },
    );
    let (mesh, flat, folded) = simulate(&action);
    let visible = visible_fraction(&mesh, &folded);
    let a_flat = covered_area(&flat.positions, R).unwrap();
    let a_fold = covered_area(&folded.positions, R).unwrap();
    eprintln!(
        "half fold: visible {visible:.3}, covered area {a_fold:.5} / {a_flat:.5} = {:.3}",
        a_fold / a_flat
    );
    assert!((visible - 0.5).abs() < 0.1, "visible fraction {visible}");
    assert!((a_fold / a_flat - 0.5).abs() < 0.1, "{a_fold} / {a_flat}");
}
