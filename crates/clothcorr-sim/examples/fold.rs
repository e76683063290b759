//! Ten 48 × 48 corner-to-opposite-corner folds, for profiling:
//! `perf stat -e task-clock ./target/release/examples/fold`. Parameters can be overridden
//! with JSON in `SIM`, e.g. `SIM='{"substeps":8}'`, and the number of folds with `FOLDS`.

use clothcorr_sim::{ClothSim, PickPlace, SimParams, TowelParams};
use nalgebra::Point3;

fn main() {
    let json = std::env::var("SIM").unwrap_or_else(|_| "{}".into());
    let params: SimParams = serde_json::from_str(&json).expect("SIM must be SimParams JSON");
    let start = ClothSim::flat(&TowelParams::default(), params).expect("valid parameters");
    let fold = PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), Point3::new(0.147, 0.147, 0.0));
    let mut steps = 0;
    let folds: usize = std::env::var("FOLDS").ok().and_then(|s| s.parse().ok()).unwrap_or(10);
    for _ in 0..folds {
        let mut sim = start.clone();
        steps += sim.pick_place(&fold).expect("in-workspace action").steps_simulated;
    }
    println!("{folds} folds, {steps} steps simulated");
}
