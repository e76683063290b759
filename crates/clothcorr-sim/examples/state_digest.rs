//! Digests (FNV-1a over the bits of positions and velocities) of the final states of a few
//! scenes: the corner fold, the two-arm half fold, crumples and a fold of a crumpled towel, with
//! and without self-collision. Same digests before and after a change: bit-identical results.
//! `cargo run --release -p clothcorr-sim --example state_digest`. Parameters can be overridden
//! with JSON in `SIM`, e.g. `SIM='{"collision_skin":0.012}'` (self-collision is set per scene).

use clothcorr_sim::{Arm, ClothSim, ClothState, PickPlace, SimParams, TowelParams, scene};
use nalgebra::Point3;

fn digest(state: &ClothState) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let coords = state.positions.iter().map(|p| p.coords).chain(state.velocities.iter().copied());
    for v in coords {
        for c in v.iter() {
            for b in c.to_bits().to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

fn main() -> Result<(), clothcorr_sim::SimError> {
    let json = std::env::var("SIM").unwrap_or_else(|_| "{}".into());
    let base: SimParams = serde_json::from_str(&json).expect("SIM must be SimParams JSON");
    let towel = TowelParams::default();
    let p = |x: f32, y: f32| Point3::new(x, y, 0.0);
    let corner = PickPlace::one_arm(p(-0.15, -0.15), p(0.15, 0.15));
    let half = PickPlace::two_arms(
        Arm { pick: p(-0.15, -0.15), place: p(-0.15, 0.15) },
        Arm { pick: p(0.15, -0.15), place: p(0.15, 0.15) },
    );
    for self_collision in [true, false] {
        let params = SimParams { self_collision, ..base.clone() };
        for (name, action) in [("corner fold", &corner), ("half fold", &half)] {
            let mut sim = ClothSim::flat(&towel, params.clone())?;
            let r = sim.pick_place(action)?;
            println!(
                "{name:<24} self_collision={self_collision:<5} {:016x} ({} steps, {} rebuilds)",
                digest(&sim.state()),
                r.steps_simulated,
                sim.counters().pair_list_rebuilds
            );
        }
    }
    let params = base;
    let crumpled = scene::crumple(&towel, &params, 1)?;
    println!("{:<24} {:016x}", "crumple seed 1", digest(&crumpled));
    let mut sim = ClothSim::new(towel.mesh()?, towel.mass, params.clone(), &crumpled)?;
    sim.pick_place(&PickPlace::one_arm(p(0.0, 0.0), p(0.1, -0.05)))?;
    println!("{:<24} {:016x}", "crumple 1 then fold", digest(&sim.state()));
    let small = TowelParams { rows: 30, cols: 40, ..towel };
    println!(
        "{:<24} {:016x}",
        "crumple 30x40 seed 2",
        digest(&scene::crumple(&small, &params, 2)?)
    );
    Ok(())
}
