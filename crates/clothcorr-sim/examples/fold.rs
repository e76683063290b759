//! Ten 48 × 48 corner-to-opposite-corner folds, for profiling:
//! `perf stat -e task-clock ./target/release/examples/fold`. Parameters can be overridden
//! with JSON in `SIM`, e.g. `SIM='{"substeps":8}'`.

use clothcorr_sim::{ClothSim, PickPlace, SimParams, TowelParams};
use nalgebra::Point3;

fn main() {
    let json = std::env::var("SIM").unwrap_or_else(|_| "{}".into());
    let params: SimParams = serde_json::from_str(&json).expect("SIM must be SimParams JSON");
    let start = ClothSim::flat(&TowelParams::default(), params).expect("valid parameters");
    let fold = PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), Point3::new(0.147, 0.147, 0.0));
    let mut steps = 0;
    for _ in 0..10 {
        let mut sim = start.clone();
        steps += sim.pick_place(&fold).expect("in-workspace action").steps_simulated;
    }
    println!("10 folds, {steps} steps simulated");
}
