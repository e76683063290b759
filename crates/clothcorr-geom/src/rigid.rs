//! Best rigid fits of corresponding point sets: Kabsch/Umeyama in 3D and its planar variant
//! (rotation about z plus an xy translation).
//!
//! Both return `target_from_source`: the [`Isometry3`] `T` that minimises
//! `Σ_i w_i ‖T s_i − t_i‖²`, so `T * source[i] ≈ target[i]`. With source = the observed cloth and
//! target = the goal (or the observation moved by its flow) it is `goal_from_obs`.
//! Sums run in `f64`, so clouds far from the origin lose nothing to cancellation.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::{GeomError, check_len, check_points};

/// Ratio below which the second principal spread (or singular value) counts as zero: the points
/// are collinear (or coincide) and a rotation about their line is not determined.
const RANK_TOL: f64 = 1e-10;

/// Checks weights (finite, non-negative, one per point) and counts the positive ones.
fn check_weights(weights: Option<&[f32]>, n: usize) -> Result<usize, GeomError> {
    let Some(w) = weights else { return Ok(n) };
    check_len("weights", w.len(), "source", n)?;
    let mut positive = 0;
    for (index, &wi) in w.iter().enumerate() {
        if !wi.is_finite() {
            return Err(GeomError::NonFinite { what: "weights", index });
        }
        if wi < 0.0 {
            return Err(GeomError::InvalidParameter {
                name: "weights",
                value: f64::from(wi),
                requirement: "every weight must be >= 0",
            });
        }
        positive += usize::from(wi > 0.0);
    }
    Ok(positive)
}

fn check_pair(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    weights: Option<&[f32]>,
    min_points: usize,
) -> Result<(), GeomError> {
    check_points(source, "source")?;
    check_len("target", target.len(), "source", source.len())?;
    check_points(target, "target")?;
    let positive = check_weights(weights, source.len())?;
    if positive < min_points {
        return Err(GeomError::TooFew {
            what: "points with positive weight for a rigid fit",
            requested: min_points,
            available: positive,
        });
    }
    Ok(())
}

fn weight(weights: Option<&[f32]>, i: usize) -> f64 {
    weights.map_or(1.0, |w| f64::from(w[i]))
}

fn to_f64(p: &Point3<f32>) -> Vector3<f64> {
    Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
}

/// Weighted centroids of source and target.
fn centroids(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    weights: Option<&[f32]>,
) -> (Vector3<f64>, Vector3<f64>) {
    let (mut cs, mut ct, mut sum) = (Vector3::zeros(), Vector3::zeros(), 0.0);
    for (i, (s, t)) in source.iter().zip(target).enumerate() {
        let w = weight(weights, i);
        cs += to_f64(s) * w;
        ct += to_f64(t) * w;
        sum += w;
    }
    (cs / sum, ct / sum)
}

/// Best rigid transform `target_from_source` (Kabsch with Umeyama's reflection fix, optional
/// per-point weights, no scale).
///
/// Needs at least 3 points with positive weight that are not collinear, in source and target.
/// Planar clouds (a flat towel) are fine.
///
/// Errors: empty, non-finite or mismatched inputs; negative or non-finite weights; fewer than 3
/// weighted points; coincident or collinear points ([`GeomError::Degenerate`]).
pub fn fit_rigid(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    weights: Option<&[f32]>,
) -> Result<Isometry3<f32>, GeomError> {
    check_pair(source, target, weights, 3)?;
    let (cs, ct) = centroids(source, target, weights);
    let (mut cross, mut cov_s, mut cov_t) = (Matrix3::zeros(), Matrix3::zeros(), Matrix3::zeros());
    for (i, (s, t)) in source.iter().zip(target).enumerate() {
        let w = weight(weights, i);
        let a = to_f64(s) - cs;
        let b = to_f64(t) - ct;
        cross += (a * w) * b.transpose();
        cov_s += (a * w) * a.transpose();
        cov_t += (b * w) * b.transpose();
    }
    if !spans_a_plane(&cov_s) {
        return Err(GeomError::Degenerate {
            reason: "the source points coincide or are collinear; a rigid fit needs 3 points not on one line",
        });
    }
    if !spans_a_plane(&cov_t) {
        return Err(GeomError::Degenerate {
            reason: "the target points coincide or are collinear; a rigid fit needs 3 points not on one line",
        });
    }
    let svd = cross.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(GeomError::Degenerate {
            reason: "the SVD of the cross-covariance did not converge",
        });
    };
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    if sv[1] <= RANK_TOL * sv[0] {
        return Err(GeomError::Degenerate {
            reason: "source and target are not related by a rotation (their cross-covariance has rank < 2)",
        });
    }
    let v = v_t.transpose();
    // Umeyama: flip the axis of the smallest singular value if V Uᵀ is a reflection.
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let translation = ct - rotation * cs;
    Ok(Isometry3::from_parts(Translation3::from(translation), rotation).cast::<f32>())
}

/// True when a covariance has a second principal spread that is not negligible.
fn spans_a_plane(cov: &Matrix3<f64>) -> bool {
    let mut ev: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    ev[1] > RANK_TOL * ev[0]
}

/// Best planar rigid transform `target_from_source`: a rotation about z and a translation in
/// xy, found from the xy coordinates alone.
///
/// The z coordinates do not enter the fit and the result never moves points vertically (its z
/// translation is 0): this is how a rotated folding goal is judged against the achieved cloth
/// lying on the same table. Needs 2 points with positive weight and distinct xy.
///
/// Errors: as [`fit_rigid`], with 2 points as the minimum.
pub fn fit_rigid_planar(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    weights: Option<&[f32]>,
) -> Result<Isometry3<f32>, GeomError> {
    check_pair(source, target, weights, 2)?;
    let (cs, ct) = centroids(source, target, weights);
    // Σ w (a·b) and Σ w (a×b)_z of the centred xy coordinates give cos and sin of the angle.
    let (mut dot, mut cross, mut spread_s, mut spread_t) = (0.0, 0.0, 0.0, 0.0);
    for (i, (s, t)) in source.iter().zip(target).enumerate() {
        let w = weight(weights, i);
        let a = to_f64(s) - cs;
        let b = to_f64(t) - ct;
        dot += w * (a.x * b.x + a.y * b.y);
        cross += w * (a.x * b.y - a.y * b.x);
        spread_s += w * (a.x * a.x + a.y * a.y);
        spread_t += w * (b.x * b.x + b.y * b.y);
    }
    if !(spread_s > 0.0 && spread_t > 0.0) {
        return Err(GeomError::Degenerate {
            reason: "the source or target points coincide in xy; a planar fit needs 2 points with distinct xy",
        });
    }
    if dot.hypot(cross) <= RANK_TOL * (spread_s * spread_t).sqrt() {
        return Err(GeomError::Degenerate {
            reason: "source and target xy are uncorrelated, so no rotation about z relates them",
        });
    }
    let angle = cross.atan2(dot);
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
    let mut translation = ct - rotation * cs;
    translation.z = 0.0;
    Ok(Isometry3::from_parts(Translation3::from(translation), rotation).cast::<f32>())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<Point3<f32>> {
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ]
    }

    #[test]
    fn recovers_a_quarter_turn_of_a_flat_square() {
        let target_from_source = Isometry3::new(
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::z() * std::f32::consts::FRAC_PI_2,
        );
        let src = square();
        let tgt: Vec<_> = src.iter().map(|p| target_from_source * p).collect();
        let fit = fit_rigid(&src, &tgt, None).unwrap();
        assert!((fit.rotation.angle_to(&target_from_source.rotation)) < 1e-5);
        assert!((fit.translation.vector - target_from_source.translation.vector).norm() < 1e-5);
        // A reflection of the target is not a rotation: the fit stays proper.
        assert!((fit.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn weights_pick_the_consistent_subset() {
        let src = square();
        let mut tgt = src.clone();
        tgt.push(Point3::new(5.0, 5.0, 5.0)); // an outlier...
        let mut src5 = src.clone();
        src5.push(Point3::new(0.5, 0.5, 0.0));
        let w = [1.0, 1.0, 1.0, 1.0, 0.0]; // ...with zero weight
        let fit = fit_rigid(&src5, &tgt, Some(&w)).unwrap();
        assert!(fit.rotation.angle() < 1e-5 && fit.translation.vector.norm() < 1e-5);
    }

    #[test]
    fn degenerate_input_is_an_error_not_a_panic() {
        let line: Vec<_> = (0..5).map(|i| Point3::new(i as f32, 2.0 * i as f32, 0.0)).collect();
        assert!(matches!(fit_rigid(&line, &line, None), Err(GeomError::Degenerate { .. })));
        let same = vec![Point3::new(1.0, 1.0, 1.0); 5];
        assert!(matches!(fit_rigid(&same, &same, None), Err(GeomError::Degenerate { .. })));
        assert!(matches!(fit_rigid_planar(&same, &same, None), Err(GeomError::Degenerate { .. })));
        let sq = square();
        assert!(matches!(fit_rigid(&sq[..2], &sq[..2], None), Err(GeomError::TooFew { .. })));
        assert!(matches!(fit_rigid(&sq, &sq[..3], None), Err(GeomError::LengthMismatch { .. })));
        assert!(matches!(fit_rigid(&[], &[], None), Err(GeomError::Empty { .. })));
        let mut nan = sq.clone();
        nan[2].z = f32::NAN;
        assert!(matches!(
            fit_rigid(&sq, &nan, None),
            Err(GeomError::NonFinite { what: "target", index: 2 })
        ));
        assert!(matches!(
            fit_rigid(&sq, &sq, Some(&[1.0, -1.0, 1.0, 1.0])),
            Err(GeomError::InvalidParameter { .. })
        ));
        assert!(matches!(
            fit_rigid(&sq, &sq, Some(&[1.0, f32::NAN, 1.0, 1.0])),
            Err(GeomError::NonFinite { what: "weights", .. })
        ));
        assert!(matches!(
            fit_rigid(&sq, &sq, Some(&[1.0, 0.0, 0.0, 1.0])),
            Err(GeomError::TooFew { .. })
        ));
        // Target collapsed to one point (all flow into one spot).
        let dot = vec![Point3::origin(); 4];
        assert!(matches!(fit_rigid(&sq, &dot, None), Err(GeomError::Degenerate { .. })));
        // Two distinct points are enough in the plane.
        assert!(fit_rigid_planar(&sq[..2], &sq[..2], None).is_ok());
    }

    #[test]
    fn planar_fit_ignores_heights() {
        let src = square();
        let angle = 2.5f32;
        let goal_from_obs = Isometry3::new(Vector3::new(0.3, 0.1, 0.0), Vector3::z() * angle);
        // Goal heights differ (a fold on top, the whole goal lifted): no effect on the fit.
        let tgt: Vec<_> = src
            .iter()
            .enumerate()
            .map(|(i, p)| goal_from_obs * p + Vector3::z() * (0.05 + 0.01 * i as f32))
            .collect();
        let fit = fit_rigid_planar(&src, &tgt, None).unwrap();
        assert!(fit.rotation.angle_to(&goal_from_obs.rotation) < 1e-5);
        assert!((fit.translation.vector - goal_from_obs.translation.vector).norm() < 1e-5);
        assert_eq!(fit.translation.vector.z, 0.0);
    }
}
