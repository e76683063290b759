//! Planes in a cloud (RANSAC, then a least-squares refit) and Euclidean clusters: what it takes
//! to find the table under a real camera's cloth and the cloth among the clutter.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{GeomError, check_points};

/// The plane `normal · p = offset` (unit normal, offset in metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f32>,
    /// `normal · p` of every point of the plane, m.
    pub offset: f32,
}

impl Plane {
    /// The signed distance of `p` from the plane, positive on the normal's side, m.
    pub fn signed_distance(&self, p: &Point3<f32>) -> f32 {
        self.normal.dot(&p.coords) - self.offset
    }

    /// The same plane with its normal turned the other way.
    pub fn flipped(&self) -> Self {
        Self { normal: -self.normal, offset: -self.offset }
    }
}

/// Settings of [`ransac_plane`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneRansacConfig {
    /// Number of 3-point samples.
    pub iterations: usize,
    /// A point is an inlier within this distance of the plane, m.
    pub inlier_threshold: f32,
    /// At most this many points (a seeded subset) score each sample; the refit uses them all.
    pub max_scored: usize,
    /// Seed of the `ChaCha8Rng` that draws the samples and the subset.
    pub seed: u64,
}

impl Default for PlaneRansacConfig {
    /// 200 samples, 2 mm threshold (a towel lies 2–5 mm above its table), 20 000 points scored,
    /// seed 0.
    fn default() -> Self {
        Self { iterations: 200, inlier_threshold: 0.002, max_scored: 20_000, seed: 0 }
    }
}

/// The plane [`ransac_plane`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// The plane refitted to its inliers by least squares.
    pub plane: Plane,
    /// `inliers[i]`: point `i` lies within the threshold of the refitted plane.
    pub inliers: Vec<bool>,
    /// How many are true.
    pub inlier_count: usize,
    /// RMS distance of the inliers from the plane, m.
    pub rms: f32,
}

/// The plane through most of `points`: RANSAC over 3-point samples scored on a seeded subset,
/// then two least-squares refits on the inliers of all points. The normal's sign is arbitrary
/// (see [`Plane::flipped`]).
///
/// Errors: fewer than 3 points, non-finite points, bad settings, or no sample that spans a
/// plane (all points collinear).
pub fn ransac_plane(
    points: &[Point3<f32>],
    config: &PlaneRansacConfig,
) -> Result<PlaneFit, GeomError> {
    check_points(points, "points")?;
    if points.len() < 3 {
        return Err(GeomError::TooFew {
            what: "plane points",
            requested: 3,
            available: points.len(),
        });
    }
    if config.iterations == 0 || config.max_scored < 3 {
        return Err(GeomError::InvalidParameter {
            name: "iterations / max_scored",
            value: config.iterations.min(config.max_scored) as f64,
            requirement: "need at least 1 sample and 3 scored points",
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
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let scored: Vec<Point3<f32>> = if points.len() > config.max_scored {
        (0..config.max_scored).map(|_| points[rng.random_range(0..points.len())]).collect()
    } else {
        points.to_vec()
    };
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..config.iterations {
        let [a, b, c] = [0; 3].map(|_| scored[rng.random_range(0..scored.len())]);
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        // Collinear or repeated samples span no plane.
        if norm.is_nan() || norm <= 1e-9 {
            continue;
        }
        let normal = n / norm;
        let plane = Plane { normal, offset: normal.dot(&a.coords) };
        let count = scored.iter().filter(|p| plane.signed_distance(p).abs() < eps).count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, plane));
        }
    }
    let Some((_, mut plane)) = best else {
        return Err(GeomError::Degenerate {
            reason: "no three points span a plane (collinear cloud)",
        });
    };
    for _ in 0..2 {
        let inliers: Vec<Point3<f32>> =
            points.iter().copied().filter(|p| plane.signed_distance(p).abs() < eps).collect();
        match fit_plane(&inliers) {
            Some(refit) => {
                // Keep the sampled orientation so that repeated refits do not flip it.
                plane = if refit.normal.dot(&plane.normal) < 0.0 { refit.flipped() } else { refit };
            }
            None => break,
        }
    }
    let inliers: Vec<bool> = points.iter().map(|p| plane.signed_distance(p).abs() < eps).collect();
    let (count, sum2) = points
        .iter()
        .zip(&inliers)
        .filter(|(_, i)| **i)
        .fold((0usize, 0.0f64), |(n, s), (p, _)| {
            (n + 1, s + f64::from(plane.signed_distance(p)).powi(2))
        });
    let rms = if count == 0 { 0.0 } else { (sum2 / count as f64).sqrt() as f32 };
    Ok(PlaneFit { plane, inliers, inlier_count: count, rms })
}

/// The least-squares plane through `points` (the covariance's least eigenvector), `None` for
/// fewer than 3 points or a degenerate spread.
fn fit_plane(points: &[Point3<f32>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::<f64>::zeros(), |s, p| s + p.coords.cast::<f64>()) / n;
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let d = p.coords.cast::<f64>() - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = eig.eigenvectors.column(k).into_owned();
    let norm = normal.norm();
    if norm.is_nan() || norm <= 0.0 || !normal.iter().all(|c| c.is_finite()) {
        return None;
    }
    let normal = (normal / norm).cast::<f32>();
    Some(Plane { normal, offset: normal.dot(&mean.cast::<f32>()) })
}

/// The connected components of `points` where two points are connected within `radius`
/// (Euclidean clustering): a label per point, components numbered from 0 in order of size,
/// largest first (ties: lower first index first).
///
/// Errors: empty or non-finite points, `radius` not finite and positive.
pub fn euclidean_clusters(points: &[Point3<f32>], radius: f32) -> Result<Vec<usize>, GeomError> {
    check_points(points, "points")?;
    if !(radius.is_finite() && radius > 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "radius",
            value: f64::from(radius),
            requirement: "must be finite and positive (metres)",
        });
    }
    let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&coords);
    const UNSEEN: usize = usize::MAX;
    let mut label = vec![UNSEEN; points.len()];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..points.len() {
        if label[seed] != UNSEEN {
            continue;
        }
        let id = sizes.len();
        label[seed] = id;
        stack.push(seed);
        let mut size = 0;
        while let Some(i) = stack.pop() {
            size += 1;
            for nb in tree.within_unsorted::<SquaredEuclidean>(&coords[i], radius * radius) {
                let j = nb.item as usize;
                if label[j] == UNSEEN {
                    label[j] = id;
                    stack.push(j);
                }
            }
        }
        sizes.push(size);
    }
    // Renumber by size, largest first; components are found in order of first index, so a
    // stable sort keeps ties in that order.
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]));
    let mut rank = vec![0; sizes.len()];
    for (r, &c) in order.iter().enumerate() {
        rank[c] = r;
    }
    Ok(label.into_iter().map(|l| rank[l]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, step: f32, z: impl Fn(f32, f32) -> f32) -> Vec<Point3<f32>> {
        (0..n * n)
            .map(|k| {
                let (x, y) = ((k % n) as f32 * step, (k / n) as f32 * step);
                Point3::new(x, y, z(x, y))
            })
            .collect()
    }

    #[test]
    fn finds_a_tilted_table_under_a_box() {
        // z = 0.1 x + 0.3: a tilted table; a third as many points on a box above it.
        let mut points = grid(60, 0.01, |x, _| 0.1 * x + 0.3);
        let table = points.len();
        points.extend(grid(35, 0.005, |_, _| 0.5));
        let fit = ransac_plane(&points, &PlaneRansacConfig::default()).unwrap();
        let expected = Vector3::new(-0.1, 0.0, 1.0).normalize();
        assert!(fit.plane.normal.dot(&expected).abs() > 0.9999, "{:?}", fit.plane);
        assert_eq!(fit.inlier_count, table);
        assert!(
            fit.inliers[..table].iter().all(|&i| i) && !fit.inliers[table..].iter().any(|&i| i)
        );
        assert!(fit.rms < 1e-5);
        let on = Point3::new(0.2, 0.1, 0.32);
        assert!(fit.plane.signed_distance(&on).abs() < 1e-5);
    }

    #[test]
    fn the_same_seed_gives_the_same_plane() {
        let points = grid(40, 0.01, |x, y| 0.02 * x - 0.05 * y);
        let config = PlaneRansacConfig { max_scored: 100, ..Default::default() };
        assert_eq!(
            ransac_plane(&points, &config).unwrap(),
            ransac_plane(&points, &config).unwrap()
        );
    }

    #[test]
    fn refuses_what_spans_no_plane() {
        let line: Vec<Point3<f32>> = (0..20).map(|k| Point3::new(k as f32, 0.0, 0.0)).collect();
        assert!(matches!(
            ransac_plane(&line, &PlaneRansacConfig::default()),
            Err(GeomError::Degenerate { .. })
        ));
        assert!(matches!(
            ransac_plane(&line[..2], &PlaneRansacConfig::default()),
            Err(GeomError::TooFew { .. })
        ));
        let nan = vec![Point3::new(f32::NAN, 0.0, 0.0); 5];
        assert!(matches!(
            ransac_plane(&nan, &PlaneRansacConfig::default()),
            Err(GeomError::NonFinite { .. })
        ));
        let bad = PlaneRansacConfig { inlier_threshold: 0.0, ..Default::default() };
        assert!(ransac_plane(&grid(5, 0.1, |_, _| 0.0), &bad).is_err());
    }

    #[test]
    fn clusters_are_labelled_largest_first() {
        let mut points = grid(5, 0.01, |_, _| 0.0); // 25 points
        points.extend(grid(8, 0.01, |_, _| 1.0)); // 64 points, far above
        points.push(Point3::new(5.0, 5.0, 5.0)); // a lone point
        let labels = euclidean_clusters(&points, 0.015).unwrap();
        assert!(labels[..25].iter().all(|&l| l == 1));
        assert!(labels[25..89].iter().all(|&l| l == 0));
        assert_eq!(labels[89], 2);
        assert!(euclidean_clusters(&points, f32::NAN).is_err());
        assert!(euclidean_clusters(&[], 0.1).is_err());
    }
}
