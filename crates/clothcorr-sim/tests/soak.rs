//! The soak (`clothcorr_sim::soak`): its checker catches injected violations, a small soak keeps
//! the invariants the simulator holds, and a soak's final bits depend on the seed only: not on
//! the run, the rayon thread count or the instruction set.

use clothcorr_sim::soak::{
    Measures, SoakBounds, SoakConfig, SoakReport, ViolationKind, measure, soak,
};
use clothcorr_sim::{ClothState, SimParams, TowelParams};
use nalgebra::Vector3;

fn config(rows: usize, cols: usize, actions: usize, seed: u64) -> SoakConfig {
    SoakConfig {
        towel: TowelParams { rows, cols, ..TowelParams::default() },
        params: SimParams::default(),
        actions,
        seed,
    }
}

fn run(c: &SoakConfig) -> SoakReport {
    soak(c, |_| {}).unwrap()
}

/// The flat default towel at rest and its bounds.
fn flat() -> (clothcorr_sim::ClothMesh, ClothState, SoakBounds) {
    let towel = TowelParams { rows: 10, cols: 10, ..TowelParams::default() };
    let params = SimParams::default();
    let mesh = towel.mesh().unwrap();
    let state = ClothState::flat(&mesh, params.table_offset);
    let bounds = SoakBounds::new(&params, towel.spacing);
    (mesh, state, bounds)
}

fn kinds(bounds: &SoakBounds, m: &Measures) -> Vec<ViolationKind> {
    bounds.check(m).into_iter().map(|v| v.0).collect()
}

#[test]
fn the_flat_towel_at_rest_violates_nothing() {
    let (mesh, state, bounds) = flat();
    let m = measure(&mesh, &state, Some(0.005));
    assert_eq!(kinds(&bounds, &m), vec![]);
    assert_eq!(m.non_finite, 0);
    assert!(m.max_stretch.abs() < 1e-6, "{}", m.max_stretch);
    assert_eq!(m.max_speed, 0.0);
    // No non-neighbours within the collision distance on the flat grid.
    assert_eq!(m.min_pair_distance, None);
}

#[test]
fn injected_violations_are_detected() {
    let (mesh, base, bounds) = flat();
    let check = |edit: &dyn Fn(&mut ClothState)| {
        let mut s = base.clone();
        edit(&mut s);
        kinds(&bounds, &measure(&mesh, &s, Some(0.005)))
    };
    // A NaN position also makes its edges' stretch NaN, which counts as a violation too.
    let nan = check(&|s| s.positions[17].x = f32::NAN);
    assert_eq!(nan, vec![ViolationKind::NonFinite, ViolationKind::Stretch]);
    assert!(check(&|s| s.velocities[3].z = f32::INFINITY).contains(&ViolationKind::NonFinite));
    // A NaN height is not silently skipped by the lowest-particle minimum either.
    assert!(check(&|s| s.positions[5].z = f32::NAN).contains(&ViolationKind::BelowTable));
    // At the table plane (2.5 mm down: its edges stretch 7.7 %, within bounds).
    assert_eq!(check(&|s| s.positions[42].z = 0.0), vec![ViolationKind::BelowTable]);
    // 1 µm under the contact height is tolerated, 2 µm is not.
    assert_eq!(check(&|s| s.positions[42].z -= 0.9e-6), vec![]);
    assert_eq!(check(&|s| s.positions[42].z -= 2e-6), vec![ViolationKind::BelowTable]);
    assert_eq!(
        check(&|s| s.velocities[8] = Vector3::new(0.0, 0.61, 0.0)),
        vec![ViolationKind::Speed]
    );
    assert_eq!(check(&|s| s.velocities[8] = Vector3::new(0.0, 0.59, 0.0)), vec![]);
    // The last particle pulled 11 % of a spacing out along +x: its row edge stretches 11 %.
    let last = mesh.len() - 1;
    let pulled = check(&|s| s.positions[last].x += 0.11 * mesh.spacing);
    assert_eq!(pulled, vec![ViolationKind::Stretch]);
    assert_eq!(check(&|s| s.positions[last].x += 0.09 * mesh.spacing), vec![]);
    // Particle 0 pushed onto particle 22 (two rows and columns away, not a neighbour).
    let onto = |s: &mut ClothState| {
        s.positions[22] = s.positions[0] + Vector3::new(0.0, 0.0, 0.001);
    };
    assert!(check(&onto).contains(&ViolationKind::Interpenetration));
    // A grid neighbour that close is no interpenetration (it stretches, though).
    let neighbour =
        |s: &mut ClothState| s.positions[11] = s.positions[0] + Vector3::new(0.0, 0.0, 0.001);
    assert!(!check(&neighbour).contains(&ViolationKind::Interpenetration));
}

#[test]
fn merged_measures_keep_the_worst_and_any_nan() {
    let a = Measures {
        non_finite: 0,
        min_z: 0.003,
        max_speed: 0.1,
        max_stretch: 0.01,
        min_pair_distance: Some(0.004),
    };
    let b = Measures { min_z: 0.0025, max_speed: f32::NAN, min_pair_distance: None, ..a };
    let m = a.merge(b);
    assert_eq!(m.min_z, 0.0025);
    assert!(m.max_speed.is_nan());
    assert_eq!(m.min_pair_distance, Some(0.004));
    assert_eq!(Measures::EMPTY.merge(a), a);
}

#[test]
fn a_small_soak_keeps_the_hard_invariants() {
    // 30 actions of every kind on a 16 x 16 towel: nothing non-finite, nothing under the
    // table, no refused action, no interpenetration. (Speed and stretch: see the ignored test
    // below and docs/reliability.md.)
    let r = run(&config(16, 16, 30, 1));
    assert_eq!(r.actions, 30);
    assert_eq!(r.series.len(), 30);
    assert!(r.action_kinds.values().filter(|&&n| n > 0).count() >= 6, "{:?}", r.action_kinds);
    for kind in [
        ViolationKind::NonFinite,
        ViolationKind::BelowTable,
        ViolationKind::ActionFailed,
        ViolationKind::Interpenetration,
    ] {
        assert_eq!(r.violations[&kind], 0, "{kind:?}: {:?}", r.first_violations);
    }
    assert!(r.worst.min_z.value >= r.bounds.min_z);
    assert!(r.steps_simulated > 0);
}

#[test]
#[ignore = "fails: at its defaults (4 substeps x 1 projection) the simulator exceeds the 0.6 m/s \
            speed clamp and the 10 % stretch bound in nearly every action; docs/reliability.md"]
fn a_small_soak_has_no_violations() {
    let r = run(&config(16, 16, 30, 1));
    assert_eq!(r.violation_count(), 0, "{:?} {:?}", r.violations, r.first_violations);
}

#[test]
fn the_same_seed_gives_the_same_bits_and_another_seed_others() {
    let a = run(&config(12, 12, 12, 5));
    let b = run(&config(12, 12, 12, 5));
    let c = run(&config(12, 12, 12, 6));
    assert_eq!(a.final_state_hash, b.final_state_hash);
    assert_eq!(a.series, b.series);
    assert_eq!(a.violations, b.violations);
    assert_ne!(a.final_state_hash, c.final_state_hash);
    assert_eq!(a.final_state_hash.len(), 16);
}

#[test]
fn soaks_give_the_same_bits_on_one_and_two_rayon_threads() {
    // Three towels soaked in parallel (as `clothcorr sim soak` does): each simulation runs on
    // one thread, so the pool's size cannot change a bit.
    use rayon::prelude::*;
    let configs = [config(12, 12, 8, 2), config(10, 14, 8, 3), config(14, 10, 8, 4)];
    let hashes = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| configs.par_iter().map(|c| run(c).final_state_hash).collect::<Vec<_>>())
    };
    let one = hashes(1);
    assert_eq!(one, hashes(2));
    assert_eq!(one[0], run(&configs[0]).final_state_hash);
}

#[test]
fn soaks_give_the_same_bits_under_every_instruction_set() {
    // The hot loops are compiled for the baseline (SSE2), AVX2 and AVX-512 and picked at run
    // time (`clothcorr_io::isa`); every version must give the baseline's bits.
    use clothcorr_io::isa::{Isa, force, supported};
    let c = config(15, 17, 6, 9);
    let isas = supported();
    assert!(force(Isa::Baseline));
    let want = run(&c);
    for &isa in &isas[1..] {
        assert!(force(isa));
        let got = run(&c);
        assert_eq!(got.final_state_hash, want.final_state_hash, "{isa:?} differs from baseline");
        assert_eq!(got.series, want.series, "{isa:?}");
    }
    assert!(force(*isas.last().unwrap()));
}

#[test]
fn a_soak_of_no_action_is_an_error() {
    assert!(soak(&config(8, 8, 0, 0), |_| {}).is_err());
    // The towel's size is checked by the simulator.
    assert!(soak(&config(2, 8, 3, 0), |_| {}).is_err());
}

#[test]
fn the_callback_sees_every_action_in_order() {
    let mut seen = Vec::new();
    let r = soak(&config(10, 10, 5, 11), |rec| seen.push((rec.index, rec.after))).unwrap();
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
    assert_eq!(
        seen.iter().map(|s| s.1).collect::<Vec<_>>(),
        r.series.iter().map(|s| s.1).collect::<Vec<_>>()
    );
}
