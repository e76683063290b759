//! Farthest point sampling.

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{GeomError, check_points};

/// Farthest point sampling: `n` distinct indices into `points`, each the point farthest from those
/// already chosen (PointNet++'s `furthest_point_sample`).
///
/// The first index is drawn uniformly from `0..points.len()` by a `ChaCha8Rng` seeded with `seed`
/// (PointNet++ always starts at index 0); after that the order is deterministic: the farthest
/// point, ties broken by the lower index. Once every remaining point coincides with a chosen one
/// (duplicates), the remaining indices are taken in index order, so the result is always `n`
/// distinct indices. `n == 0` gives an empty vector.
///
/// Errors: empty or non-finite `points`, `n > points.len()`.
pub fn farthest_point_sampling(
    points: &[Point3<f32>],
    n: usize,
    seed: u64,
) -> Result<Vec<usize>, GeomError> {
    check_points(points, "points")?;
    if n > points.len() {
        return Err(GeomError::TooFew { what: "samples", requested: n, available: points.len() });
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    // Structure of arrays: the inner loop then vectorises.
    let xs: Vec<f32> = points.iter().map(|p| p.x).collect();
    let ys: Vec<f32> = points.iter().map(|p| p.y).collect();
    let zs: Vec<f32> = points.iter().map(|p| p.z).collect();
    // Squared distance to the chosen set; chosen points get -1 so they never win the argmax.
    let mut nearest = vec![f32::INFINITY; points.len()];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut current = rng.random_range(0..points.len());
    let mut chosen = Vec::with_capacity(n);
    loop {
        chosen.push(current);
        nearest[current] = -1.0;
        if chosen.len() == n {
            return Ok(chosen);
        }
        let (cx, cy, cz) = (xs[current], ys[current], zs[current]);
        for (((d, &x), &y), &z) in nearest.iter_mut().zip(&xs).zip(&ys).zip(&zs) {
            let (dx, dy, dz) = (x - cx, y - cy, z - cz);
            *d = d.min(dx * dx + dy * dy + dz * dz);
        }
        // First maximum: `>` keeps the lower index on ties.
        let mut best = (f32::NEG_INFINITY, 0);
        for (j, &d) in nearest.iter().enumerate() {
            if d > best.0 {
                best = (d, j);
            }
        }
        current = best.1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_the_extremes_of_a_line_first() {
        let pts: Vec<Point3<f32>> = (0..11).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        for seed in 0..20 {
            let idx = farthest_point_sampling(&pts, 3, seed).unwrap();
            let start = idx[0];
            // Second: the end farther from the start.
            let far = if start < 5 { 10 } else { 0 }; // the middle ties: lower index
            assert_eq!(idx[1], far, "seed {seed}: {idx:?}");
        }
        let idx = farthest_point_sampling(&pts, 11, 3).unwrap();
        let mut sorted = idx.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..11).collect::<Vec<_>>());
    }

    #[test]
    fn seed_changes_the_start_and_repeats_exactly() {
        let pts: Vec<Point3<f32>> =
            (0..100).map(|i| Point3::new((i % 10) as f32, (i / 10) as f32, 0.0)).collect();
        let a = farthest_point_sampling(&pts, 20, 7).unwrap();
        assert_eq!(a, farthest_point_sampling(&pts, 20, 7).unwrap());
        let starts: std::collections::HashSet<usize> =
            (0..10).map(|s| farthest_point_sampling(&pts, 1, s).unwrap()[0]).collect();
        assert!(starts.len() > 3, "starts {starts:?}");
    }

    #[test]
    fn duplicates_still_give_distinct_indices() {
        let pts = vec![Point3::new(1.0, 2.0, 3.0); 8];
        let idx = farthest_point_sampling(&pts, 8, 1).unwrap();
        let mut sorted = idx.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..8).collect::<Vec<_>>());
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = vec![Point3::origin(); 3];
        assert!(matches!(farthest_point_sampling(&[], 1, 0), Err(GeomError::Empty { .. })));
        assert!(matches!(farthest_point_sampling(&pts, 4, 0), Err(GeomError::TooFew { .. })));
        assert!(farthest_point_sampling(&pts, 0, 0).unwrap().is_empty());
        let bad = vec![Point3::new(0.0, f32::INFINITY, 0.0)];
        assert!(matches!(farthest_point_sampling(&bad, 1, 0), Err(GeomError::NonFinite { .. })));
    }
}
