//! Digests (FNV-1a over the bits of positions and velocities) of the final states of a few
//! scenes: the corner fold, the two-arm half fold, crumples and a fold of a crumpled towel, with
//! and without self-collision. Same digests before and after a change: bit-identical results.
//! `cargo run --release -p clothcorr-sim --example state_digest`. Parameters can be overridden
//! with JSON in `SIM`, e.g. `SIM='{"collision_skin":0.012}'` (self-collision is set per scene).

use clothcorr_sim::{Arm, ClothSim, PickPlace, SimParams, TowelParams, scene};
use nalgebra::Point3;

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
                clothcorr_sim::soak::state_hash(&sim.state()),
                r.steps_simulated,
                sim.counters().pair_list_rebuilds
            );
        }
    }
    let params = base;
    let crumpled = scene::crumple(&towel, &params, 1)?;
    println!("{:<24} {:016x}", "crumple seed 1", clothcorr_sim::soak::state_hash(&crumpled));
    let mut sim = ClothSim::new(towel.mesh()?, towel.mass, params.clone(), &crumpled)?;
    sim.pick_place(&PickPlace::one_arm(p(0.0, 0.0), p(0.1, -0.05)))?;
    println!(
        "{:<24} {:016x}",
        "crumple 1 then fold",
        clothcorr_sim::soak::state_hash(&sim.state())
    );
    let small = TowelParams { rows: 30, cols: 40, ..towel };
    println!(
        "{:<24} {:016x}",
        "crumple 30x40 seed 2",
        clothcorr_sim::soak::state_hash(&scene::crumple(&small, &params, 2)?)
    );
    Ok(())
}
