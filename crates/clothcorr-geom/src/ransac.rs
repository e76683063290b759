//! RANSAC rigid alignment from correspondences, as FabricFlowAlignNet aligns an observed cloth
//! to a rotated goal from its estimated flow.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{GeomError, check_len, check_points};
use crate::rigid::{fit_rigid, fit_rigid_planar};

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

impl RansacConfig {
    /// Errors unless `iterations ≥ 1` and the threshold is finite and positive.
    pub fn validate(&self) -> Result<(), GeomError> {
        if self.iterations == 0 {
            return Err(GeomError::InvalidParameter {
                name: "iterations",
                value: 0.0,
                requirement: "must be at least 1",
            });
        }
        let eps = self.inlier_threshold;
        if !(eps.is_finite() && eps > 0.0) {
            return Err(GeomError::InvalidParameter {
                name: "inlier_threshold",
                value: f64::from(eps),
                requirement: "must be finite and positive (metres)",
            });
        }
        Ok(())
    }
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
    ransac(source, target, config, Model::Rigid)
}

/// [`ransac_rigid`] restricted to planar transforms (a turn about z and an xy shift): samples 2
/// correspondences, fits with [`fit_rigid_planar`], and counts inliers by their xy distance.
///
/// This is the model for a goal that lies on the same table as the observation. A 3D model can
/// also explain a fold, whose folded part moves by a rigid flip about the fold line and may hold
/// as many points as the unmoved part; a flip is not a planar transform, so here it cannot win.
///
/// Errors: as [`ransac_rigid`], with 2 points as the minimum.
pub fn ransac_rigid_planar(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    config: &RansacConfig,
) -> Result<RigidAlignment, GeomError> {
    ransac(source, target, config, Model::Planar)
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
    ransac_rigid(points, &flowed(points, flow)?, config)
}

/// [`ransac_rigid_planar`] from per-point flow (see [`ransac_rigid_from_flow`]).
pub fn ransac_rigid_planar_from_flow(
    points: &[Point3<f32>],
    flow: &[Vector3<f32>],
    config: &RansacConfig,
) -> Result<RigidAlignment, GeomError> {
    ransac_rigid_planar(points, &flowed(points, flow)?, config)
}

/// `points[i] + flow[i]`, after checking `flow`'s length and entries.
pub(crate) fn flowed(
    points: &[Point3<f32>],
    flow: &[Vector3<f32>],
) -> Result<Vec<Point3<f32>>, GeomError> {
    check_len("flow", flow.len(), "points", points.len())?;
    if let Some(index) = flow.iter().position(|f| !f.iter().all(|c| c.is_finite())) {
        return Err(GeomError::NonFinite { what: "flow", index });
    }
    Ok(points.iter().zip(flow).map(|(p, f)| p + f).collect())
}

/// The transform family RANSAC searches.
#[derive(Clone, Copy)]
enum Model {
    /// Any rotation and translation, 3 points a sample, 3D residuals.
    Rigid,
    /// Rotation about z and xy translation, 2 points a sample, xy residuals.
    Planar,
}

impl Model {
    fn sample_size(self) -> usize {
        match self {
            Model::Rigid => 3,
            Model::Planar => 2,
        }
    }

    fn fit(
        self,
        source: &[Point3<f32>],
        target: &[Point3<f32>],
        weights: Option<&[f32]>,
    ) -> Result<Isometry3<f32>, GeomError> {
        match self {
            Model::Rigid => fit_rigid(source, target, weights),
            Model::Planar => fit_rigid_planar(source, target, weights),
        }
    }

    fn inlier_mask(
        self,
        t: &Isometry3<f32>,
        source: &[Point3<f32>],
        target: &[Point3<f32>],
        eps2: f32,
    ) -> Vec<bool> {
        source.iter().zip(target).map(|(s, q)| self.residual2(t, s, q) < eps2).collect()
    }

    fn count_inliers(
        self,
        t: &Isometry3<f32>,
        source: &[Point3<f32>],
        target: &[Point3<f32>],
        eps2: f32,
    ) -> usize {
        source.iter().zip(target).filter(|(s, q)| self.residual2(t, s, q) < eps2).count()
    }

    #[inline]
    fn residual2(self, t: &Isometry3<f32>, s: &Point3<f32>, q: &Point3<f32>) -> f32 {
        let r = t * s - q;
        match self {
            Model::Rigid => r.norm_squared(),
            Model::Planar => r.x * r.x + r.y * r.y,
        }
    }
}

fn ransac(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    config: &RansacConfig,
    model: Model,
) -> Result<RigidAlignment, GeomError> {
    check_points(source, "source")?;
    check_len("target", target.len(), "source", source.len())?;
    check_points(target, "target")?;
    let k = model.sample_size();
    if source.len() < k {
        return Err(GeomError::TooFew {
            what: "correspondences for RANSAC",
            requested: k,
            available: source.len(),
        });
    }
    config.validate()?;
    let eps2 = config.inlier_threshold * config.inlier_threshold;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut best: Option<(usize, Isometry3<f32>)> = None;
    let (mut s, mut t) = (Vec::with_capacity(k), Vec::with_capacity(k));
    for _ in 0..config.iterations {
        let sample = rand::seq::index::sample(&mut rng, source.len(), k);
        s.clear();
        t.clear();
        s.extend(sample.iter().map(|i| source[i]));
        t.extend(sample.iter().map(|i| target[i]));
        let Ok(transform) = model.fit(&s, &t, None) else {
            continue; // a degenerate sample tells nothing
        };
        let count = model.count_inliers(&transform, source, target, eps2);
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, transform));
        }
    }
    let (count, transform) = match best {
        Some((c, t)) if c >= k => (c, t),
        _ => {
            return Err(GeomError::NoConsensus { iterations: config.iterations, needed: k });
        }
    };
    let mut result = (transform, model.inlier_mask(&transform, source, target, eps2), count);
    // Least squares on the consensus set averages out the noise of the minimal-sample fit; a few
    // rounds let the set and the fit settle (they usually do after one).
    for _ in 0..REFIT_ROUNDS {
        let weights: Vec<f32> = result.1.iter().map(|&m| f32::from(u8::from(m))).collect();
        let Ok(refit) = model.fit(source, target, Some(&weights)) else {
            break; // the consensus set is degenerate: keep what we have
        };
        let mask = model.inlier_mask(&refit, source, target, eps2);
        let settled = mask == result.1;
        let count = mask.iter().filter(|&&m| m).count();
        result = (refit, mask, count);
        if settled || count < k {
            break;
        }
    }
    Ok(RigidAlignment { transform: result.0, inliers: result.1, inlier_count: result.2 })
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
            Err(GeomError::NoConsensus { iterations: 100, .. })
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
