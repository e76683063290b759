//! Nearest-neighbour queries: k nearest neighbours, PointNet++ ball query and the inverse-distance
//! weights of PointNet++ feature propagation.
//!
//! All queries order neighbours by squared Euclidean distance, ties broken by the lower point
//! index, so the result is the same as a brute-force sort whatever the k-d tree does inside
//! (the tests check this against brute force).

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

use crate::error::{GeomError, check_points};

/// A fixed number `k` of point indices per query, stored row-major as an (M, k) array.
///
/// Row `i` holds the neighbours of query `i`, nearest first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Neighbours {
    k: usize,
    indices: Vec<usize>,
}

impl Neighbours {
    /// Neighbours per query (the row length).
    pub fn k(&self) -> usize {
        self.k
    }

    /// Number of queries (rows).
    pub fn len(&self) -> usize {
        self.indices.len() / self.k
    }

    /// True when there are no queries.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The neighbours of query `i`; panics if `i >= self.len()` like slice indexing.
    pub fn row(&self, i: usize) -> &[usize] {
        &self.indices[i * self.k..(i + 1) * self.k]
    }

    /// The rows in query order.
    pub fn rows(&self) -> std::slice::ChunksExact<'_, usize> {
        self.indices.chunks_exact(self.k)
    }

    /// The (M, k) array flattened row-major, e.g. to build an index tensor.
    pub fn as_flat(&self) -> &[usize] {
        &self.indices
    }

    /// Takes the flat row-major (M, k) array.
    pub fn into_flat(self) -> Vec<usize> {
        self.indices
    }
}

/// Whether a point counts as its own neighbour in [`knn_self`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SelfMatch {
    /// Row `i` starts with `i` itself, then the `k - 1` nearest other points. This is what
    /// DGCNN's `topk` over negative pairwise distances gives (self at distance 0), except that
    /// here self comes first even when another point has the very same coordinates.
    Include,
    /// Row `i` holds the `k` nearest points other than `i`.
    Exclude,
}

#[inline]
fn dist2(a: &Point3<f32>, b: &Point3<f32>) -> f32 {
    let d = a - b;
    d.x * d.x + d.y * d.y + d.z * d.z
}

/// A k-d tree over a cloud that answers exact, tie-stable nearest-neighbour queries.
struct Index<'a> {
    points: &'a [Point3<f32>],
    tree: ImmutableKdTree<f32, 3>,
}

/// Relative slack when re-querying around a tie, covering any rounding difference between the
/// tree's distance arithmetic and [`dist2`].
const TIE_SLACK: f32 = 1e-5;

impl<'a> Index<'a> {
    fn new(points: &'a [Point3<f32>]) -> Self {
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Self { points, tree: ImmutableKdTree::new_from_slice(&coords) }
    }

    /// The `count` points nearest to `query` (skipping `exclude`), sorted by (distance², index).
    ///
    /// Requires `count <= points.len() - (exclude.is_some() as usize)`.
    fn nearest(
        &self,
        query: &Point3<f32>,
        count: usize,
        exclude: Option<usize>,
        out: &mut Vec<usize>,
    ) {
        let n = self.points.len();
        let usable = n - usize::from(exclude.is_some());
        debug_assert!(count >= 1 && count <= usable);
        let q = [query.x, query.y, query.z];
        // One more than needed, to see whether the last place is tied with a point left out.
        let want = (count + 1 + usize::from(exclude.is_some())).min(n);
        let mut cand: Vec<(f32, usize)> = match NonZero::new(want) {
            Some(w) => self
                .tree
                .nearest_n::<SquaredEuclidean>(&q, w)
                .into_iter()
                .map(|nb| nb.item as usize)
                .filter(|&j| Some(j) != exclude)
                .map(|j| (dist2(query, &self.points[j]), j))
                .collect(),
            None => Vec::new(),
        };
        sort_by_distance(&mut cand);
        let exact = if cand.len() == usable {
            true // every point is a candidate
        } else if cand.len() > count {
            // The next candidate is strictly farther, so nothing outside the set ties the last.
            let last = cand[count - 1].0;
            last.is_finite() && cand[count].0 > last * (1.0 + TIE_SLACK)
        } else {
            false // the tree returned too few (distances overflowed): do it the slow way
        };
        if !exact {
            cand = self.tied_candidates(query, &cand, count, exclude);
        }
        out.extend(cand.iter().take(count).map(|&(_, j)| j));
    }

    /// Every point at least as near as the `count`-th candidate, sorted; brute force when the
    /// distances overflow or the tree returned too few.
    fn tied_candidates(
        &self,
        query: &Point3<f32>,
        cand: &[(f32, usize)],
        count: usize,
        exclude: Option<usize>,
    ) -> Vec<(f32, usize)> {
        let radius = cand
            .get(count - 1)
            .map(|&(d, _)| d * (1.0 + TIE_SLACK) + f32::MIN_POSITIVE)
            .filter(|r| r.is_finite());
        let mut all: Vec<(f32, usize)> = match radius {
            Some(r) => self
                .tree
                .within::<SquaredEuclidean>(&[query.x, query.y, query.z], r)
                .into_iter()
                .map(|nb| nb.item as usize)
                .filter(|&j| Some(j) != exclude)
                .map(|j| (dist2(query, &self.points[j]), j))
                .collect(),
            None => Vec::new(),
        };
        if all.len() < count {
            all = (0..self.points.len())
                .filter(|&j| Some(j) != exclude)
                .map(|j| (dist2(query, &self.points[j]), j))
                .collect();
        }
        sort_by_distance(&mut all);
        all
    }
}

fn sort_by_distance(v: &mut [(f32, usize)]) {
    v.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
}

fn check_k(k: usize, available: usize, what: &'static str) -> Result<(), GeomError> {
    if k == 0 {
        return Err(GeomError::InvalidParameter {
            name: "k",
            value: 0.0,
            requirement: "must be at least 1",
        });
    }
    if k > available {
        return Err(GeomError::TooFew { what, requested: k, available });
    }
    Ok(())
}

/// The `k` nearest `points` of every query, nearest first (ties: lower index first).
///
/// Returns an (M, k) array for M = `queries.len()`. A query that is itself one of `points`
/// finds itself at distance 0; use [`knn_self`] to say explicitly whether self counts.
///
/// Errors: `points` empty or not finite, `queries` not finite, `k == 0` or `k > points.len()`.
pub fn knn(
    points: &[Point3<f32>],
    queries: &[Point3<f32>],
    k: usize,
) -> Result<Neighbours, GeomError> {
    check_points(points, "points")?;
    crate::error::check_finite_points(queries, "queries")?;
    check_k(k, points.len(), "neighbours per query")?;
    let index = Index::new(points);
    let mut indices = Vec::with_capacity(queries.len() * k);
    for q in queries {
        index.nearest(q, k, None, &mut indices);
    }
    Ok(Neighbours { k, indices })
}

/// The kNN graph of a cloud over itself: row `i` holds `k` neighbours of point `i`.
///
/// With [`SelfMatch::Include`] (DGCNN, k = 20 on xyz) row `i` is `[i, ...k-1 nearest others]`;
/// with [`SelfMatch::Exclude`] it is the `k` nearest others (needs `k < points.len()`).
pub fn knn_self(
    points: &[Point3<f32>],
    k: usize,
    self_match: SelfMatch,
) -> Result<Neighbours, GeomError> {
    check_points(points, "points")?;
    let others = match self_match {
        SelfMatch::Include => {
            check_k(k, points.len(), "neighbours per point (self included)")?;
            k - 1
        }
        SelfMatch::Exclude => {
            check_k(k, points.len() - 1, "neighbours per point (self excluded)")?;
            k
        }
    };
    let index = Index::new(points);
    let mut indices = Vec::with_capacity(points.len() * k);
    for (i, p) in points.iter().enumerate() {
        if self_match == SelfMatch::Include {
            indices.push(i);
        }
        if others > 0 {
            index.nearest(p, others, Some(i), &mut indices);
        }
    }
    Ok(Neighbours { k, indices })
}

/// A cloud indexed for many nearest-point distance queries: how far a point lies from the
/// cloud, as a one-sided Chamfer term needs it (the distance only, so ties do not matter).
pub struct NearestPoints {
    tree: ImmutableKdTree<f32, 3>,
}

impl NearestPoints {
    /// Indexes `points`. Errors: empty or not finite.
    pub fn new(points: &[Point3<f32>]) -> Result<Self, GeomError> {
        check_points(points, "points")?;
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Ok(Self { tree: ImmutableKdTree::new_from_slice(&coords) })
    }

    /// The distance from `query` to the nearest indexed point, m.
    pub fn distance(&self, query: &Point3<f32>) -> f32 {
        self.nearest(query).1
    }

    /// The index of the indexed point nearest `query` and its distance, m.
    pub fn nearest(&self, query: &Point3<f32>) -> (usize, f32) {
        let nb = self.tree.nearest_one::<SquaredEuclidean>(&[query.x, query.y, query.z]);
        (nb.item as usize, nb.distance.sqrt())
    }

    /// The mean of [`NearestPoints::distance`] over `queries` (0 for none).
    pub fn mean_distance<'a>(&self, queries: impl IntoIterator<Item = &'a Point3<f32>>) -> f32 {
        let (sum, n) =
            queries.into_iter().fold((0.0f32, 0usize), |(s, n), q| (s + self.distance(q), n + 1));
        if n == 0 { 0.0 } else { sum / n as f32 }
    }
}

/// The result of [`ball_query`]: `max_neighbours` indices per centre and how many are real.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BallQuery {
    /// (M, max_neighbours) indices; entries past `counts[i]` repeat the first one found.
    pub neighbours: Neighbours,
    /// How many points actually lie within the radius of each centre (at most `max_neighbours`).
    pub counts: Vec<usize>,
}

/// PointNet++ ball query: for each centre the first `max_neighbours` points, in index order,
/// with squared distance strictly below `radius²`.
///
/// Like PointNet++'s CUDA `ball_query`, the neighbours are the *first found* in index order, not
/// the nearest, and a row with fewer hits is padded with its first hit. A centre with no point in
/// range (which cannot happen in PointNet++, where the centres are points of the cloud) gets its
/// nearest point in every slot and a count of 0; CUDA would leave index 0 there.
///
/// Errors: empty or non-finite `points`, non-finite `centres`, `radius` not finite and positive,
/// `max_neighbours == 0`.
pub fn ball_query(
    points: &[Point3<f32>],
    centres: &[Point3<f32>],
    radius: f32,
    max_neighbours: usize,
) -> Result<BallQuery, GeomError> {
    check_points(points, "points")?;
    crate::error::check_finite_points(centres, "centres")?;
    if !(radius.is_finite() && radius > 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "radius",
            value: f64::from(radius),
            requirement: "must be finite and positive (metres)",
        });
    }
    if max_neighbours == 0 {
        return Err(GeomError::InvalidParameter {
            name: "max_neighbours",
            value: 0.0,
            requirement: "must be at least 1",
        });
    }
    let r2 = radius * radius;
    let mut indices = Vec::with_capacity(centres.len() * max_neighbours);
    let mut counts = Vec::with_capacity(centres.len());
    // A linear scan with early exit is what the reference does, and with PointNet++'s radii the
    // first `max_neighbours` hits come long before the end of the cloud.
    for c in centres {
        let start = indices.len();
        for (j, p) in points.iter().enumerate() {
            if dist2(c, p) < r2 {
                indices.push(j);
                if indices.len() - start == max_neighbours {
                    break;
                }
            }
        }
        let found = indices.len() - start;
        counts.push(found);
        let pad = if found > 0 { indices[start] } else { nearest_brute(points, c) };
        indices.resize(start + max_neighbours, pad);
    }
    Ok(BallQuery { neighbours: Neighbours { k: max_neighbours, indices }, counts })
}

fn nearest_brute(points: &[Point3<f32>], q: &Point3<f32>) -> usize {
    let mut best = (f32::INFINITY, 0);
    for (j, p) in points.iter().enumerate() {
        let d = dist2(q, p);
        if d < best.0 {
            best = (d, j);
        }
    }
    best.1
}

/// Interpolation weights from `k` nearest known points, as in PointNet++ feature propagation.
#[derive(Debug, Clone, PartialEq)]
pub struct InterpolationWeights {
    /// (M, k) indices into the known points, nearest first.
    pub neighbours: Neighbours,
    /// (M, k) weights, row-major, each row summing to 1.
    pub weights: Vec<f32>,
}

/// Smallest squared distance used in the weights, so that a query on a known point gets
/// (almost) all the weight instead of a division by zero; PyG's `knn_interpolate` uses the same.
const MIN_DIST2: f32 = 1e-16;

/// Weights to carry features from `known` points to `queries` (PointNet++ feature propagation,
/// k = 3; k = 1 from a single global point).
///
/// `w_ij ∝ 1 / max(‖q_i − p_j‖², 1e-16)` over the `k` nearest known points, normalised to sum to
/// one; this is PyG's `knn_interpolate`, used by the PyG PointNet++ that HACMan builds on. (The
/// original TensorFlow PointNet++ also weights by inverse *squared* distance, with a 1e-10 clamp.)
/// The interpolated feature of query `i` is `Σ_j w_ij f_j`.
pub fn interpolation_weights(
    known: &[Point3<f32>],
    queries: &[Point3<f32>],
    k: usize,
) -> Result<InterpolationWeights, GeomError> {
    let neighbours = knn(known, queries, k)?;
    let mut weights = Vec::with_capacity(neighbours.as_flat().len());
    for (q, row) in queries.iter().zip(neighbours.rows()) {
        let start = weights.len();
        let mut sum = 0.0f32;
        for &j in row {
            let w = 1.0 / dist2(q, &known[j]).max(MIN_DIST2);
            weights.push(w);
            sum += w;
        }
        // The sum is only 0 or inf when distances overflow f32; fall back to uniform weights.
        if sum > 0.0 && sum.is_finite() {
            weights[start..].iter_mut().for_each(|w| *w /= sum);
        } else {
            let uniform = 1.0 / k as f32;
            weights[start..].iter_mut().for_each(|w| *w = uniform);
        }
    }
    Ok(InterpolationWeights { neighbours, weights })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_point_distances_match_brute_force() {
        let cloud = grid(7, 0.013);
        let index = NearestPoints::new(&cloud).unwrap();
        let queries: Vec<Point3<f32>> = (0..50)
            .map(|i| Point3::new(0.011 * i as f32 - 0.1, 0.007 * i as f32, 0.002 * (i % 5) as f32))
            .collect();
        for q in &queries {
            let brute = cloud.iter().map(|p| (p - q).norm()).fold(f32::INFINITY, f32::min);
            assert!((index.distance(q) - brute).abs() < 1e-6, "{q} {brute}");
            let (k, d) = index.nearest(q);
            assert!(((cloud[k] - q).norm() - brute).abs() < 1e-6 && (d - brute).abs() < 1e-6);
        }
        let mean = queries.iter().map(|q| index.distance(q)).sum::<f32>() / 50.0;
        assert!((index.mean_distance(&queries) - mean).abs() < 1e-6);
        assert_eq!(index.mean_distance(&[]), 0.0);
        assert!(NearestPoints::new(&[]).is_err());
        assert!(NearestPoints::new(&[Point3::new(f32::NAN, 0.0, 0.0)]).is_err());
    }

    fn grid(n: usize, spacing: f32) -> Vec<Point3<f32>> {
        (0..n * n)
            .map(|i| Point3::new((i / n) as f32 * spacing, (i % n) as f32 * spacing, 0.0))
            .collect()
    }

    #[test]
    fn knn_on_a_grid_breaks_ties_by_index() {
        let pts = grid(5, 0.01);
        // Centre of the grid, index 12: four neighbours at one spacing: 7, 11, 13, 17.
        let nb = knn_self(&pts, 5, SelfMatch::Include).unwrap();
        assert_eq!(nb.row(12), &[12, 7, 11, 13, 17]);
        let nb = knn_self(&pts, 4, SelfMatch::Exclude).unwrap();
        assert_eq!(nb.row(12), &[7, 11, 13, 17]);
        assert_eq!(nb.len(), 25);
        assert_eq!(nb.k(), 4);
    }

    #[test]
    fn knn_self_puts_self_first_even_with_duplicates() {
        let pts = vec![Point3::origin(); 40];
        let nb = knn_self(&pts, 3, SelfMatch::Include).unwrap();
        assert_eq!(nb.row(5), &[5, 0, 1]);
        assert_eq!(nb.row(0), &[0, 1, 2]);
        let nb = knn_self(&pts, 39, SelfMatch::Exclude).unwrap();
        assert!(!nb.row(7).contains(&7));
    }

    #[test]
    fn knn_rejects_bad_input() {
        let pts = grid(3, 1.0);
        assert!(matches!(knn(&[], &pts, 1), Err(GeomError::Empty { .. })));
        assert!(matches!(knn(&pts, &pts, 0), Err(GeomError::InvalidParameter { .. })));
        assert!(matches!(knn(&pts, &pts, 10), Err(GeomError::TooFew { .. })));
        assert!(matches!(knn_self(&pts, 9, SelfMatch::Exclude), Err(GeomError::TooFew { .. })));
        let mut bad = pts.clone();
        bad[4].y = f32::NAN;
        assert_eq!(knn(&bad, &pts, 1), Err(GeomError::NonFinite { what: "points", index: 4 }));
        assert!(matches!(knn(&pts, &bad, 1), Err(GeomError::NonFinite { what: "queries", .. })));
        assert!(knn(&pts, &[], 2).unwrap().is_empty());
    }

    #[test]
    fn knn_survives_huge_coordinates() {
        let pts = vec![
            Point3::new(3e19, 0.0, 0.0),
            Point3::new(-3e19, 0.0, 0.0),
            Point3::new(0.0, 0.0, 0.0),
        ];
        let nb = knn(&pts, &[Point3::new(3e19, 1.0, 0.0)], 3).unwrap();
        assert_eq!(nb.row(0)[0], 0);
        assert_eq!(nb.row(0).len(), 3);
    }

    #[test]
    fn ball_query_takes_first_found_and_pads_like_pointnet2() {
        let pts: Vec<Point3<f32>> = (0..10).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        let centre = [Point3::new(5.0, 0.0, 0.0)];
        // Within radius 2.5: 3, 4, 5, 6, 7 (index order); max 3 -> first three found.
        let bq = ball_query(&pts, &centre, 2.5, 3).unwrap();
        assert_eq!(bq.neighbours.row(0), &[3, 4, 5]);
        assert_eq!(bq.counts, vec![3]);
        // Max 8: five found, padded with the first found (3).
        let bq = ball_query(&pts, &centre, 2.5, 8).unwrap();
        assert_eq!(bq.neighbours.row(0), &[3, 4, 5, 6, 7, 3, 3, 3]);
        assert_eq!(bq.counts, vec![5]);
        // Strict inequality: radius exactly 2 excludes 3 and 7.
        let bq = ball_query(&pts, &centre, 2.0, 8).unwrap();
        assert_eq!(bq.counts, vec![3]);
        // Nothing in range: nearest point, count 0.
        let bq = ball_query(&pts, &[Point3::new(20.0, 0.0, 0.0)], 0.5, 2).unwrap();
        assert_eq!(bq.neighbours.row(0), &[9, 9]);
        assert_eq!(bq.counts, vec![0]);
        assert!(ball_query(&pts, &centre, -1.0, 2).is_err());
        assert!(ball_query(&pts, &centre, f32::NAN, 2).is_err());
        assert!(ball_query(&pts, &centre, 1.0, 0).is_err());
    }

    #[test]
    fn interpolation_weights_sum_to_one_and_favour_the_nearest() {
        let known = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 2.0, 0.0),
            Point3::new(5.0, 5.0, 5.0),
        ];
        let q = [Point3::new(0.25, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        let w = interpolation_weights(&known, &q, 3).unwrap();
        assert_eq!(w.neighbours.row(0), &[0, 1, 2]);
        let row0 = &w.weights[0..3];
        assert!((row0.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // 1/d²: 16, 1/0.5625, 1/4.0625, normalised.
        let raw = [16.0f32, 1.0 / 0.5625, 1.0 / 4.0625];
        let s: f32 = raw.iter().sum();
        for (a, b) in row0.iter().zip(raw) {
            assert!((a - b / s).abs() < 1e-6, "{a} vs {}", b / s);
        }
        // A query on a known point takes its feature.
        assert_eq!(w.neighbours.row(1)[0], 1);
        assert!(w.weights[3] > 0.999_999);
        // k = 1 from one global point.
        let w = interpolation_weights(&known[..1], &q, 1).unwrap();
        assert_eq!(w.weights, vec![1.0, 1.0]);
    }
}
