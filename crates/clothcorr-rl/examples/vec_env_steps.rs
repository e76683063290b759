//! Steps per second of [`VecEnv`]: `ENVS` environments (default 1) stepped `STEPS` times
//! (default 20) with the same two alternating corner-to-centre pick-and-places, each step
//! followed by HAC-Cloth's observation (400 points, the true flow), as
//! `python/benchmarks/bench_env.py` steps `clothcorr.VectorEnv`; prints one line of JSON.
//!
//! ```sh
//! cargo run --release -p clothcorr-rl --example vec_env_steps -- 2 20
//! ```

use std::time::Instant;

use clothcorr_policies::hac::{HacInput, HacObserver, OBSERVED_POINTS};
use clothcorr_rl::{EnvConfig, VecEnv};
use clothcorr_sim::PickPlace;
use nalgebra::Point3;

/// Step `t`'s action: a corner to the centre, the opposite corner on odd steps.
pub fn action(t: usize) -> PickPlace {
    let c = if t.is_multiple_of(2) { 0.14 } else { -0.14 };
    PickPlace::one_arm(Point3::new(c, c, 0.0), Point3::new(0.0, 0.0, 0.0))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let envs: usize = args.next().map_or(Ok(1), |a| a.parse())?;
    let steps: usize = args.next().map_or(Ok(20), |a| a.parse())?;
    // A horizon past the run: no reset inside the timed loop.
    let config = EnvConfig { horizon: steps + 1, ..EnvConfig::default() };
    let mut vec = VecEnv::new(&config, envs)?;
    let seeds: Vec<u64> = (0..envs as u64).collect();
    vec.reset(&seeds)?;
    let observer = HacObserver::new(HacInput::Gt, OBSERVED_POINTS, None)?;
    vec.observe(&observer, 0)?;
    let t0 = Instant::now();
    for t in 0..steps {
        vec.step(&vec![action(t); envs])?;
        vec.observe(&observer, t as u64)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "{{\"envs\": {envs}, \"steps\": {steps}, \"wall_s\": {wall:.4}, \"env_steps_per_s\": {:.3}, \"threads\": {}}}",
        (envs * steps) as f64 / wall,
        rayon::current_num_threads()
    );
    Ok(())
}
