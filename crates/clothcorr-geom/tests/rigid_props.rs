//! Property tests: the fits recover random rigid transforms exactly on noise-free data.

use clothcorr_geom::{fit_rigid, fit_rigid_planar};
use nalgebra::{Isometry3, Point3, Vector3};
use proptest::prelude::*;

fn cloud() -> impl Strategy<Value = Vec<Point3<f32>>> {
    prop::collection::vec((-0.5f32..0.5, -0.5f32..0.5, -0.1f32..0.1), 3..200)
        .prop_map(|v| v.into_iter().map(|(x, y, z)| Point3::new(x, y, z)).collect())
}

fn isometry() -> impl Strategy<Value = Isometry3<f32>> {
    (
        (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0),
        (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0),
        0.0f32..std::f32::consts::PI,
    )
        .prop_filter("axis must not vanish", |(_, a, _)| a.0 * a.0 + a.1 * a.1 + a.2 * a.2 > 1e-2)
        .prop_map(|(t, a, angle)| {
            let axis = Vector3::new(a.0, a.1, a.2).normalize();
            Isometry3::new(Vector3::new(t.0, t.1, t.2), axis * angle)
        })
}

fn far_from_collinear(points: &[Point3<f32>]) -> bool {
    // Keep clouds whose second principal spread is clearly non-zero (3 random points can be
    // nearly collinear; the fit is then correct but ill-conditioned).
    let n = points.len() as f32;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let cov = points
        .iter()
        .fold(nalgebra::Matrix3::zeros(), |a, p| a + (p.coords - c) * (p.coords - c).transpose())
        / n;
    let mut ev: Vec<f32> = cov.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    ev[1] > 1e-3
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn kabsch_recovers_random_rigid_transforms(src in cloud(), t in isometry(), weighted in any::<bool>(), weights in prop::collection::vec(0.05f32..2.0, 200)) {
        prop_assume!(far_from_collinear(&src));
        let tgt: Vec<_> = src.iter().map(|p| t * p).collect();
        let weights = &weights[..src.len()];
        let fit = fit_rigid(&src, &tgt, weighted.then_some(weights)).unwrap();
        prop_assert!(fit.rotation.angle_to(&t.rotation) < 2e-4, "angle error {}", fit.rotation.angle_to(&t.rotation));
        prop_assert!((fit.translation.vector - t.translation.vector).norm() < 1e-4);
        for (s, g) in src.iter().zip(&tgt) {
            prop_assert!((fit * s - g).norm() < 1e-4);
        }
    }

    #[test]
    fn planar_fit_recovers_yaw_and_xy_whatever_the_heights(
        src in cloud(),
        angle in -std::f32::consts::PI..std::f32::consts::PI,
        tx in -1.0f32..1.0, ty in -1.0f32..1.0,
        lift in -0.5f32..0.5,
        heights in prop::collection::vec(-0.05f32..0.05, 200),
    ) {
        prop_assume!(far_from_collinear(&src));
        let goal_from_obs = Isometry3::new(Vector3::new(tx, ty, 0.0), Vector3::z() * angle);
        let tgt: Vec<_> = src
            .iter()
            .zip(&heights)
            .map(|(p, h)| goal_from_obs * p + Vector3::z() * (lift + h))
            .collect();
        let fit = fit_rigid_planar(&src, &tgt, None).unwrap();
        prop_assert!(fit.rotation.angle_to(&goal_from_obs.rotation) < 1e-4);
        prop_assert!((fit.translation.vector - goal_from_obs.translation.vector).norm() < 1e-4);
        prop_assert_eq!(fit.translation.vector.z, 0.0);
        // The rotation is about z only.
        let axis_z = fit.rotation.axis().map_or(1.0, |a| a.z.abs());
        prop_assert!(fit.rotation.angle() < 1e-6 || axis_z > 1.0 - 1e-5);
    }
}
