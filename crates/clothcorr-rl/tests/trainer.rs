//! The training loop: a resumed run gives the bits of an uninterrupted one, and bad settings,
//! missing weights and a policy of another input are clear errors.

use clothcorr_nets::models::{HacMapConfig, PointNet2Config};
use clothcorr_policies::hac::{HacInput, HacObserver, HacTask, hac_paths, load_hac_nets};
use clothcorr_rl::{ClothEnv, EnvConfig, HacTrainConfig, train_hac};

fn tiny(rounds: usize) -> HacTrainConfig {
    HacTrainConfig {
        task: HacTask::Fold,
        input: HacInput::Gt,
        points: 64,
        envs: 2,
        env: EnvConfig { horizon: 1, ..EnvConfig::default() },
        rounds,
        demo_rounds: 1,
        bc_updates: 2,
        learning_starts: 2,
        updates_per_step: 1,
        batch: 2,
        replay_capacity: 16,
        eval_every: 0,
        checkpoint_every: 1,
        seed: 11,
        nets: HacMapConfig::new().with_head_hidden(vec![32]).with_backbone(
            PointNet2Config::new().with_group_size(8).with_width_divisor(16).with_batch_norm(false),
        ),
        ..HacTrainConfig::default()
    }
}

#[test]
fn a_resumed_run_equals_an_uninterrupted_one() {
    let straight = tempfile::tempdir().unwrap();
    let resumed = tempfile::tempdir().unwrap();
    let a = train_hac(&tiny(3), straight.path(), &mut |_| {}).unwrap();

    let first = train_hac(&tiny(1), resumed.path(), &mut |_| {}).unwrap();
    assert_eq!(first.rounds, 1);
    let b = train_hac(&tiny(3), resumed.path(), &mut |_| {}).unwrap();
    assert_eq!((a.rounds, a.env_steps, a.updates), (b.rounds, b.env_steps, b.updates));
    assert!(a.updates >= 3, "{} updates", a.updates);
    for (x, y) in a.curve.iter().zip(&b.curve) {
        assert_eq!(x.train_final_mm.to_bits(), y.train_final_mm.to_bits());
        assert_eq!(x.critic_loss.map(f32::to_bits), y.critic_loss.map(f32::to_bits));
    }
    // The shipped weights act the same, to the bit, on an observation.
    let config = tiny(3);
    let device = burn::tensor::Device::default();
    let na = load_hac_nets(
        &hac_paths(straight.path(), config.task, config.input),
        config.input,
        &device,
    )
    .unwrap();
    let nb =
        load_hac_nets(&hac_paths(resumed.path(), config.task, config.input), config.input, &device)
            .unwrap();
    let mut env = ClothEnv::new(config.env.clone()).unwrap();
    env.reset(5).unwrap();
    let observer = HacObserver::new(config.input, config.points, None).unwrap();
    let obs = env.observe(&observer, 0).unwrap();
    assert_eq!(na.greedy(&obs, &device).unwrap(), nb.greedy(&obs, &device).unwrap());
    // Other settings in the same folder are refused, naming the folder.
    let mut other = tiny(4);
    other.batch = 3;
    let err = train_hac(&other, resumed.path(), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("other settings"), "{err}");
}

#[test]
fn bad_settings_and_weights_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut no_goal = tiny(1);
    no_goal.input = HacInput::None;
    no_goal.nets.backbone.in_channels = 3;
    let err = train_hac(&no_goal, dir.path(), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("smoothing"), "{err}");
    let mut wrong = tiny(1);
    wrong.nets.backbone.in_channels = 4;
    let err = train_hac(&wrong, dir.path(), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("channels"), "{err}");
    let mut est = tiny(1);
    est.input = HacInput::Estimated;
    let err = train_hac(&est, dir.path(), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("corrnet-weights") || err.contains("CorrNet"), "{err}");

    // Missing weights name the training command; a gt policy is refused as goal-points.
    let device = burn::tensor::Device::default();
    let paths = hac_paths(dir.path(), HacTask::Fold, HacInput::Gt);
    let err = load_hac_nets(&paths, HacInput::Gt, &device).err().unwrap().to_string();
    assert!(err.contains("clothcorr train hac"), "{err}");
    train_hac(&tiny(1), dir.path(), &mut |_| {}).unwrap();
    assert!(load_hac_nets(&paths, HacInput::Gt, &device).is_ok());
    let err = load_hac_nets(&paths, HacInput::GoalPoints, &device).err().unwrap().to_string();
    assert!(err.contains("goal-points") && err.contains("channels"), "{err}");
}

/// The tensors of a safetensors file by name, with their dtype, shape and bytes. (The files'
/// bytes differ between identical runs: the header's metadata is written in hash order.)
fn tensors(path: &std::path::Path) -> Vec<(String, String, String)> {
    let data = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(data[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&data[8..8 + n]).unwrap();
    let body = &data[8 + n..];
    let mut out: Vec<(String, String, String)> = header
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let [a, b] = [0, 1].map(|i| v["data_offsets"][i].as_u64().unwrap() as usize);
            let bits = format!("{} {:?}", v["dtype"], &body[a..b]);
            (k.clone(), v["shape"].to_string(), bits)
        })
        .collect();
    out.sort();
    out
}

/// The reliability issue's "killing the long jobs": a stop request abandons the round under
/// way and the rerun gives the uninterrupted bits; a run killed after its last checkpoint but
/// before the shipped weights were written got them back on the rerun (it had returned at
/// once, every round being done, leaving them stale or missing).
#[test]
fn a_stopped_run_resumes_to_the_same_bits_and_the_shipped_weights_follow_the_checkpoint() {
    let straight = tempfile::tempdir().unwrap();
    train_hac(&tiny(2), straight.path(), &mut |_| {}).unwrap();
    let config = tiny(2);
    let shipped = hac_paths(straight.path(), config.task, config.input);
    let want: Vec<_> = shipped.iter().map(|p| tensors(p)).collect();

    let stopped = tempfile::tempdir().unwrap();
    let cancel = clothcorr_io::Cancel::new();
    let asked = HacTrainConfig { cancel: cancel.clone(), ..tiny(2) };
    let err = train_hac(&asked, stopped.path(), &mut |r| {
        if r.rounds == 1 {
            cancel.cancel();
        }
    })
    .unwrap_err();
    assert!(matches!(err, clothcorr_rl::RlError::Cancelled(_)), "{err}");
    let b = train_hac(&tiny(2), stopped.path(), &mut |_| {}).unwrap();
    assert_eq!(b.rounds, 2);
    let paths = hac_paths(stopped.path(), config.task, config.input);
    let got: Vec<_> = paths.iter().map(|p| tensors(p)).collect();
    assert!(got == want, "the resumed run's shipped weights are not the uninterrupted bits");

    // Killed inside the last checkpoint's write, after its folder was in place: the previous
    // one (`.old`) and a half-written `.new` are left; the rerun, with every round done, removes
    // them.
    let checkpoint = clothcorr_rl::RunFiles::new(stopped.path(), &config).checkpoint;
    for ext in ["old", "new"] {
        let d = checkpoint.with_extension(ext);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("actor.bpk"), b"half").unwrap();
    }
    train_hac(&tiny(2), stopped.path(), &mut |_| {}).unwrap();
    assert!(
        !checkpoint.with_extension("old").exists() && !checkpoint.with_extension("new").exists()
    );
    // Killed between the last checkpoint and the export: the shipped weights are missing.
    for p in &paths {
        std::fs::remove_file(p).unwrap();
    }
    train_hac(&tiny(2), stopped.path(), &mut |_| {}).unwrap();
    let got: Vec<_> = paths.iter().map(|p| tensors(p)).collect();
    assert!(got == want, "the rerun did not write the checkpoint's weights");
}
