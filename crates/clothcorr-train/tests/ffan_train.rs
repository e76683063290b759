//! FFAN's training commands on tiny data (a 10 × 10 towel), and the shipped weights against
//! `random` on a few `fold-aligned` cases.

use std::path::Path;

use clothcorr_policies::PolicyConfig;
use clothcorr_policies::config::FfanConfig;
use clothcorr_policies::ffan::PickSelector;
use clothcorr_policies::ffan::net::NetPicks;
use clothcorr_sim::TowelParams;
use clothcorr_tasks::FoldData;
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec, ShardSelection, generate_dataset};
use clothcorr_train::{
    FlowNet3dConfig, PickNet3dConfig, PickOutput, TrainConfig, build_pick_bank,
    estimate_pick_flows, estimate_pick_flows_cached, run_files, train_flownet, train_picknet,
};
use nalgebra::{Point3, Vector3};

/// The `ffan` configuration a preset or label names.
fn ffan_config(name: &str) -> FfanConfig {
    FfanConfig::resolve(name).unwrap()
}

fn tiny_data(dir: &Path) -> FoldData {
    let mut spec = DatasetSpec::new(DatasetKind::Fold, 12, 3);
    spec.towel = TowelParams { rows: 10, cols: 10, spacing: 0.02, mass: 0.0054 };
    spec.shard_size = 6;
    spec.rotate_fraction = 0.3;
    generate_dataset(dir, &spec, ShardSelection::default(), None, &|| {}).unwrap();
    FoldData::load(dir, None).unwrap()
}

#[test]
fn flownet_and_picknet_train_checkpoint_and_resume_on_tiny_data() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tiny_data(&tmp.path().join("data"));
    assert_eq!(data.samples.len(), 12);
    assert_eq!(data.split(0.25), (0..9, 9..12));
    let out = tmp.path().join("models");
    let config = TrainConfig {
        steps: 40,
        checkpoint_every: 20,
        val_samples: 3,
        val_fraction: 0.25,
        ..Default::default()
    };
    let mut steps = 0;
    let state =
        train_flownet(&data, &out, &config, &FlowNet3dConfig::new(), &mut |_| steps += 1).unwrap();
    assert_eq!((state.step, steps, state.curve.len()), (40, 40, 2));
    for f in run_files(&out, "flownet") {
        assert!(f.is_file(), "{} missing", f.display());
    }
    let first = state.curve[0];
    assert!(first.train.is_finite() && first.val.is_finite() && first.val_mm > 0.0);
    // The same command into another folder: the same weights (seeded init) and losses, bit for
    // bit.
    let again = tmp.path().join("again");
    let twin = train_flownet(&data, &again, &config, &FlowNet3dConfig::new(), &mut |_| ()).unwrap();
    let losses = |s: &clothcorr_train::TrainState| -> Vec<[f64; 3]> {
        s.curve.iter().map(|r| [r.train, r.val, r.val_mm]).collect()
    };
    assert_eq!(losses(&twin), losses(&state));
    // Resume to 60 steps: only 20 more are run, the curve grows by one row.
    let more = TrainConfig { steps: 60, ..config.clone() };
    let mut steps = 0;
    let state =
        train_flownet(&data, &out, &more, &FlowNet3dConfig::new(), &mut |_| steps += 1).unwrap();
    assert_eq!((state.step, steps, state.curve.len()), (60, 20, 3));
    // Learning, not noise: the training loss of the last 20 steps is below the first 20's.
    assert!(state.curve[2].train < state.curve[0].train, "{:?}", state.curve);
    // Other settings into the same folder are refused.
    let other = TrainConfig { lr: 1e-4, ..more.clone() };
    assert!(train_flownet(&data, &out, &other, &FlowNet3dConfig::new(), &mut |_| ()).is_err());
    // Fine-tuning (`--init`): one step at a negligible rate from the 60-step weights scores what
    // they scored, while one step from scratch does not; another architecture is refused.
    let init = run_files(&out, "flownet")[0].clone();
    let one = TrainConfig { steps: 1, checkpoint_every: 1, ..more };
    let tuned = TrainConfig { lr: 1e-12, init: Some(init.clone()), ..one.clone() };
    let from_init = train_flownet(
        &data,
        &tmp.path().join("tuned"),
        &tuned,
        &FlowNet3dConfig::new(),
        &mut |_| (),
    )
    .unwrap();
    let scratch = train_flownet(
        &data,
        &tmp.path().join("scratch"),
        &one,
        &FlowNet3dConfig::new(),
        &mut |_| (),
    )
    .unwrap();
    let val_mm = |s: &clothcorr_train::TrainState| s.curve.last().unwrap().val_mm;
    let trained = state.curve[2].val_mm;
    assert!(
        (val_mm(&from_init) - trained).abs() < 1e-3 * trained,
        "{} vs {trained}",
        val_mm(&from_init)
    );
    assert!(
        (val_mm(&scratch) - trained).abs() > 1e-2 * trained,
        "{} vs {trained}",
        val_mm(&scratch)
    );
    let wider = FlowNet3dConfig::new().with_mlp_hidden(32);
    assert!(train_flownet(&data, &tmp.path().join("wider"), &tuned, &wider, &mut |_| ()).is_err());

    let config = TrainConfig {
        steps: 6,
        checkpoint_every: 3,
        val_samples: 2,
        val_fraction: 0.25,
        ..Default::default()
    };
    let state =
        train_picknet(&data, &out, &config, &PickNet3dConfig::picknet1(), &mut |_| ()).unwrap();
    assert_eq!((state.step, state.curve.len()), (6, 2));
    for name in ["picknet1", "picknet2"] {
        assert!(run_files(&out, name)[0].is_file());
    }
    // Batches of 4 (the thesis trains at 64): each sample's second-pick target follows its own
    // predicted first pick.
    let batched = tmp.path().join("batched");
    let config = TrainConfig { batch: 4, ..config };
    let state =
        train_picknet(&data, &batched, &config, &PickNet3dConfig::picknet1(), &mut |_| ()).unwrap();
    assert_eq!((state.step, state.curve.len()), (6, 2));
    assert!(state.curve.iter().all(|row| row.train.is_finite() && row.val.is_finite()));

    // Pick nets on the flow net's estimate (FFAN's pipeline) instead of the ground truth.
    let mut data = data;
    let flownet = run_files(&out, "flownet")[0].clone();
    let mut seen = 0;
    estimate_pick_flows(&mut data, &flownet, &mut |_| seen += 1).unwrap();
    assert_eq!(seen, data.samples.len());
    for s in &data.samples {
        let flow = s.pick_flow.as_ref().unwrap();
        assert_eq!(flow.len(), s.obs.len());
        assert!(flow.iter().all(|f| f.is_finite()));
        assert_ne!(*flow, s.flow(), "the estimate is not the ground truth");
    }
    // The cached estimates: computed and written once, then read back bit for bit; other
    // samples are not served from the cache.
    let cache = tmp.path().join("cache").join("pick_flows.npz");
    let direct: Vec<Vec<f32>> = data.samples.iter().map(|s| s.pick_flow.clone().unwrap()).collect();
    let mut fresh = FoldData::load(&tmp.path().join("data"), None).unwrap();
    assert!(!estimate_pick_flows_cached(&mut fresh, &flownet, &cache, &mut |_| ()).unwrap());
    let mut again = FoldData::load(&tmp.path().join("data"), None).unwrap();
    assert!(estimate_pick_flows_cached(&mut again, &flownet, &cache, &mut |_| ()).unwrap());
    for (a, d) in [&fresh, &again].into_iter().flat_map(|x| &x.samples).zip(direct.iter().cycle()) {
        assert_eq!(a.pick_flow.as_ref(), Some(d));
    }
    again.samples.pop();
    assert!(!estimate_pick_flows_cached(&mut again, &flownet, &cache, &mut |_| ()).unwrap());
    let config = TrainConfig { flow_net: Some(flownet.clone()), ..config };
    let on_estimate = tmp.path().join("on-estimate");
    let state =
        train_picknet(&data, &on_estimate, &config, &PickNet3dConfig::picknet1(), &mut |_| ())
            .unwrap();
    assert_eq!(state.step, 6);
    // Softmax nets with the goal-layer channels: 8 and 9 inputs, and NetPicks feeds them.
    let config = TrainConfig { goal_layers: true, ..config };
    let layered = tmp.path().join("layered");
    let softmax = PickNet3dConfig::picknet1().with_output(PickOutput::Softmax);
    let state = train_picknet(&data, &layered, &config, &softmax, &mut |_| ()).unwrap();
    assert!(state.curve.iter().all(|row| row.train.is_finite() && row.val.is_finite()));
    let mut picks = NetPicks::load_files([
        run_files(&layered, "picknet1")[0].clone(),
        run_files(&layered, "picknet2")[0].clone(),
    ])
    .unwrap()
    .unwrap();
    let s = &data.samples[0];
    let pts = |v: &[f32]| -> Vec<Point3<f32>> {
        v.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect()
    };
    let flow: Vec<Vector3<f32>> =
        s.flow().chunks_exact(3).map(|f| Vector3::new(f[0], f[1], f[2])).collect();
    let scores = picks.scores(&pts(&s.obs), &flow, &pts(&s.goal), &data.mesh).unwrap();
    assert_eq!(scores.output, PickOutput::Softmax);
    assert!(scores.second_mass() <= 1.0 + 1e-5 && scores.first < data.mesh.len());
    // The lookahead's candidates: the nets' own choice first, then 3 first picks × (one arm
    // + up to 3 second arms), all distinct.
    let (obs, goal) = (pts(&s.obs), pts(&s.goal));
    let own = picks.select(&obs, &flow, &goal, &data.mesh).unwrap().unwrap();
    let candidates = picks.candidates(&obs, &flow, &goal, &data.mesh, 3, 3).unwrap();
    assert_eq!(candidates[0], own);
    assert!((4..=13).contains(&candidates.len()), "{}", candidates.len());
    for (k, a) in candidates.iter().enumerate() {
        assert!(!candidates[..k].contains(a), "candidate {k} repeats");
    }
    // `second-pick=flow`: a second arm picks the longest flow a third of the towel away.
    // (The tiny towel is smaller than the 8 cm two picks need apart: no minimum here.)
    (picks.min_second, picks.min_separation, picks.min_flow) = (0.0, 0.0, 0.0);
    picks.second_by_flow = true;
    let two = picks.select(&obs, &flow, &goal, &data.mesh).unwrap().unwrap();
    let len: Vec<f32> = flow.iter().map(|f| f.norm()).collect();
    let far = clothcorr_policies::OracleFlowParams::default().min_pick_separation
        * clothcorr_policies::ffan::towel_side(&data.mesh);
    let want = clothcorr_policies::longest_flow_apart(&obs, &len, scores.first, far).unwrap();
    assert_eq!(two.arms.len(), 2);
    assert_eq!(two.arms[1].pick, obs[want]);
    let missing = tmp.path().join("missing.safetensors");
    assert!(estimate_pick_flows(&mut data, &missing, &mut |_| ()).is_err());
}

/// `clothcorr train pickbank`'s library half on tiny data: every sample is in the bank, it
/// round-trips through its file, and asked about a training sample's own goal it answers with
/// that sample's picks and places (the sample itself is the nearest example).
#[test]
fn the_pick_bank_is_built_from_tiny_data_and_finds_its_own_examples() {
    use clothcorr_policies::ffan::bank::{BankPicks, PickBank};
    let tmp = tempfile::tempdir().unwrap();
    let data = tiny_data(&tmp.path().join("data"));
    let bank = build_pick_bank(&data, 6).unwrap();
    assert_eq!(bank.examples.len(), data.samples.len());
    let path = BankPicks::path(tmp.path());
    bank.save(&path).unwrap();
    assert_eq!(PickBank::load(&path).unwrap(), bank);
    let mut picks = BankPicks::load(&path).unwrap();
    picks.neighbours = 1;
    let points = |v: &[f32]| -> Vec<Point3<f32>> {
        v.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect()
    };
    let mut found = 0;
    for s in &data.samples {
        let (obs, goal) = (points(&s.obs), points(&s.goal));
        let flow: Vec<Vector3<f32>> = obs.iter().zip(&goal).map(|(o, g)| g - o).collect();
        let c = picks.choose(&obs, &flow, &goal, &data.mesh).unwrap();
        assert!(c.distances[0] < 1e-5, "{:?}", c.distances);
        // A symmetric copy of another example may tie with the sample itself (a flat start
        // folded the mirror way); the sample's own answer must at least be among the best.
        if c.picks == s.picks {
            found += 1;
            for (q, want) in c.places.iter().zip(&s.places) {
                assert!((q.xy() - Point3::new(want[0], want[1], 0.0).xy()).norm() < 1e-4);
            }
        }
        let a = picks.select(&obs, &flow, &goal, &data.mesh).unwrap().unwrap();
        assert_eq!(a.arms.len(), c.picks.len());
    }
    assert!(found * 4 >= data.samples.len() * 3, "{found} of {}", data.samples.len());
}

#[test]
fn missing_or_empty_data_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let err = FoldData::load(tmp.path(), None).unwrap_err().to_string();
    assert!(err.contains("clothcorr gen"), "{err}");
    std::fs::write(tmp.path().join("manifest.json"), "{").unwrap();
    assert!(FoldData::load(tmp.path(), None).is_err());
}

/// Mean particle distance (mm) of `policy` and of `random` on the first 4 `fold-aligned` cases,
/// with `policy` built from the repository's `models/` folder.
fn fold_aligned_vs_random(
    policy: impl Fn(&Path) -> Result<Box<dyn clothcorr_tasks::Policy>, clothcorr_tasks::TaskError>
    + Sync,
) -> (f64, f64) {
    use clothcorr_tasks::{EpisodeOptions, evaluate, load_or_generate};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let models = root.join("models");
    let (suite, _) = load_or_generate(&root.join("data/suites"), "fold-aligned").unwrap();
    let options = EpisodeOptions::default();
    let ours = evaluate(&suite, &|| policy(&models), &options, Some(4)).unwrap();
    let random = evaluate(
        &suite,
        &|| clothcorr_policies::make_policy(&PolicyConfig::Random(Default::default())),
        &options,
        Some(4),
    )
    .unwrap();
    (ours.summary.particle_distance_mm.mean, random.summary.particle_distance_mm.mean)
}

/// The shipped 3DPickNet weights load and, on ground-truth flow, beat `random` by a wide margin
/// on the first 4 `fold-aligned` cases.
#[test]
fn shipped_pick_nets_beat_random() {
    use clothcorr_policies::ffan::{Ffan, FfanParams, GroundTruthFlow, net};
    let (a, b) = fold_aligned_vs_random(|models| {
        let picks =
            net::NetPicks::load(models)?.expect("models/picknet{1,2}.safetensors are shipped");
        Ok(Box::new(Ffan::new(
            "ffan",
            Box::new(GroundTruthFlow),
            Box::new(picks),
            FfanParams::default(),
        )))
    });
    assert!(a * 3.0 < b, "ffan with pick nets {a} mm vs random {b} mm");
}

/// The full shipped method, what `--policy ffan` runs (3DFlowNet flow, K = 1, RANSAC alignment,
/// pick nets), and the variant with the aligned-goal nets after alignment, beat `random` by a
/// wide margin on the first 4 `fold-aligned` cases.
#[test]
fn shipped_ffan_beats_random() {
    use clothcorr_policies::ffan::{make_ffan_in, net};
    for name in ["ffan", "ffan:pass2=aligned", "ffan:pass2=aligned,snap=50,picks=bank"] {
        let (a, b) = fold_aligned_vs_random(|models| {
            assert!(net::aligned_flownet_path(models).is_file(), "flownet_aligned is shipped");
            let ffan = make_ffan_in(&ffan_config(name), models)?;
            // The bank decides after either pass, in place of the aligned-goal pick nets.
            let aligned_nets = name.contains("aligned") && !name.contains("bank");
            assert_eq!(ffan.aligned_picks.is_some(), aligned_nets);
            Ok(Box::new(ffan))
        });
        assert!(a * 2.0 < b, "{name} {a} mm vs random {b} mm");
    }
}

/// Missing weights are an error that names the file and the command that makes it.
#[test]
fn missing_weights_are_named() {
    use clothcorr_policies::ffan::make_ffan_in;
    let tmp = tempfile::tempdir().unwrap();
    let err = make_ffan_in(&ffan_config("ffan"), tmp.path()).err().expect("no weights").to_string();
    assert!(err.contains("flownet.safetensors"), "{err}");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    std::fs::copy(root.join("flownet.safetensors"), tmp.path().join("flownet.safetensors"))
        .unwrap();
    // The second-pass net is optional unless asked for.
    assert!(make_ffan_in(&ffan_config("ffan:picks=rule"), tmp.path()).is_ok());
    let err = make_ffan_in(&ffan_config("ffan:pass2=aligned,picks=rule"), tmp.path())
        .err()
        .expect("no aligned net")
        .to_string();
    assert!(err.contains("flownet_aligned") && err.contains("pass2=same"), "{err}");
    assert!(make_ffan_in(&ffan_config("ffan:flow=gt"), tmp.path()).is_ok(), "gt needs no nets");
    let err = make_ffan_in(&ffan_config("ffan:flow=gt,picks=bank"), tmp.path())
        .err()
        .expect("no pick bank")
        .to_string();
    assert!(err.contains("pick_bank.npz") && err.contains("train pickbank"), "{err}");
}
