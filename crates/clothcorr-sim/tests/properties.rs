//! Property tests: random pick-and-places inside the workspace on a small towel.

mod common;

use clothcorr_sim::{Arm, ClothSim, PickPlace, SimParams, TowelParams};
use nalgebra::Point3;
use proptest::prelude::*;

fn towel() -> TowelParams {
    TowelParams { rows: 16, cols: 16, ..TowelParams::default() }
}

fn point() -> impl Strategy<Value = Point3<f32>> {
    (-0.12f32..0.12, -0.12f32..0.12, 0.0f32..0.02).prop_map(|(x, y, z)| Point3::new(x, y, z))
}

fn run(arms: &[(Point3<f32>, Point3<f32>)]) -> clothcorr_sim::ClothState {
    let mut sim = ClothSim::flat(&towel(), SimParams::default()).unwrap();
    for &(pick, place) in arms {
        sim.pick_place(&PickPlace::one_arm(pick, place)).unwrap();
    }
    sim.state()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn random_pick_places_stay_finite_above_the_table_and_repeat(
        a in point(), b in point(), c in point(), d in point()
    ) {
        let actions = [(a, b), (c, d)];
        let s1 = run(&actions);
        prop_assert!(s1.positions.iter().all(|p| p.coords.iter().all(|v| v.is_finite())));
        prop_assert!(s1.velocities.iter().all(|v| v.iter().all(|c| c.is_finite())));
        prop_assert!(common::min_z(&s1) >= 0.0);
        let s2 = run(&actions);
        prop_assert_eq!(s1, s2);
    }

    #[test]
    fn two_arm_actions_stay_finite(a in point(), b in point(), c in point(), d in point()) {
        let mut sim = ClothSim::flat(&towel(), SimParams::default()).unwrap();
        let r = sim.pick_place(&PickPlace::two_arms(Arm { pick: a, place: b }, Arm { pick: c, place: d }));
        prop_assert!(r.is_ok());
        let s = sim.state();
        prop_assert!(s.positions.iter().all(|p| p.coords.iter().all(|v| v.is_finite())));
        prop_assert!(common::min_z(&s) >= 0.0);
    }
}
