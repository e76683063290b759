//! Property tests: the k-d tree queries agree with brute force, FPS gives distinct indices and
//! really is farthest-first.

use clothcorr_geom::{
    SelfMatch, ball_query, farthest_point_sampling, interpolation_weights, knn, knn_self,
};
use nalgebra::Point3;
use proptest::prelude::*;

fn d2(a: &Point3<f32>, b: &Point3<f32>) -> f32 {
    let d = a - b;
    d.x * d.x + d.y * d.y + d.z * d.z
}

fn brute_knn(points: &[Point3<f32>], q: &Point3<f32>, k: usize, skip: Option<usize>) -> Vec<usize> {
    let mut all: Vec<(f32, usize)> = points
        .iter()
        .enumerate()
        .filter(|(j, _)| Some(*j) != skip)
        .map(|(j, p)| (d2(q, p), j))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.into_iter().take(k).map(|(_, j)| j).collect()
}

/// Clouds with many exact ties: small integer lattice coordinates, scaled to centimetres.
fn lattice_cloud(max: usize) -> impl Strategy<Value = Vec<Point3<f32>>> {
    prop::collection::vec((0i32..6, 0i32..6, 0i32..3), 1..max).prop_map(|v| {
        v.into_iter()
            .map(|(x, y, z)| Point3::new(x as f32 * 0.01, y as f32 * 0.01, z as f32 * 0.01))
            .collect()
    })
}

fn random_cloud(max: usize) -> impl Strategy<Value = Vec<Point3<f32>>> {
    prop::collection::vec((-1.0f32..1.0, -1.0f32..1.0, -0.2f32..0.2), 1..max)
        .prop_map(|v| v.into_iter().map(|(x, y, z)| Point3::new(x, y, z)).collect())
}

fn cloud(max: usize) -> impl Strategy<Value = Vec<Point3<f32>>> {
    prop_oneof![lattice_cloud(max), random_cloud(max)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn knn_matches_brute_force(points in cloud(300), queries in cloud(40), k in 1usize..25) {
        let k = k.min(points.len());
        let nb = knn(&points, &queries, k).unwrap();
        prop_assert_eq!(nb.len(), queries.len());
        for (q, row) in queries.iter().zip(nb.rows()) {
            let expected = brute_knn(&points, q, k, None);
            prop_assert_eq!(row, expected.as_slice());
        }
    }

    #[test]
    fn knn_self_matches_brute_force(points in cloud(300), k in 1usize..25) {
        let k_in = k.min(points.len());
        let inc = knn_self(&points, k_in, SelfMatch::Include).unwrap();
        for (i, row) in inc.rows().enumerate() {
            prop_assert_eq!(row[0], i);
            let expected = brute_knn(&points, &points[i], k_in - 1, Some(i));
            prop_assert_eq!(&row[1..], expected.as_slice());
        }
        if points.len() > 1 {
            let k_ex = k.min(points.len() - 1);
            let exc = knn_self(&points, k_ex, SelfMatch::Exclude).unwrap();
            for (i, row) in exc.rows().enumerate() {
                let expected = brute_knn(&points, &points[i], k_ex, Some(i));
                prop_assert_eq!(row, expected.as_slice());
            }
        }
    }

    #[test]
    fn ball_query_matches_a_linear_scan(points in cloud(300), radius in 0.005f32..0.5, m in 1usize..40) {
        let centres: Vec<Point3<f32>> = points.iter().step_by(7).copied().collect();
        let bq = ball_query(&points, &centres, radius, m).unwrap();
        for (c, (row, &count)) in centres.iter().zip(bq.neighbours.rows().zip(&bq.counts)) {
            let hits: Vec<usize> = (0..points.len())
                .filter(|&j| d2(c, &points[j]) < radius * radius)
                .take(m)
                .collect();
            prop_assert_eq!(count, hits.len());
            prop_assert!(count >= 1, "a centre from the cloud finds itself");
            prop_assert_eq!(&row[..count], hits.as_slice());
            prop_assert!(row[count..].iter().all(|&j| j == hits[0]));
        }
    }

    #[test]
    fn interpolation_rows_are_convex(known in random_cloud(100), queries in random_cloud(30), k in 1usize..4) {
        let k = k.min(known.len());
        let w = interpolation_weights(&known, &queries, k).unwrap();
        for row in w.weights.chunks_exact(k) {
            prop_assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            prop_assert!(row.iter().all(|&x| (0.0..=1.0).contains(&x)));
            prop_assert!(row.windows(2).all(|p| p[0] >= p[1] - 1e-6), "nearest gets most: {:?}", row);
        }
    }

    #[test]
    fn fps_is_distinct_deterministic_and_farthest_first(points in cloud(300), n in 0usize..64, seed in any::<u64>()) {
        let n = n.min(points.len());
        let idx = farthest_point_sampling(&points, n, seed).unwrap();
        prop_assert_eq!(idx.len(), n);
        let mut seen = std::collections::HashSet::new();
        prop_assert!(idx.iter().all(|&i| i < points.len() && seen.insert(i)));
        prop_assert_eq!(&idx, &farthest_point_sampling(&points, n, seed).unwrap());
        // Each pick is at the largest distance from the chosen set among the unchosen points.
        for t in 1..n {
            let dist_to_set = |j: usize| idx[..t].iter().map(|&c| d2(&points[j], &points[c])).fold(f32::INFINITY, f32::min);
            let best = (0..points.len()).filter(|j| !idx[..t].contains(j)).map(dist_to_set).fold(f32::NEG_INFINITY, f32::max);
            prop_assert_eq!(dist_to_set(idx[t]), best);
        }
    }
}
