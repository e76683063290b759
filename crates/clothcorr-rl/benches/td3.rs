//! HAC-Cloth's hot paths, in ms, median of `BENCH_REPS` (default 5) calls after a warm-up:
//! one TD3 update (critic and actor backward, Adam steps, Polyak) at 400 points for batch
//! sizes and backbone widths, the host-side PointNet++ index of a batch, and one environment
//! step (observe + pick-and-place).
//!
//! `cargo bench -p clothcorr-rl --bench td3 [-- FILTER]`; the same update in PyTorch:
//! `scripts/reference/bench_hac_torch.py`.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use clothcorr_nets::models::{HacMapConfig, PointNet2Config};
use clothcorr_policies::hac::{ActionMap, HacInput, HacObserver, batch_inputs};
use clothcorr_rl::{ClothEnv, EnvConfig, Td3, Td3Config, Transition};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn reps() -> usize {
    std::env::var("BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(5)
}

fn median_ms(mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps())
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-')).unwrap_or_default();
    let want = |name: &str| name.contains(&filter);
    // Real observations: the camera's view of towels folded by the environment.
    let observer = HacObserver::new(HacInput::Gt, 400, None).expect("observer");
    let mut env = ClothEnv::new(EnvConfig::default()).expect("env");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut transitions = Vec::new();
    for k in 0..16u64 {
        env.reset(k).expect("reset");
        let obs = env.observe(&observer, 0).expect("observe");
        transitions.push(Transition {
            pick: rng.random_range(0..obs.pickable),
            motion: [0.2, -0.1, 0.0],
            reward: rng.random(),
            done: false,
            next: obs.clone(),
            obs,
            demo: false,
        });
    }
    for divisor in [1usize, 2, 4] {
        let nets = HacMapConfig::new().with_backbone(
            PointNet2Config::new().with_width_divisor(divisor).with_batch_norm(false),
        );
        for batch in [16usize, 32, 64] {
            let name = format!("hac-update/d{divisor}/b{batch}");
            if !want(&name) {
                continue;
            }
            let mut agent =
                Td3::new(Td3Config { policy_delay: 1, ..Td3Config::default() }, nets.clone(), 0)
                    .expect("agent");
            let batch_t: Vec<&Transition> =
                (0..batch).map(|k| &transitions[k % transitions.len()]).collect();
            let mut seed = 0;
            let ms = median_ms(|| {
                seed += 1;
                agent.update(&batch_t, seed).expect("update");
            });
            println!("{name:<32} {ms:9.1} ms   (critic + actor + Polyak)");
        }
        let name = format!("hac-index/d{divisor}/b16");
        if want(&name) && divisor == 1 {
            let obs: Vec<_> = transitions.iter().map(|t| &t.obs).collect();
            let device = burn::tensor::Device::default();
            let ms = median_ms(|| {
                batch_inputs(&nets, &obs, 0, &device).expect("index");
            });
            println!("{:<32} {ms:9.1} ms   (FPS, ball query, 3-NN on the host)", "hac-index/b16");
        }
    }
    if want("env-step") {
        let map = ActionMap::for_towel(0.29375);
        let mut k = 100;
        let ms = median_ms(|| {
            env.reset(k).expect("reset");
            k += 1;
            let obs = env.observe(&observer, 0).expect("observe");
            let a =
                map.pick_place(obs.positions[0], [0.3, 0.2, 0.0], env.params()).expect("action");
            env.step(&a).expect("step");
        });
        let reset = median_ms(|| {
            env.reset(k).expect("reset");
            k += 1;
        });
        println!(
            "{:<32} {:9.1} ms   (observe + pick-and-place; reset {reset:.1} ms apart)",
            "env-step",
            ms - reset
        );
    }
}
