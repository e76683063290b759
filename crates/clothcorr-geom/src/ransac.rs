//! RANSAC rigid alignment from correspondences, as FabricFlowAlignNet aligns an observed cloth
//! to a rotated goal from its estimated flow.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{GeomError, check_len, check_points};
use crate::rigid::fit_rigid;

/// Most least-squares refits on the consensus set.
const REFIT_ROUNDS: usize = 3;

/// Settings of [`ransac_rigid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacConfig {
    /// Number of 3-point samples `m`.
    pub iterations: usize,
    /// A point is an inlier when `‖T p − q‖ < inlier_threshold` (metres; ε in the thesis).
    pub inlier_threshold: f32,
    /// Seed of the `ChaCha8Rng` that draws the samples.
    pub seed: u64,
}

impl Default for RansacConfig {
    /// 100 samples, ε = 1 cm (a 30 cm towel's fold moves points by many centimetres), seed 0.
    fn default() -> Self {
        Self { iterations: 100, inlier_threshold: 0.01, seed: 0 }
    }
}

/// A rigid transform found by RANSAC and the points that agree with it.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidAlignment {
    /// `target_from_source` (for [`ransac_rigid_from_flow`]: `goal_from_obs`).
    pub transform: Isometry3<f32>,
    /// `inliers[i]` is true when `‖transform * source[i] − target[i]‖ < inlier_threshold`.
    pub inliers: Vec<bool>,
    /// Number of `true` entries in `inliers`.
    pub inlier_count: usize,
}

/// RANSAC over rigid transforms: sample 3 correspondences, fit `T` to them (Kabsch), count the
/// inliers `‖T s_i − t_i‖ < ε`, keep the best of `m` samples, then refit on its inliers.
///
/// Samples whose 3 points are (nearly) collinear are skipped; they still count towards `m`. Ties
/// in the inlier count keep the earlier sample. The best sample's inliers are then refitted by
/// least squares, re-thresholded and refitted again until the inlier set stops changing (at most
/// 3 rounds); the returned mask is that of the returned transform, which may hold a few points
/// fewer or more than the best sample's. Same seed, same result.
///
/// Errors: empty, non-finite or mismatched inputs; fewer than 3 points; `iterations == 0` or a
/// threshold that is not finite and positive; [`GeomError::NoConsensus`] when no sample has 3
/// inliers.
pub fn ransac_rigid(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    config: &RansacConfig,
) -> Result<RigidAlignment, GeomError> {
    check_points(source, "source")?;
    check_len("target", target.len(), "source", source.len())?;
    check_points(target, "target")?;
    if source.len() < 3 {
        return Err(GeomError::TooFew {
            what: "correspondences for RANSAC",
            requested: 3,
            available: source.len(),
        });
    }
    if config.iterations == 0 {
        return Err(GeomError::InvalidParameter {
            name: "iterations",
            value: 0.0,
            requirement: "must be at least 1",
        });
    }
    let eps = config.inlier_threshold;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "inlier_threshold",
            value: f64::from(eps),
            requirement: "must be finite and positive (metres)",
        });
    }
    let eps2 = eps * eps;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut best: Option<(usize, Isometry3<f32>)> = None;
    for _ in 0..config.iterations {
        let sample = rand::seq::index::sample(&mut rng, source.len(), 3);
        let s = [source[sample.index(0)], source[sample.index(1)], source[sample.index(2)]];
        let t = [target[sample.index(0)], target[sample.index(1)], target[sample.index(2)]];
        let Ok(transform) = fit_rigid(&s, &t, None) else {
            continue; // a degenerate sample tells nothing
        };
        let count = count_inliers(&transform, source, target, eps2);
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, transform));
        }
    }
    let (count, transform) = match best {
        Some((c, t)) if c >= 3 => (c, t),
        _ => {
            return Err(GeomError::NoConsensus { iterations: config.iterations });
        }
    };
    let mut result = (transform, inlier_mask(&transform, source, target, eps2), count);
    // Least squares on the consensus set averages out the noise of the 3-point fit; a few rounds
    // let the set and the fit settle (they usually do after one).
    for _ in 0..REFIT_ROUNDS {
        let weights: Vec<f32> = result.1.iter().map(|&m| f32::from(u8::from(m))).collect();
        let Ok(refit) = fit_rigid(source, target, Some(&weights)) else {
            break; // the consensus set is degenerate: keep what we have
        };
        let mask = inlier_mask(&refit, source, target, eps2);
        let settled = mask == result.1;
        let count = mask.iter().filter(|&&m| m).count();
        result = (refit, mask, count);
        if settled || count < 3 {
            break;
        }
    }
    Ok(RigidAlignment { transform: result.0, inliers: result.1, inlier_count: result.2 })
}

/// [`ransac_rigid`] from per-point flow: the target of `points[i]` is `points[i] + flow[i]`, and
/// the transform is `goal_from_obs` when the flow runs from the observation to the goal.
///
/// Errors: as [`ransac_rigid`], plus a `flow` of the wrong length or with non-finite entries.
pub fn ransac_rigid_from_flow(
    points: &[Point3<f32>],
    flow: &[Vector3<f32>],
    config: &RansacConfig,
) -> Result<RigidAlignment, GeomError> {
    check_len("flow", flow.len(), "points", points.len())?;
    if let Some(index) = flow.iter().position(|f| !f.iter().all(|c| c.is_finite())) {
        return Err(GeomError::NonFinite { what: "flow", index });
    }
    let target: Vec<Point3<f32>> = points.iter().zip(flow).map(|(p, f)| p + f).collect();
    ransac_rigid(points, &target, config)
}

fn count_inliers(
    t: &Isometry3<f32>,
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    eps2: f32,
) -> usize {
    source.iter().zip(target).filter(|(s, q)| (t * *s - *q).norm_squared() < eps2).count()
}

fn inlier_mask(
    t: &Isometry3<f32>,
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    eps2: f32,
) -> Vec<bool> {
    source.iter().zip(target).map(|(s, q)| (t * s - q).norm_squared() < eps2).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, spacing: f32) -> Vec<Point3<f32>> {
        (0..n * n)
            .map(|i| Point3::new((i / n) as f32 * spacing, (i % n) as f32 * spacing, 0.0))
            .collect()
    }

    #[test]
    fn bad_configs_and_inputs_are_errors() {
        let pts = grid(4, 0.1);
        let flow = vec![Vector3::zeros(); pts.len()];
        let ok = RansacConfig::default();
        assert!(ransac_rigid_from_flow(&pts, &flow, &ok).is_ok());
        let zero_iters = RansacConfig { iterations: 0, ..ok };
        assert!(matches!(
            ransac_rigid_from_flow(&pts, &flow, &zero_iters),
            Err(GeomError::InvalidParameter { name: "iterations", .. })
        ));
        for eps in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let cfg = RansacConfig { inlier_threshold: eps, ..ok };
            assert!(ransac_rigid_from_flow(&pts, &flow, &cfg).is_err());
        }
        assert!(matches!(
            ransac_rigid_from_flow(&pts, &flow[1..], &ok),
            Err(GeomError::LengthMismatch { .. })
        ));
        let mut bad = flow.clone();
        bad[3].x = f32::NAN;
        assert!(matches!(
            ransac_rigid_from_flow(&pts, &bad, &ok),
            Err(GeomError::NonFinite { what: "flow", index: 3 })
        ));
        assert!(matches!(
            ransac_rigid_from_flow(&pts[..2], &flow[..2], &ok),
            Err(GeomError::TooFew { .. })
        ));
        // All points on one line: every sample is degenerate.
        let line: Vec<_> = (0..10).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        assert!(matches!(
            ransac_rigid(&line, &line, &ok),
            Err(GeomError::NoConsensus { iterations: 100 })
        ));
    }

    #[test]
    fn identity_flow_gives_identity_with_every_point_an_inlier() {
        let pts = grid(10, 0.03);
        let flow = vec![Vector3::zeros(); pts.len()];
        let a = ransac_rigid_from_flow(&pts, &flow, &RansacConfig::default()).unwrap();
        assert_eq!(a.inlier_count, 100);
        assert!(a.inliers.iter().all(|&m| m));
        assert!(a.transform.rotation.angle() < 1e-5);
        assert!(a.transform.translation.vector.norm() < 1e-6);
    }
}
