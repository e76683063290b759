//! Hot paths of clothcorr-geom at the sizes the methods use:
//! `cargo bench -p clothcorr-geom --bench geom`.

use std::hint::black_box;

use clothcorr_geom::{
    IcpConfig, RansacConfig, SelfMatch, ball_query, farthest_point_sampling, fit_rigid,
    icp_rigid_parts, interpolation_weights, knn_self, ransac_rigid_from_flow,
    ransac_rigid_planar_from_flow,
};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A crumpled-looking cloud: random points in a 30 cm square, up to 3 cm high.
fn cloud(n: usize, seed: u64) -> Vec<Point3<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.15..0.15),
                rng.random_range(0.0..0.03),
            )
        })
        .collect()
}

/// The 48 × 48 towel (2304 particles) on the table.
fn towel() -> Vec<Point3<f32>> {
    (0..48 * 48)
        .map(|k| Point3::new((k / 48) as f32 * 0.00625, (k % 48) as f32 * 0.00625, 0.0))
        .collect()
}

fn benches(c: &mut Criterion) {
    let pts2000 = cloud(2000, 1);
    c.bench_function("knn_self k=20 (self included), 2000 points", |b| {
        b.iter(|| knn_self(black_box(&pts2000), 20, SelfMatch::Include).unwrap())
    });
    let flat = towel();
    c.bench_function("knn_self k=20 (self included), flat 48x48 grid (ties)", |b| {
        b.iter(|| knn_self(black_box(&flat), 20, SelfMatch::Include).unwrap())
    });
    let pts2304 = cloud(2304, 2);
    c.bench_function("farthest_point_sampling 2304 -> 400", |b| {
        b.iter(|| farthest_point_sampling(black_box(&pts2304), 400, 7).unwrap())
    });
    // HAC-Cloth's first set abstraction: 400 points, ratio 0.2 (80 centres), 64 neighbours. Its
    // r = 0.2 would cover most of a 30 cm towel and stop each scan after 64 points; 5 cm makes
    // the scan read most of the cloud, the slower case.
    let pts400 = cloud(400, 3);
    let centres: Vec<Point3<f32>> =
        farthest_point_sampling(&pts400, 80, 0).unwrap().into_iter().map(|i| pts400[i]).collect();
    c.bench_function("ball_query 80 centres, 400 points, r=0.05, 64", |b| {
        b.iter(|| ball_query(black_box(&pts400), black_box(&centres), 0.05, 64).unwrap())
    });
    c.bench_function("interpolation_weights k=3, 80 -> 400", |b| {
        b.iter(|| interpolation_weights(black_box(&centres), black_box(&pts400), 3).unwrap())
    });
    let goal_from_obs = Isometry3::new(Vector3::new(0.05, -0.1, 0.0), Vector3::z() * 2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let flow: Vec<Vector3<f32>> = flat
        .iter()
        .map(|p| {
            if rng.random_bool(0.5) {
                goal_from_obs * p - p
            } else {
                Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), 0.0)
            }
        })
        .collect();
    let cfg = RansacConfig { iterations: 100, inlier_threshold: 0.01, seed: 0 };
    c.bench_function("ransac_rigid_from_flow 2304 points, m=100", |b| {
        b.iter(|| ransac_rigid_from_flow(black_box(&flat), black_box(&flow), &cfg).unwrap())
    });
    c.bench_function("ransac_rigid_planar_from_flow 2304 points, m=100", |b| {
        b.iter(|| ransac_rigid_planar_from_flow(black_box(&flat), black_box(&flow), &cfg).unwrap())
    });
    let target: Vec<Point3<f32>> = flat.iter().map(|p| goal_from_obs * p).collect();
    c.bench_function("fit_rigid (Kabsch) 2304 points", |b| {
        b.iter(|| fit_rigid(black_box(&flat), black_box(&target), None).unwrap())
    });
    // FFAN's `refine=parts` on a half fold: 1152 particles flipped over onto the other half,
    // started 1 cm and 3° off.
    let half: Vec<Point3<f32>> = flat.iter().copied().filter(|p| p.x < 0.149).collect();
    let flip =
        Isometry3::new(Vector3::new(0.29375, 0.0, 0.005), Vector3::y() * std::f32::consts::PI);
    let landed: Vec<Point3<f32>> = half.iter().map(|p| flip * p).collect();
    let start = Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::z() * 0.05) * flip;
    c.bench_function("icp_rigid_parts one half-fold flap, 1152 points, 100 rounds", |b| {
        b.iter(|| {
            icp_rigid_parts(
                &[black_box(&half)],
                &[start],
                black_box(&landed),
                &IcpConfig::default(),
            )
            .unwrap()
        })
    });
}

criterion_group!(geom, benches);
criterion_main!(geom);
