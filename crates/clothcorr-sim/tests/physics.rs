//! Physics of the towel, judged on measured numbers over several perturbed runs (the outcome of
//! a fold is chaotic: a millimetre moves the corner by centimetres).

mod common;

use clothcorr_sim::{Arm, ClothSim, PickPlace, SimParams, TowelParams, scene};
use common::*;
use nalgebra::Point3;

const SPACING: f32 = 0.00625;

fn flat_sim() -> ClothSim {
    ClothSim::flat(&TowelParams::default(), SimParams::default()).unwrap()
}

/// Fraction of the particles that started on the side `side(p) < 0` and now lie on the other.
fn fraction_moved_across(
    before: &[Point3<f32>],
    after: &[Point3<f32>],
    side: impl Fn(&Point3<f32>) -> f32,
) -> f32 {
    let moved = before.iter().zip(after).filter(|(b, a)| side(b) < 0.0 && side(a) > 0.0).count();
    moved as f32 / before.len() as f32
}

#[test]
fn corner_to_opposite_corner_fold() {
    for (k, &(dx, dy)) in [(0.0f32, 0.0f32), (0.002, -0.001), (-0.003, 0.002)].iter().enumerate() {
        let mut sim = flat_sim();
        let before = sim.state();
        let flat_area = sim.mesh().area(&before.positions);
        let place = Point3::new(0.147 + dx, 0.147 + dy, 0.0);
        let report =
            sim.pick_place(&PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), place)).unwrap();
        assert_eq!(report.grasped, vec![1], "run {k}: the corner particle is grasped");
        // Lowered onto the bottom layer (its top at 7.5 mm) plus the clearance, not released
        // from the carry height: the cloth hanging under the grasp is not the surface.
        let release_z = report.release_z[0];
        assert!((0.007..0.015).contains(&release_z), "run {k}: released at {release_z} m");
        let after = sim.state();
        let corner = after.positions[0];
        let xy_err = ((corner.x - place.x).powi(2) + (corner.y - place.y).powi(2)).sqrt();
        let area = sim.mesh().area(&after.positions) / flat_area;
        let gap = min_non_edge_distance(sim.mesh(), &after.positions);
        let across = fraction_moved_across(&before.positions, &after.positions, |p| p.x + p.y);
        eprintln!(
            "run {k}: corner xy error {:.1} mm, area {area:.4}, min gap {:.2} mm, across {across:.3}, {report:?}",
            xy_err * 1e3,
            gap * 1e3
        );
        // The target: within 1 cm (measured 4.7–5.7 mm).
        assert!(xy_err < 0.01, "run {k}: corner {:.1} mm from the place point", xy_err * 1e3);
        assert!((area - 1.0).abs() < 0.03, "run {k}: area ratio {area}");
        assert!(min_z(&after) >= 0.0, "run {k}: a particle is below the table");
        assert!(gap > 0.5 * SPACING, "run {k}: non-neighbours {:.2} mm apart", gap * 1e3);
        assert!((0.35..0.55).contains(&across), "run {k}: {across} of the towel moved across");
    }
}

#[test]
fn two_arm_half_fold() {
    for (k, &d) in [0.0f32, 0.002, -0.002].iter().enumerate() {
        let mut sim = flat_sim();
        let before = sim.state();
        let flat_area = sim.mesh().area(&before.positions);
        let arms = [
            Arm {
                pick: Point3::new(-0.147, -0.147, 0.0),
                place: Point3::new(-0.147 + d, 0.147, 0.0),
            },
            Arm {
                pick: Point3::new(0.147, -0.147, 0.0),
                place: Point3::new(0.147, 0.147 - d, 0.0),
            },
        ];
        let report = sim.pick_place(&PickPlace::two_arms(arms[0], arms[1])).unwrap();
        assert_eq!(report.grasped, vec![1, 1]);
        let after = sim.state();
        let n = sim.mesh().cols - 1;
        let errs: Vec<f32> = arms
            .iter()
            .zip([0, n])
            .map(|(arm, idx)| {
                let c = after.positions[idx];
                ((c.x - arm.place.x).powi(2) + (c.y - arm.place.y).powi(2)).sqrt()
            })
            .collect();
        let area = sim.mesh().area(&after.positions) / flat_area;
        let gap = min_non_edge_distance(sim.mesh(), &after.positions);
        let across = fraction_moved_across(&before.positions, &after.positions, |p| p.y);
        eprintln!(
            "run {k}: corner xy errors {:.1} and {:.1} mm, area {area:.4}, gap {:.2} mm, across {across:.3}, {report:?}",
            errs[0] * 1e3,
            errs[1] * 1e3,
            gap * 1e3
        );
        for (e, idx) in errs.iter().zip([0, n]) {
            // The target: within 1 cm (measured 2.3–5.9 mm).
            assert!(*e < 0.01, "run {k}: corner {idx} {:.1} mm from its place point", e * 1e3);
        }
        assert!((area - 1.0).abs() < 0.03, "run {k}: area ratio {area}");
        assert!(min_z(&after) >= 0.0);
        assert!(gap > 0.5 * SPACING, "run {k}: non-neighbours {:.2} mm apart", gap * 1e3);
        assert!((0.35..0.55).contains(&across), "run {k}: {across} of the towel moved across");
    }
}

#[test]
fn towel_hung_from_two_corners_stretches_little() {
    hang_from_two_corners(flat_sim());
}

#[test]
fn more_stretch_sweeps_stretch_a_hanging_towel_less() {
    // In free air nothing competes with the stretch constraints, so sweeping them more often
    // per substep converges them further (on the table contacts and friction do compete:
    // docs/reliability.md).
    let (mean1, max1) = hang_from_two_corners(flat_sim());
    let params = SimParams { stretch_iterations: 4, ..SimParams::default() };
    let sim = ClothSim::flat(&TowelParams::default(), params).unwrap();
    let (mean4, max4) = hang_from_two_corners(sim);
    eprintln!("1 sweep: mean {mean1:.5} max {max1:.4}; 4 sweeps: mean {mean4:.5} max {max4:.4}");
    assert!(mean4 < 0.8 * mean1 && max4 < max1, "{mean4} vs {mean1}, {max4} vs {max1}");
}

/// Lifts two corners of `sim`'s towel to 0.4 m, lets it hang 2 s, checks it hangs as a towel
/// does, and returns the mean and largest relative stretch of its stretch edges.
fn hang_from_two_corners(mut sim: ClothSim) -> (f32, f32) {
    let n = sim.mesh().cols - 1;
    let start = sim.state();
    for (k, idx) in [0usize, n].into_iter().enumerate() {
        let p = start.positions[idx];
        sim.set_picker_position(k, p).unwrap();
        sim.grasp_particles(k, &[idx]).unwrap();
    }
    // Lift both corners to 0.4 m at the picker speed, then let the towel hang for 2 s.
    for _ in 0..80 {
        for k in 0..2 {
            let p = sim.picker_position(k).unwrap();
            sim.move_picker(k, Point3::new(p.x, p.y, (p.z + 0.005).min(0.4))).unwrap();
        }
        sim.step();
    }
    for _ in 0..200 {
        sim.step();
    }
    let s = sim.state();
    let (mean, max) = stretch(sim.mesh(), &s.positions);
    let height = 0.4 - min_z(&s);
    let rest = (sim.mesh().rows - 1) as f32 * SPACING;
    eprintln!("mean stretch {mean:.5}, max {max:.4}, hanging height {height:.4} of {rest:.4}");
    assert!(mean < 0.02, "mean edge stretch {mean}");
    // The most stretched edge, next to a grasped corner: 2.0 %. A pile the self-collision
    // cannot resolve holds an edge far longer (34 % was seen at one damping value).
    assert!(max < 0.03, "max edge stretch {max}");
    assert!(height < 1.02 * rest, "hangs {height} m for a {rest} m towel");
    assert!(height > 0.9 * rest, "the towel hangs down ({height} m)");
    (mean, max)
}

#[test]
fn flat_towel_left_alone_stays_flat_and_still() {
    let mut sim = flat_sim();
    let start = sim.state();
    for _ in 0..100 {
        sim.step();
    }
    let s = sim.state();
    let drift = start
        .positions
        .iter()
        .zip(&s.positions)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0f32, f32::max);
    assert!(drift < 1e-5, "moved {drift} m");
    assert!(max_speed(&s) < 1e-3, "speed {}", max_speed(&s));
}

#[test]
fn crumpled_towel_is_compact_and_not_interpenetrating() {
    let towel = TowelParams::default();
    let params = SimParams::default();
    let mesh = towel.mesh().unwrap();
    let flat = footprint(&scene::flat(&mesh, &params), 0.01);
    for seed in [1u64, 2] {
        let c = scene::crumple(&towel, &params, seed).unwrap();
        let area = footprint(&c, 0.01);
        let gap = min_non_edge_distance(&mesh, &c.positions);
        eprintln!("seed {seed}: footprint {area:.4} of {flat:.4}, min gap {:.2} mm", gap * 1e3);
        assert!(area < 0.6 * flat, "seed {seed}: footprint {area} vs flat {flat}");
        assert!(min_z(&c) >= 0.0);
        assert!(gap > 0.5 * SPACING, "seed {seed}: non-neighbours {:.2} mm apart", gap * 1e3);
        let centre = scene::xy_centroid(&c);
        assert!(centre.coords.norm() < 1e-4, "re-centred");
    }
}

#[test]
fn same_inputs_same_bits() {
    let run = || {
        let mut sim = flat_sim();
        sim.pick_place(&PickPlace::one_arm(
            Point3::new(-0.1, -0.147, 0.0),
            Point3::new(0.05, 0.1, 0.0),
        ))
        .unwrap();
        sim.state()
    };
    let (a, b) = (run(), run());
    let bits = |s: &clothcorr_sim::ClothState| -> Vec<u32> {
        s.positions.iter().flat_map(|p| p.coords.iter().map(|v| v.to_bits())).collect()
    };
    assert_eq!(bits(&a), bits(&b));
    let c1 = scene::crumple(
        &TowelParams { rows: 12, cols: 12, ..TowelParams::default() },
        &SimParams::default(),
        7,
    )
    .unwrap();
    let c2 = scene::crumple(
        &TowelParams { rows: 12, cols: 12, ..TowelParams::default() },
        &SimParams::default(),
        7,
    )
    .unwrap();
    assert_eq!(bits(&c1), bits(&c2));
}

#[test]
fn bad_actions_are_errors_not_panics() {
    let mut sim = flat_sim();
    let before = sim.state();
    let p = Point3::new(0.0, 0.0, 0.0);
    for action in [
        PickPlace { arms: vec![] },
        PickPlace { arms: vec![Arm { pick: p, place: p }; 3] },
        PickPlace::one_arm(Point3::new(f32::NAN, 0.0, 0.0), p),
        PickPlace::one_arm(p, Point3::new(2.0, 0.0, 0.0)),
        PickPlace::one_arm(p, Point3::new(0.0, 0.0, -1.0)),
    ] {
        let err = sim.pick_place(&action).unwrap_err();
        assert!(!err.to_string().is_empty());
    }
    assert_eq!(sim.state(), before, "a rejected action leaves the state alone");
    let mut bad = before.clone();
    bad.positions[3].x = f32::INFINITY;
    assert!(sim.set_state(&bad).is_err());
    assert!(
        ClothSim::flat(&TowelParams { rows: 2, ..TowelParams::default() }, SimParams::default())
            .is_err()
    );
    assert!(
        ClothSim::flat(&TowelParams::default(), SimParams { substeps: 0, ..SimParams::default() })
            .is_err()
    );
}

#[test]
fn states_no_cloth_can_be_in_are_refused() {
    let mut sim = flat_sim();
    let flat = sim.state();
    let refused = |sim: &mut ClothSim, state: &clothcorr_sim::ClothState, what: &str| {
        let e = sim.set_state(state).unwrap_err().to_string();
        assert!(e.contains("cannot be simulated") && e.contains(what), "{e}");
    };
    // Absurd but finite positions.
    let mut far = flat.clone();
    far.positions[10].x = 1e30;
    refused(&mut sim, &far, "outside the workspace");
    // Every particle at one point.
    let mut collapsed = flat.clone();
    collapsed.positions.iter_mut().for_each(|p| *p = Point3::new(0.0, 0.0, 0.01));
    refused(&mut sim, &collapsed, "collapsed");
    // One particle pulled 20 rest lengths off its neighbours.
    let mut torn = flat.clone();
    torn.positions[0].z += 20.0 * SPACING;
    refused(&mut sim, &torn, "torn");
    // A state the simulator made is accepted, and a refused one left the state alone.
    assert_eq!(sim.state(), flat);
    let towel = TowelParams::default();
    sim.pick_place(&scene::random_corner_fold(&towel.mesh().unwrap(), &flat, 3)).unwrap();
    let folded = sim.state();
    assert!(sim.set_state(&folded).is_ok());
}
