//! RANSAC recovers rotations within 1° when at least half of the flow is right (issue 6).
//!
//! The cloud is the 48 × 48 towel (spacing 6.25 mm) with a gentle wave in z; the right flow is
//! `T p − p` for a rigid `T` (large rotations about z and 3D ones); the wrong flow is either
//! random or a second rigid motion (a fold of part of the towel).

use clothcorr_geom::{RansacConfig, ransac_rigid_from_flow};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng, seq::SliceRandom};
use rand_chacha::ChaCha8Rng;

const ROWS: usize = 48;
const SPACING: f32 = 0.00625;

fn towel() -> Vec<Point3<f32>> {
    (0..ROWS * ROWS)
        .map(|k| {
            let (i, j) = ((k / ROWS) as f32, (k % ROWS) as f32);
            let (x, y) = ((i - 23.5) * SPACING, (j - 23.5) * SPACING);
            Point3::new(x, y, 0.01 * (x * 20.0).sin() * (y * 15.0).cos())
        })
        .collect()
}

fn rotations() -> Vec<(&'static str, Isometry3<f32>)> {
    let deg = std::f32::consts::PI / 180.0;
    let t = Vector3::new(0.05, -0.12, 0.0);
    let about = |axis: Vector3<f32>, a: f32| Isometry3::new(t, axis.normalize() * a * deg);
    vec![
        ("z 5°", about(Vector3::z(), 5.0)),
        ("z 45°", about(Vector3::z(), 45.0)),
        ("z 90°", about(Vector3::z(), 90.0)),
        ("z 179°", about(Vector3::z(), 179.0)),
        ("z -120°", about(Vector3::z(), -120.0)),
        ("(1,1,1) 40°", about(Vector3::new(1.0, 1.0, 1.0), 40.0)),
        ("x 120°", about(Vector3::x(), 120.0)),
        ("(0.3,-0.5,0.8) 170°", about(Vector3::new(0.3, -0.5, 0.8), 170.0)),
    ]
}

/// Angle of the rotation between the found and true transform, in degrees.
fn angle_error_deg(found: &Isometry3<f32>, truth: &Isometry3<f32>) -> f32 {
    found.rotation.angle_to(&truth.rotation).to_degrees()
}

#[test]
fn half_random_outliers() {
    let pts = towel();
    let cfg = RansacConfig { iterations: 100, inlier_threshold: 0.005, seed: 3 };
    for (case, (name, truth)) in rotations().into_iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(case as u64);
        let mut order: Vec<usize> = (0..pts.len()).collect();
        order.shuffle(&mut rng);
        let wrong = &order[..pts.len() / 2];
        let mut flow: Vec<Vector3<f32>> = pts.iter().map(|p| truth * p - p).collect();
        for &i in wrong {
            flow[i] = Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.05..0.05),
            );
        }
        let a = ransac_rigid_from_flow(&pts, &flow, &cfg).unwrap();
        let err = angle_error_deg(&a.transform, &truth);
        assert!(err < 1.0, "{name}: rotation error {err}°");
        assert!(err < 0.01, "{name}: noise-free inliers should give ~exact: {err}°");
        // Every right point is an inlier; random flow almost never is.
        let right = pts.len() - wrong.len();
        assert!(
            a.inlier_count >= right && a.inlier_count < right + 20,
            "{name}: {}",
            a.inlier_count
        );
        assert!(order[pts.len() / 2..].iter().all(|&i| a.inliers[i]));
    }
}

#[test]
fn half_noisy_flow_and_half_random() {
    let pts = towel();
    let cfg = RansacConfig { iterations: 100, inlier_threshold: 0.01, seed: 11 };
    for (case, (name, truth)) in rotations().into_iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + case as u64);
        let mut flow = Vec::with_capacity(pts.len());
        for p in &pts {
            let f = if rng.random_bool(0.5) {
                // Right up to ±3 mm per axis: what a decent flow net gets.
                truth * p - p
                    + Vector3::new(
                        rng.random_range(-0.003..0.003),
                        rng.random_range(-0.003..0.003),
                        rng.random_range(-0.003..0.003),
                    )
            } else {
                Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), 0.0)
            };
            flow.push(f);
        }
        let a = ransac_rigid_from_flow(&pts, &flow, &cfg).unwrap();
        let err = angle_error_deg(&a.transform, &truth);
        assert!(err < 1.0, "{name}: rotation error {err}°");
        // The least-squares refit on ~1150 noisy inliers does far better than one 3-point
        // sample (which was off by 1.1° here before the refit always replaced it).
        assert!(err < 0.2, "{name}: refit should average the noise: {err}°");
    }
}

#[test]
fn fold_outliers_are_a_second_rigid_motion() {
    // 40 % of the towel (the rows i >= 29) is folded over onto the rest before the goal is
    // rotated: those particles move by a different rigid motion, a much harder kind of outlier
    // than random flow.
    let pts = towel();
    let fold_line_x = (29.0 - 0.5 - 23.5) * SPACING;
    let cfg = RansacConfig { iterations: 100, inlier_threshold: 0.005, seed: 5 };
    for (name, truth) in rotations() {
        let flow: Vec<Vector3<f32>> = pts
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let folded = if k / ROWS >= 29 {
                    Point3::new(2.0 * fold_line_x - p.x, p.y, 0.01 - p.z)
                } else {
                    *p
                };
                truth * folded - p
            })
            .collect();
        let a = ransac_rigid_from_flow(&pts, &flow, &cfg).unwrap();
        let err = angle_error_deg(&a.transform, &truth);
        assert!(err < 1.0, "{name}: rotation error {err}°");
        assert!(
            a.inliers[0] && !a.inliers[ROWS * ROWS - 1],
            "{name}: the unfolded part is the consensus"
        );
    }
}

#[test]
fn same_seed_same_bits_other_seed_still_right() {
    let pts = towel();
    let (_, truth) = rotations()[4];
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let flow: Vec<Vector3<f32>> = pts
        .iter()
        .map(|p| {
            if rng.random_bool(0.4) {
                Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), 0.0)
            } else {
                truth * p - p
            }
        })
        .collect();
    let cfg = RansacConfig::default();
    let a = ransac_rigid_from_flow(&pts, &flow, &cfg).unwrap();
    let b = ransac_rigid_from_flow(&pts, &flow, &cfg).unwrap();
    assert_eq!(a, b);
    for seed in 1..5 {
        let c = ransac_rigid_from_flow(&pts, &flow, &RansacConfig { seed, ..cfg }).unwrap();
        assert!(angle_error_deg(&c.transform, &truth) < 0.01);
    }
}

#[test]
fn planar_ransac_turns_rotated_half_folds_without_flips() {
    // A half fold (rows i >= 24, exactly 50 %): the 3D model may explain either half (the flip is
    // rigid too), the planar model only the unfolded half, whatever the turn on the table.
    let pts: Vec<Point3<f32>> = towel().into_iter().map(|p| Point3::new(p.x, p.y, 0.0)).collect();
    let fold_line_x = 0.0;
    let cfg = RansacConfig { iterations: 100, inlier_threshold: 0.005, seed: 2 };
    let deg = std::f32::consts::PI / 180.0;
    for angle in [3.0f32, 40.0, 90.0, 180.0, 255.0, -30.0] {
        let goal_from_obs =
            Isometry3::new(Vector3::new(-0.04, 0.07, 0.0), Vector3::z() * angle * deg);
        let flow: Vec<Vector3<f32>> = pts
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let folded = if k / ROWS >= 24 {
                    Point3::new(2.0 * fold_line_x - p.x, p.y, 0.008)
                } else {
                    *p
                };
                goal_from_obs * folded - p
            })
            .collect();
        let a = clothcorr_geom::ransac_rigid_planar_from_flow(&pts, &flow, &cfg).unwrap();
        let err = angle_error_deg(&a.transform, &goal_from_obs);
        assert!(err < 0.01, "{angle}°: rotation error {err}°");
        assert_eq!(a.inlier_count, ROWS * ROWS / 2, "{angle}°");
        assert!(a.inliers[0] && !a.inliers[ROWS * ROWS - 1]);
        assert_eq!(a.transform.translation.vector.z, 0.0);
    }
}
