//! `VecEnv` steps its environments in parallel on rayon; each environment's simulation runs on
//! one thread, so pools of one and two threads must give the same bits.

use clothcorr_rl::{EnvConfig, VecEnv};
use clothcorr_sim::PickPlace;
use nalgebra::Point3;

fn bits(env: &VecEnv) -> Vec<Vec<u32>> {
    env.envs
        .iter()
        .map(|e| {
            let s = e.state();
            let p = s.positions.iter().flat_map(|p| p.coords.iter().map(|c| c.to_bits()));
            let v = s.velocities.iter().flat_map(|v| v.iter().map(|c| c.to_bits()));
            p.chain(v).collect()
        })
        .collect()
}

fn run(threads: usize) -> (Vec<Vec<u32>>, Vec<u32>) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut env = VecEnv::new(&EnvConfig::default(), 3).unwrap();
        env.reset(&[11, 12, 13]).unwrap();
        let actions: Vec<PickPlace> = [(-0.14f32, 0.1f32), (0.14, -0.1), (0.0, 0.14)]
            .iter()
            .map(|&(x, y)| PickPlace::one_arm(Point3::new(x, y, 0.0), Point3::new(-x, -y, 0.0)))
            .collect();
        let out = env.step(&actions).unwrap();
        (bits(&env), out.iter().map(|o| o.distance_mm.to_bits()).collect())
    })
}

#[test]
fn vec_env_gives_the_same_bits_on_one_and_two_threads() {
    let one = run(1);
    assert_eq!(one, run(2));
    // The three environments differ (their seeds do), so the comparison means something.
    assert_ne!(one.0[0], one.0[1]);
}
