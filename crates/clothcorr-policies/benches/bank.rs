//! The pick bank's decision (`ffan:picks=bank`) on a `fold-aligned` goal with the shipped bank:
//! the descriptor scan of the 65 536 example copies, the shape re-ranking of the shortlist, and
//! the vote. The flow is the true one here; the flow nets' forward passes are benchmarked in
//! `clothcorr-nets`. `cargo bench -p clothcorr-policies --bench bank`

use std::hint::black_box;
use std::path::Path;

use clothcorr_policies::ffan::bank::BankPicks;
use clothcorr_tasks::load_or_generate;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;

fn bank(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (suite, _) = load_or_generate(&root.join("data/suites"), "fold-aligned").unwrap();
    let case = &suite.cases[0];
    let (obs, goal) = (&case.start.positions, &case.goal.positions);
    let flow: Vec<Vector3<f32>> = obs.iter().zip(goal).map(|(o, g)| g - o).collect();
    let mut picks = BankPicks::load(&BankPicks::path(&root.join("models"))).unwrap();
    // The first decision also lays out the symmetric copies; time the ones after it.
    picks.choose(obs, &flow, goal, &suite.mesh).unwrap();
    c.bench_function("BankPicks::choose, shipped bank, shortlist 4096", |b| {
        b.iter(|| picks.choose(black_box(obs), &flow, goal, &suite.mesh).unwrap())
    });
    picks.turn_search = true;
    c.bench_function("BankPicks::choose, bank-turn=on", |b| {
        b.iter(|| picks.choose(black_box(obs), &flow, goal, &suite.mesh).unwrap())
    });
    picks.turn_search = false;
    picks.shape_weight = 0.0;
    c.bench_function("BankPicks::choose, descriptors only", |b| {
        b.iter(|| picks.choose(black_box(obs), &flow, goal, &suite.mesh).unwrap())
    });
    c.bench_function("BankPicks::load + first choose (the copies laid out)", |b| {
        b.iter(|| {
            let mut p = BankPicks::load(&BankPicks::path(&root.join("models"))).unwrap();
            p.choose(obs, &flow, goal, &suite.mesh).unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bank
}
criterion_main!(benches);
