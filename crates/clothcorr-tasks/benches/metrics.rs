//! The metrics of one episode end on the 48 × 48 towel: eval measures every case with them.
//! `cargo bench -p clothcorr-tasks --bench metrics`

use clothcorr_sim::{ClothMesh, ClothState, scene};
use clothcorr_tasks::{
    EpisodeMetrics, particle_distance_aligned_mm, particle_distance_mm, particle_distance_sym_mm,
};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use std::hint::black_box;

fn metrics(c: &mut Criterion) {
    let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
    let goal = ClothState::flat(&mesh, 0.0025);
    let achieved =
        scene::translate(&scene::rotate_about_z(&goal, 0.3), Vector3::new(0.02, 0.01, 0.0));
    c.bench_function("particle_distance_mm 48x48", |b| {
        b.iter(|| particle_distance_mm(&mesh, black_box(&achieved), &goal).unwrap())
    });
    c.bench_function("particle_distance_sym_mm 48x48 (8 symmetries)", |b| {
        b.iter(|| particle_distance_sym_mm(&mesh, black_box(&achieved), &goal).unwrap())
    });
    c.bench_function("particle_distance_aligned_mm 48x48", |b| {
        b.iter(|| particle_distance_aligned_mm(&mesh, black_box(&achieved), &goal).unwrap())
    });
    c.bench_function("EpisodeMetrics::measure 48x48", |b| {
        b.iter(|| EpisodeMetrics::measure(&mesh, &goal, black_box(&achieved), &goal).unwrap())
    });
}

criterion_group!(benches, metrics);
criterion_main!(benches);
