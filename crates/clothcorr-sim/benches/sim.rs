//! Criterion benchmarks of the simulator's hot paths: one step of the resting and of the
//! carried towel, and the whole corner-to-opposite-corner pick-and-place.

use clothcorr_sim::{ClothSim, PickPlace, SimParams, TowelParams};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;

fn corner_fold() -> PickPlace {
    PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), Point3::new(0.147, 0.147, 0.0))
}

fn bench(c: &mut Criterion) {
    let towel = TowelParams::default();
    let flat = ClothSim::flat(&towel, SimParams::default()).unwrap();

    c.bench_function("step/48x48 resting", |b| {
        let mut sim = flat.clone();
        b.iter(|| sim.step())
    });

    c.bench_function("step/48x48 carried corner", |b| {
        let mut sim = flat.clone();
        let corner = sim.state().positions[0];
        sim.set_picker_position(0, Point3::new(corner.x, corner.y, 0.0)).unwrap();
        sim.grasp(0).unwrap();
        let mut z = 0.0f32;
        b.iter(|| {
            // Lift and lower between 0 and 0.075 m so the towel keeps moving.
            z = if z >= 0.075 { 0.0 } else { z + 0.005 };
            sim.move_picker(0, Point3::new(corner.x, corner.y, z)).unwrap();
            sim.step()
        })
    });

    let mut group = c.benchmark_group("pick_place");
    group.sample_size(20);
    for (name, self_collision) in [("corner fold", true), ("corner fold, no self-collision", false)]
    {
        let params = SimParams { self_collision, ..SimParams::default() };
        let start = ClothSim::flat(&towel, params).unwrap();
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut sim = start.clone();
                sim.pick_place(&corner_fold()).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
