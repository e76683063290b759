//! TD3's hybrid update: the target and the actor's objective against hand computations, a toy
//! task with one right pick that the update learns in seconds, and the replay buffer's round
//! trip.

use clothcorr_nets::models::{HacMapConfig, PointNet2Config};
use clothcorr_policies::hac::HacObservation;
use clothcorr_rl::{ReplayBuffer, Td3, Td3Config, Transition, hybrid_target, hybrid_value};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn hybrid_target_matches_a_hand_computation() {
    // q = min(q1, q2) = [0, 1]; softmax([0, 10]) = [1, e^10] / (1 + e^10).
    let q1 = vec![vec![0.0, 1.0], vec![2.0, 2.0]];
    let q2 = vec![vec![0.5, 2.0], vec![3.0, 2.0]];
    let e = 10f32.exp();
    let v0 = e / (1.0 + e);
    let y = hybrid_target(&q1, &q2, &[0.5, -1.0], &[false, true], 0.9, 0.1);
    assert!((y[0] - (0.5 + 0.9 * v0)).abs() < 1e-6, "{y:?}");
    // A terminal transition does not bootstrap.
    assert_eq!(y[1], -1.0);
    // Equal values: the weighted sum is that value, whatever the temperature.
    assert!((hybrid_value(&[2.0, 2.0, 2.0], &[2.0, 2.0, 2.0], 0.01) - 2.0).abs() < 1e-6);
    // The actor's objective Σ softmax(Q/T)·Q is the same expression on one head.
    let q = [1.0f32, 3.0, 2.0];
    let w: Vec<f32> = q.iter().map(|v| (v / 0.5f32).exp()).collect();
    let z: f32 = w.iter().sum();
    let hand: f32 = q.iter().zip(&w).map(|(q, w)| q * w / z).sum();
    assert!((hybrid_value(&q, &q, 0.5) - hand).abs() < 1e-6);
}

fn toy_obs(rng: &mut ChaCha8Rng, n: usize) -> (HacObservation, usize) {
    let target = rng.random_range(0..n);
    let positions: Vec<Point3<f32>> = (0..n)
        .map(|_| Point3::new(rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15), 0.0))
        .collect();
    let features = positions
        .iter()
        .enumerate()
        .flat_map(|(i, p)| [p.x, p.y, p.z, f32::from(u8::from(i == target)), 0.0, 0.0])
        .collect();
    (HacObservation { positions, features, pickable: n, channels: 6 }, target)
}

fn toy_nets() -> HacMapConfig {
    HacMapConfig::new().with_head_hidden(vec![64, 64]).with_backbone(
        PointNet2Config::new()
            .with_radii([0.08, 0.16])
            .with_group_size(8)
            .with_ratios([0.5, 0.5])
            .with_width_divisor(8)
            .with_batch_norm(false),
    )
}

#[test]
fn the_update_learns_the_right_pick_of_a_toy_task() {
    // One-step episodes: reward 1 for picking the flagged point with a motion near
    // (0.5, 0, 0), less the motion's distance from it; anything else 0.
    let n = 24;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut replay = ReplayBuffer::new(4096).unwrap();
    for k in 0..512 {
        let (obs, target) = toy_obs(&mut rng, n);
        let pick = if k % 2 == 0 { target } else { rng.random_range(0..n) };
        let motion = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0];
        let d = ((motion[0] - 0.5f32).powi(2) + motion[1].powi(2)).sqrt();
        let reward = if pick == target { 1.0 - d } else { 0.0 };
        let next = obs.clone();
        replay
            .push(Transition { obs, pick, motion, reward, done: true, next, demo: false })
            .unwrap();
    }
    let config = Td3Config { actor_lr: 1e-3, critic_lr: 1e-3, ..Td3Config::default() };
    let mut agent = Td3::new(config, toy_nets(), 5).unwrap();
    let mut sample_rng = ChaCha8Rng::seed_from_u64(9);
    for u in 0..300u64 {
        let batch = replay.sample(16, &mut sample_rng);
        agent.update(&batch, u).unwrap();
    }
    let nets = agent.nets();
    let device = burn::tensor::Device::default();
    let mut test_rng = ChaCha8Rng::seed_from_u64(77);
    let (mut right, mut motion_x) = (0, 0.0);
    let trials = 20;
    for _ in 0..trials {
        let (obs, target) = toy_obs(&mut test_rng, n);
        let g = nets.greedy(&obs, &device).unwrap();
        right += usize::from(g.point == target);
        motion_x += g.motions[target][0];
    }
    // Chance is 1 in 24.
    assert!(right >= 15, "picked the flagged point {right} times of {trials}");
    assert!(
        motion_x / trials as f32 > 0.2,
        "mean x motion at the flag {}",
        motion_x / trials as f32
    );
}

#[test]
fn the_replay_buffer_round_trips_and_refuses_bad_files() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut replay = ReplayBuffer::new(3).unwrap();
    for k in 0..5 {
        let (obs, _) = toy_obs(&mut rng, 10);
        let (next, _) = toy_obs(&mut rng, 10);
        let t = Transition {
            obs,
            pick: k,
            motion: [0.1, -0.2, 0.3],
            reward: k as f32,
            done: k == 2,
            next,
            demo: k % 2 == 0,
        };
        replay.push(t).unwrap();
    }
    assert_eq!(replay.len(), 3);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("replay.npz");
    replay.save(&path).unwrap();
    let back = ReplayBuffer::load(&path).unwrap();
    assert_eq!(back, replay);
    // A transition of another shape is refused.
    let (small, _) = toy_obs(&mut rng, 4);
    let t = Transition {
        obs: small.clone(),
        pick: 0,
        motion: [0.0; 3],
        reward: 0.0,
        done: false,
        next: small,
        demo: false,
    };
    assert!(replay.push(t).is_err());
    std::fs::write(&path, b"not an archive").unwrap();
    let err = ReplayBuffer::load(&path).unwrap_err().to_string();
    assert!(err.contains("replay.npz") && err.contains("npz"), "{err}");
    assert!(ReplayBuffer::new(0).is_err());
}

#[test]
fn a_saved_and_loaded_agent_updates_as_the_original() {
    let n = 24;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut replay = ReplayBuffer::new(64).unwrap();
    for k in 0..32 {
        let (obs, target) = toy_obs(&mut rng, n);
        let (next, _) = toy_obs(&mut rng, n);
        let reward = if k % 3 == 0 { 1.0 } else { 0.0 };
        let t = Transition {
            obs,
            pick: target,
            motion: [0.3, 0.1, 0.0],
            reward,
            done: false,
            next,
            demo: k % 2 == 0,
        };
        replay.push(t).unwrap();
    }
    let config = Td3Config { bc_weight: 1.0, ..Td3Config::default() };
    let mut a = Td3::new(config.clone(), toy_nets(), 5).unwrap();
    let batch = |u: u64| replay.sample(8, &mut ChaCha8Rng::seed_from_u64(u));
    a.clone_step(&batch(100), 1).unwrap();
    a.update(&batch(0), 0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    a.save(dir.path()).unwrap();
    let mut b = Td3::load(dir.path(), config, toy_nets(), a.updates).unwrap();
    // The optimisers' moments and the networks' weights come back: the updates agree. (The
    // batch norms' running statistics of the online networks need not: the trainer continues
    // from the checkpoint it has just written, so that a resumed run and an uninterrupted one
    // see the same.)
    for u in 1..6 {
        let sa = a.update(&batch(u), u).unwrap();
        let sb = b.update(&batch(u), u).unwrap();
        assert_eq!(sa, sb, "update {u}");
    }
}
