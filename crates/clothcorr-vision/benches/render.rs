//! Depth rendering and observation speed on the 48 × 48 towel.
//! `cargo bench -p clothcorr-vision --bench render`

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_vision::{
    DepthImage, DepthRenderer, ObserveOptions, PinholeCamera, covered_area, observe, render_rgb,
};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn folded_towel() -> (ClothMesh, ClothState) {
    let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
    let mut state = ClothState::flat(&mesh, 0.00625);
    // Half fold by hand: rows past the middle mirrored over it, two radii higher.
    for i in 24..48 {
        for j in 0..48 {
            let mirror = state.positions[(47 - i) * 48 + j];
            state.positions[i * 48 + j] = mirror + nalgebra::Vector3::new(0.0, 0.0, 0.0125);
        }
    }
    (mesh, state)
}

/// Minimum and median of 2000 single renders: on a shared machine the minimum is the figure
/// least disturbed by other processes, criterion's median the typical one.
fn print_min_and_median(mesh: &ClothMesh, state: &ClothState) {
    let cam = PinholeCamera::fabricflownet();
    let mut img = DepthImage::new(200, 200);
    let mut renderer = DepthRenderer::new();
    let mut times: Vec<f64> = (0..2000)
        .map(|_| {
            let t = std::time::Instant::now();
            renderer.render_into(&cam, mesh, black_box(state), &mut img).unwrap();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(f64::total_cmp);
    println!(
        "depth 200x200 48x48 folded, 2000 renders: min {:.0} us, median {:.0} us",
        times[0], times[1000]
    );
}

fn bench(c: &mut Criterion) {
    let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
    let flat = ClothState::flat(&mesh, 0.00625);
    let (_, folded) = folded_towel();
    print_min_and_median(&mesh, &folded);
    let mut renderer = DepthRenderer::new();
    for (name, size) in [("200", 200), ("720", 720)] {
        let cam = PinholeCamera::fabricflownet().with_resolution(size, size).unwrap();
        let mut img = DepthImage::new(size, size);
        for (state_name, state) in [("flat", &flat), ("folded", &folded)] {
            c.bench_function(&format!("depth {name}x{name} 48x48 {state_name}"), |b| {
                b.iter(|| renderer.render_into(&cam, &mesh, black_box(state), &mut img).unwrap())
            });
        }
    }
    let cam = PinholeCamera::fabricflownet();
    let opts = ObserveOptions { n: Some(400), ..Default::default() };
    c.bench_function("observe 200x200 pixels n=400", |b| {
        b.iter(|| observe(&cam, &mesh, black_box(&folded), &opts).unwrap())
    });
    c.bench_function("covered_area 48x48", |b| {
        b.iter(|| covered_area(black_box(&folded.positions), 0.00625).unwrap())
    });
    c.bench_function("render_rgb 200x200", |b| {
        b.iter(|| render_rgb(&cam, &mesh, black_box(&folded)).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
