//! Learning tests that can fail: each model overfits a tiny fixed dataset, and its loss must fall
//! at least 20× within a bounded number of Adam steps.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::layers::{DgcnnConfig, GraphEdges};
use clothcorr_nets::loss::weighted_bce_with_logits;
use clothcorr_nets::models::{
    ActorMap, CorrNet, CorrNetConfig, CriticMap, FlowNet3d, FlowNet3dConfig, HacMapConfig,
    PickNet3d, PickNet3dConfig, PointNet2Config, PointNet2Index, clouds_tensor, knn_index,
    mesh_graph, weighted_flow_loss,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;

fn device() -> Device {
    Device::default().autodiff()
}

fn random_cloud(rng: &mut ChaCha8Rng, batch: usize, n: usize, c: usize, scale: f32) -> Vec<f32> {
    (0..batch * n * c).map(|_| rng.random_range(-scale..scale)).collect()
}

fn tensor3(values: Vec<f32>, dims: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values, dims), device)
}

/// The flat towel of `rows × cols` particles at 6.25 mm spacing, jittered, `[n, 3]` flattened.
fn towel_xyz(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let s = 0.00625f32;
    let mut out = Vec::with_capacity(rows * cols * 3);
    for i in 0..rows {
        for j in 0..cols {
            out.push(j as f32 * s + rng.random_range(-0.002..0.002));
            out.push(i as f32 * s + rng.random_range(-0.002..0.002));
            out.push(rng.random_range(0.0..0.01));
        }
    }
    out
}

/// Runs Adam on `loss_of(model)` for `steps` steps; returns (first loss, best of the last 5).
fn overfit<M, F>(mut model: M, lr: f64, steps: usize, loss_of: F) -> (f32, f32)
where
    M: Module,
    F: Fn(&M) -> Tensor<1>,
{
    let mut optim = AdamConfig::new().init();
    let mut losses = Vec::with_capacity(steps);
    for _ in 0..steps {
        let loss = loss_of(&model);
        losses.push(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(lr, model, grads);
    }
    let tail = &losses[steps - 5..];
    let last = tail.iter().copied().fold(f32::INFINITY, f32::min);
    eprintln!("losses: first {} last {last} ({steps} steps)", losses[0]);
    (losses[0], last)
}

#[test]
fn picknet_overfits_pick_labels() {
    let device = device();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (rows, cols, batch) = (8, 8, 2);
    let n = rows * cols;
    let edges = common::grid_edges(rows, cols);
    let graph: GraphEdges = mesh_graph(n, &edges, &device).unwrap().repeat(batch).unwrap();
    let mut features = Vec::new();
    for _ in 0..batch {
        let xyz = towel_xyz(rows, cols, &mut rng);
        let flow = random_cloud(&mut rng, 1, n, 3, 0.05);
        for p in 0..n {
            features.extend_from_slice(&xyz[3 * p..3 * p + 3]);
            features.extend_from_slice(&flow[3 * p..3 * p + 3]);
        }
    }
    let features = tensor3(features, [batch, n, 6], &device);
    // One pick node per sample, weighted 10× as in the thesis' weighted BCE.
    let mut labels = vec![0.0f32; batch * n];
    let mut weights = vec![1.0f32; batch * n];
    for (b, pick) in [0usize, n - 1].into_iter().enumerate() {
        labels[b * n + pick] = 1.0;
        weights[b * n + pick] = 10.0;
    }
    let labels = Tensor::<1>::from_data(TensorData::new(labels, [batch * n]), &device);
    let weights = Tensor::<1>::from_data(TensorData::new(weights, [batch * n]), &device);
    let model: PickNet3d = PickNet3dConfig::picknet1().init_seeded(&device, 1).unwrap();
    let (first, last) = overfit(model, 3e-3, 150, |m: &PickNet3d| {
        let logits = m.forward(features.clone(), &graph).unwrap();
        weighted_bce_with_logits(logits.reshape([batch * n]), labels.clone(), weights.clone())
            .unwrap()
    });
    assert!(last * 20.0 < first, "loss fell only from {first} to {last}");
}

#[test]
fn flownet_overfits_fold_flows() {
    let device = device();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (rows, cols, batch) = (8, 8, 2);
    let n = rows * cols;
    let graph =
        mesh_graph(n, &common::grid_edges(rows, cols), &device).unwrap().repeat(batch).unwrap();
    // Goal = the observation folded along a line (x > x_fold mirrored over it, lifted 5 mm):
    // a smooth, learnable flow field, different for the two samples.
    let mut obs = Vec::new();
    let mut goal = Vec::new();
    for b in 0..batch {
        let xyz = towel_xyz(rows, cols, &mut rng);
        let fold = 0.02 + 0.01 * b as f32;
        for p in 0..n {
            let (x, y, z) = (xyz[3 * p], xyz[3 * p + 1], xyz[3 * p + 2]);
            obs.extend_from_slice(&[x, y, z]);
            if x > fold {
                goal.extend_from_slice(&[2.0 * fold - x, y, z + 0.005]);
            } else {
                goal.extend_from_slice(&[x, y, z]);
            }
        }
    }
    let target: Vec<f32> = goal.iter().zip(&obs).map(|(g, o)| g - o).collect();
    let obs = tensor3(obs, [batch, n, 3], &device);
    let goal = tensor3(goal, [batch, n, 3], &device);
    let target = tensor3(target, [batch, n, 3], &device);
    let mut weights = vec![1.0f32; batch * n];
    weights[n - 1] = 5.0;
    weights[2 * n - 1] = 5.0;
    let weights = Tensor::<2>::from_data(TensorData::new(weights, [batch, n]), &device);
    // Predicting zero flow is the bar to beat by 20× as well, not just the random start.
    let zero = weighted_flow_loss(target.zeros_like(), target.clone(), weights.clone())
        .unwrap()
        .into_scalar::<f32>();
    // 400 steps: the default (one cross-attention) block reached 3.4e-6 against 1.3e-4 for zero
    // flow; at 250 steps it sat just above the 20× bar (1.0e-5), DCP's full block below (5.5e-6).
    let model = FlowNet3dConfig::new().init_seeded(&device, 1).unwrap();
    let (first, last) = overfit(model, 3e-3, 400, |m: &FlowNet3d| {
        let flow = m.forward(obs.clone(), goal.clone(), &graph).unwrap();
        weighted_flow_loss(flow, target.clone(), weights.clone()).unwrap()
    });
    assert!(last * 20.0 < first, "loss fell only from {first} to {last}");
    assert!(last * 20.0 < zero, "loss {last} vs {zero} for zero flow");
}

fn to_points(flat: &[f32]) -> Vec<nalgebra::Point3<f32>> {
    flat.chunks_exact(3).map(|p| nalgebra::Point3::new(p[0], p[1], p[2])).collect()
}

fn mse3(pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    (pred - target).powf_scalar(2.0).mean()
}

#[test]
fn corrnet_overfits_rigid_correspondences() {
    let device = device();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (rows, cols, batch) = (8, 8, 2);
    let n = rows * cols;
    let (mut obs, mut goal, mut flow) = (Vec::new(), Vec::new(), Vec::new());
    for b in 0..batch {
        let xyz = to_points(&towel_xyz(rows, cols, &mut rng));
        let angle = 0.3 + 0.4 * b as f32;
        let (s, c) = angle.sin_cos();
        let moved: Vec<_> = xyz
            .iter()
            .map(|p| nalgebra::Point3::new(c * p.x - s * p.y + 0.02, s * p.x + c * p.y, p.z))
            .collect();
        // The goal cloud's order is shuffled: the correspondence must be found, not read off.
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        flow.extend(xyz.iter().zip(&moved).flat_map(|(p, q)| {
            let d = q - p;
            [d.x, d.y, d.z]
        }));
        obs.push(xyz);
        goal.push(order.iter().map(|&i| moved[i]).collect::<Vec<_>>());
    }
    let obs_knn = knn_index(&obs, 20, &device).unwrap();
    let goal_knn = knn_index(&goal, 20, &device).unwrap();
    let obs = clouds_tensor(&obs, &device).unwrap();
    let goal = clouds_tensor(&goal, &device).unwrap();
    let target = tensor3(flow, [batch, n, 3], &device);
    let zero = mse3(target.zeros_like(), target.clone()).into_scalar::<f32>();
    let config = CorrNetConfig::new()
        .with_encoder(DgcnnConfig::new().with_channels(vec![32, 32, 64, 64]).with_emb_dims(64));
    let model = config.init_seeded(&device, 1).unwrap();
    let (first, last) = overfit(model, 1e-3, 150, |m: &CorrNet| {
        let out = m.forward(obs.clone(), goal.clone(), &obs_knn, &goal_knn).unwrap();
        mse3(out.flow, target.clone())
    });
    eprintln!("zero-flow loss {zero}");
    assert!(last * 20.0 < first, "loss fell only from {first} to {last}");
    assert!(last * 20.0 < zero, "loss {last} vs {zero} for zero flow");
}

fn hac_fixture(device: &Device) -> (Tensor<3>, Tensor<3>, PointNet2Index, HacMapConfig) {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (rows, cols, batch) = (8, 8, 2);
    let n = rows * cols;
    let mut clouds = Vec::new();
    let mut features = Vec::new();
    for _ in 0..batch {
        let xyz = towel_xyz(rows, cols, &mut rng);
        let flow = random_cloud(&mut rng, 1, n, 3, 0.05);
        for p in 0..n {
            features.extend_from_slice(&xyz[3 * p..3 * p + 3]);
            features.extend_from_slice(&flow[3 * p..3 * p + 3]);
        }
        clouds.push(to_points(&xyz));
    }
    // A 44 mm towel: radii scaled down from HACMan's 0.2 / 0.4 m so the groups are local.
    let config = HacMapConfig::new()
        .with_backbone(PointNet2Config::new().with_radii([0.015, 0.03]).with_group_size(16));
    let index = config.backbone.index(&clouds, 7, device).unwrap();
    let positions = clouds_tensor(&clouds, device).unwrap();
    let features = tensor3(features, [batch, n, 6], device);
    (features, positions, index, config)
}

#[test]
fn actor_map_overfits_per_point_actions() {
    let device = device();
    let (features, positions, index, config) = hac_fixture(&device);
    let [b, n] = index.dims();
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let target = tensor3(random_cloud(&mut rng, b, n, 3, 0.5), [b, n, 3], &device);
    let model = config.init_actor_seeded(&device, 1).unwrap();
    let (first, last) = overfit(model, 1e-3, 100, |m: &ActorMap| {
        let actions = m.forward(features.clone(), positions.clone(), &index).unwrap();
        mse3(actions, target.clone())
    });
    assert!(last * 20.0 < first, "loss fell only from {first} to {last}");
}

#[test]
fn critic_map_overfits_per_point_values() {
    let device = device();
    let (features, positions, index, config) = hac_fixture(&device);
    let [b, n] = index.dims();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let actions = tensor3(random_cloud(&mut rng, b, n, 3, 1.0), [b, n, 3], &device);
    let values: Vec<f32> = (0..b * n).map(|_| rng.random_range(-1.0..0.0)).collect();
    let target = Tensor::<2>::from_data(TensorData::new(values, [b, n]), &device);
    let model = config.init_critic_seeded(&device, 1).unwrap();
    let (first, last) = overfit(model, 1e-3, 100, |m: &CriticMap| {
        let (q1, q2) =
            m.forward(features.clone(), positions.clone(), actions.clone(), &index).unwrap();
        let l1 = (q1 - target.clone()).powf_scalar(2.0).mean();
        let l2 = (q2 - target.clone()).powf_scalar(2.0).mean();
        l1 + l2
    });
    assert!(last * 20.0 < first, "loss fell only from {first} to {last}");
}
