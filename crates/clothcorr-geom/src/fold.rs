//! A fold as a reflection: the line in the table's plane across which a folded flap was laid,
//! found by RANSAC from correspondences (a fold's flow), so that where a pick goes can be read
//! off the whole flap rather than off one point's flow.

use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{GeomError, check_len, check_points};
use crate::ransac::{RansacConfig, flowed};

/// Least-squares refits on the consensus set.
const REFIT_ROUNDS: usize = 3;

/// A fold line in the xy plane: the points `x` with `normal · x = offset`. The folded side is
/// `normal · x < offset`: a folded point moves along `+normal` across the line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoldLine {
    /// Unit normal, pointing from the folded side to the side it is laid on.
    pub normal: Vector2<f32>,
    /// `normal · x` on the line, m.
    pub offset: f32,
}

impl FoldLine {
    /// The line that maps `from` onto `to` (their perpendicular bisector, in xy), or `None`
    /// when they are closer than `1e-6` m in xy.
    pub fn through_bisector(from: &Point3<f32>, to: &Point3<f32>) -> Option<Self> {
        let d = to.xy() - from.xy();
        let normal = d.try_normalize(1e-6)?;
        let mid = (from.xy().coords + to.xy().coords) * 0.5;
        Some(Self { normal, offset: normal.dot(&mid) })
    }

    /// Signed distance from the line in xy, m (negative on the folded side).
    pub fn signed_distance(&self, p: &Point3<f32>) -> f32 {
        self.normal.dot(&p.xy().coords) - self.offset
    }

    /// Whether `p` lies on the side that is folded over.
    pub fn folds(&self, p: &Point3<f32>) -> bool {
        self.signed_distance(p) < 0.0
    }

    /// The mirror image of `p` across the line, in xy (z is kept).
    pub fn reflect(&self, p: &Point3<f32>) -> Point3<f32> {
        let s = self.signed_distance(p);
        let q: Point2<f32> = p.xy() - 2.0 * s * self.normal;
        Point3::new(q.x, q.y, p.z)
    }

    /// Where the fold takes `p` in xy: its mirror image when it lies on the folded side, else
    /// where it is.
    pub fn apply(&self, p: &Point3<f32>) -> Point3<f32> {
        if self.folds(p) { self.reflect(p) } else { *p }
    }
}

/// A fold line found by [`ransac_fold_line`] and the points that agree with it.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldFit {
    /// The refitted fold line.
    pub line: FoldLine,
    /// `inliers[i]`: `‖line.apply(source[i]) − target[i]‖_xy < inlier_threshold`.
    pub inliers: Vec<bool>,
    /// The number of `true` entries in `inliers`.
    pub inlier_count: usize,
    /// How many inliers lie on the folded side (the flap that supports the line).
    pub folded_inliers: usize,
}

/// RANSAC over fold lines: each sample is one point that moved by more than `min_move` m,
/// whose start and end define a line (their perpendicular bisector); a point is an inlier when
/// the fold (reflect the folded side, keep the rest) takes it within `inlier_threshold` of its
/// target in xy. The best of `iterations` samples (ties keep the earlier) is refitted on its
/// folded inliers: the normal is the mean of their displacements' directions weighted by
/// length, the offset the mean of their midpoints along it (at most 3 rounds, until the
/// inliers stop changing). Same seed, same result.
///
/// A one-arm fold from a flat cloth is only roughly a reflection (the flap drapes near the
/// line), yet its far part, and the picked point, land near their mirror images, so the line
/// carries where the picks go.
///
/// Errors: empty, non-finite or mismatched inputs; invalid settings;
/// [`GeomError::Degenerate`] when no point moves by more than `min_move`.
pub fn ransac_fold_line(
    source: &[Point3<f32>],
    target: &[Point3<f32>],
    min_move: f32,
    config: &RansacConfig,
) -> Result<FoldFit, GeomError> {
    check_points(source, "source")?;
    check_points(target, "target")?;
    check_len("target", target.len(), "source", source.len())?;
    config.validate()?;
    let eps = config.inlier_threshold;
    if !(min_move.is_finite() && min_move >= 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "min_move",
            value: f64::from(min_move),
            requirement: "finite and at least 0",
        });
    }
    let moving: Vec<usize> = (0..source.len())
        .filter(|&i| (target[i].xy() - source[i].xy()).norm() > min_move)
        .collect();
    if moving.is_empty() {
        return Err(GeomError::Degenerate {
            reason: "no point moves by more than min_move: there is no fold to find",
        });
    }
    let score = |line: &FoldLine| -> usize {
        source
            .iter()
            .zip(target)
            .filter(|(s, t)| (line.apply(s).xy() - t.xy()).norm() < eps)
            .count()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut best: Option<(FoldLine, usize)> = None;
    for _ in 0..config.iterations {
        let i = moving[rng.random_range(0..moving.len())];
        let Some(line) = FoldLine::through_bisector(&source[i], &target[i]) else { continue };
        let count = score(&line);
        if best.is_none_or(|(_, b)| count > b) {
            best = Some((line, count));
        }
    }
    let Some((line, _)) = best else {
        return Err(GeomError::Degenerate { reason: "no sampled point defines a fold line" });
    };
    let mut fit = fit_of(&line, source, target, eps);
    for _ in 0..REFIT_ROUNDS {
        let Some(refined) = refit(&fit, source, target) else { break };
        let next = fit_of(&refined, source, target, eps);
        if next.inlier_count < fit.inlier_count {
            break;
        }
        let settled = next.inliers == fit.inliers;
        fit = next;
        if settled {
            break;
        }
    }
    Ok(fit)
}

fn fit_of(line: &FoldLine, source: &[Point3<f32>], target: &[Point3<f32>], eps: f32) -> FoldFit {
    let inliers: Vec<bool> = source
        .iter()
        .zip(target)
        .map(|(s, t)| (line.apply(s).xy() - t.xy()).norm() < eps)
        .collect();
    let inlier_count = inliers.iter().filter(|&&b| b).count();
    let folded_inliers =
        source.iter().zip(&inliers).filter(|(s, inlier)| **inlier && line.folds(s)).count();
    FoldFit { line: *line, inliers, inlier_count, folded_inliers }
}

/// The line of least squares through the folded inliers' bisectors.
fn refit(fit: &FoldFit, source: &[Point3<f32>], target: &[Point3<f32>]) -> Option<FoldLine> {
    let folded = || {
        source
            .iter()
            .zip(target)
            .zip(&fit.inliers)
            .filter(|((s, _), inlier)| **inlier && fit.line.folds(s))
            .map(|((s, t), _)| (s, t))
    };
    let sum: Vector2<f32> = folded().map(|(s, t)| t.xy() - s.xy()).sum();
    let normal = sum.try_normalize(1e-9)?;
    let (mut total, mut count) = (0.0f32, 0usize);
    for (s, t) in folded() {
        total += normal.dot(&((s.xy().coords + t.xy().coords) * 0.5));
        count += 1;
    }
    (count > 0).then(|| FoldLine { normal, offset: total / count as f32 })
}

/// [`ransac_fold_line`] from per-point flow: the target of `points[i]` is `points[i] + flow[i]`.
pub fn ransac_fold_line_from_flow(
    points: &[Point3<f32>],
    flow: &[Vector3<f32>],
    min_move: f32,
    config: &RansacConfig,
) -> Result<FoldFit, GeomError> {
    ransac_fold_line(points, &flowed(points, flow)?, min_move, config)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 21 × 21 grid of 1 cm spacing around the origin.
    fn grid() -> Vec<Point3<f32>> {
        (0..21 * 21)
            .map(|k| Point3::new((k % 21) as f32 * 0.01 - 0.1, (k / 21) as f32 * 0.01 - 0.1, 0.0))
            .collect()
    }

    #[test]
    fn finds_a_diagonal_fold_through_noise_and_outliers() {
        let pts = grid();
        let truth = FoldLine { normal: Vector2::new(1.0, 1.0).normalize(), offset: -0.03 };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let target: Vec<Point3<f32>> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = truth.apply(p);
                let noise =
                    Vector3::new(rng.random_range(-3e-3..3e-3), rng.random_range(-3e-3..3e-3), 0.0);
                // Every fifth point is an outlier 5 cm off.
                if i % 5 == 0 { q + Vector3::new(0.05, -0.04, 0.0) } else { q + noise }
            })
            .collect();
        let config = RansacConfig { iterations: 50, inlier_threshold: 0.01, seed: 1 };
        let fit = ransac_fold_line(&pts, &target, 0.005, &config).unwrap();
        let angle = fit.line.normal.dot(&truth.normal).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle < 1.0, "normal off by {angle}°");
        assert!((fit.line.offset - truth.offset).abs() < 2e-3, "{:?}", fit.line);
        assert!(fit.inlier_count >= pts.len() * 3 / 4, "{}", fit.inlier_count);
        // A corner's mirror image comes out within 3 mm.
        let corner = Point3::new(-0.1, -0.1, 0.0);
        assert!((fit.line.reflect(&corner) - truth.reflect(&corner)).norm() < 3e-3);
        // Same seed, same bits.
        assert_eq!(ransac_fold_line(&pts, &target, 0.005, &config).unwrap(), fit);
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = grid();
        let config = RansacConfig::default();
        assert!(matches!(
            ransac_fold_line(&pts, &pts, 0.005, &config),
            Err(GeomError::Degenerate { .. })
        ));
        assert!(ransac_fold_line(&pts, &pts[..3], 0.0, &config).is_err());
        assert!(ransac_fold_line(&[], &[], 0.0, &config).is_err());
        let mut flow = vec![Vector3::zeros(); pts.len()];
        flow[4].x = f32::NAN;
        assert!(matches!(
            ransac_fold_line_from_flow(&pts, &flow, 0.0, &config),
            Err(GeomError::NonFinite { what: "flow", index: 4 })
        ));
        let zero = RansacConfig { iterations: 0, ..config };
        assert!(ransac_fold_line(&pts, &pts, 0.0, &zero).is_err());
    }
}
