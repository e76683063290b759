//! Model benchmarks: forward (inference device, no autodiff) and forward + backward + Adam step
//! (autodiff device), in ms per call, median of `BENCH_REPS` timed calls after one warm-up.
//!
//! `cargo bench -p clothcorr-nets --bench models [-- FILTER]` runs the cases whose name contains
//! FILTER (e.g. `flownet`, `corrnet/n2000`, `b8`). mimalloc is the global allocator: burn flex
//! allocates large temporaries, and the system allocator costs an mmap and page faults for each.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::layers::{BlockKind, DgcnnConfig, softmax_attention};
use clothcorr_nets::models::{
    CorrNet, CorrNetConfig, FlowNet3d, FlowNet3dConfig, PickNet3d, PickNet3dConfig, knn_index,
    mesh_graph,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "../tests/common/mod.rs"]
mod common;

fn reps() -> usize {
    std::env::var("BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(5)
}

/// Nanoseconds all threads of this process have run on a CPU (Linux: the sum of
/// `/proc/self/task/*/schedstat`), so that a figure measured while other jobs share the cores
/// still says what one call costs, and counts rayon's workers (the attention runs its heads on
/// them); `None` elsewhere. A thread that exits between two readings drops out of the sum, but
/// rayon's pool threads live as long as the process.
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let text = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// Median wall time, median CPU time and minimum wall time of `f` in ms over `reps()` calls,
/// after one warm-up call.
fn time_ms(mut f: impl FnMut()) -> [f64; 3] {
    f();
    let mut wall = Vec::with_capacity(reps());
    let mut cpu = Vec::with_capacity(reps());
    for _ in 0..reps() {
        let cpu_start = process_cpu_ns();
        let start = Instant::now();
        f();
        wall.push(start.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(b)) = (cpu_start, process_cpu_ns()) {
            cpu.push((b - a) as f64 * 1e-6);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let min = wall.iter().copied().fold(f64::INFINITY, f64::min);
    [median(&mut wall), median(&mut cpu), min]
}

fn report(name: &str, [wall, cpu, min]: [f64; 3]) {
    println!(
        "{name:<42} {wall:>9.1} ms wall  {cpu:>9.1} ms cpu  (median of {}, min wall {min:.1})",
        reps()
    );
}

fn random_tensor(rng: &mut ChaCha8Rng, dims: [usize; 3], scale: f32, device: &Device) -> Tensor<3> {
    let n: usize = dims.iter().product();
    let values: Vec<f32> = (0..n).map(|_| rng.random_range(-scale..scale)).collect();
    Tensor::from_data(TensorData::new(values, dims), device)
}

/// One forward + backward + Adam step of `model` under `loss_of`.
fn train_step<M: Module>(
    model: M,
    optim: &mut burn::optim::ModuleOptimizer,
    loss_of: &impl Fn(&M) -> Tensor<1>,
) -> M {
    let loss = loss_of(&model);
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    optim.step(1e-3, model, grads)
}

fn bench_picknet(filter: &str, side: usize, batch: usize) {
    let name = format!("picknet/{side}x{side}/b{batch}");
    if !name.contains(filter) {
        return;
    }
    let edges = common::grid_edges(side, side);
    let n = side * side;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for train in [false, true] {
        let device = if train { Device::default().autodiff() } else { Device::default() };
        let graph = mesh_graph(n, &edges, &device).unwrap().repeat(batch).unwrap();
        let x = random_tensor(&mut rng, [batch, n, 6], 0.1, &device);
        let model: PickNet3d = PickNet3dConfig::picknet1().init_seeded(&device, 1).unwrap();
        if train {
            let mut optim = AdamConfig::new().init();
            let loss_of = |m: &PickNet3d| m.forward(x.clone(), &graph).unwrap().mean();
            let mut model = Some(model);
            let t = time_ms(|| {
                model = Some(train_step(model.take().unwrap(), &mut optim, &loss_of));
            });
            report(&format!("{name}/train-step"), t);
        } else {
            let t = time_ms(|| {
                let _ = m_sync(model.forward(x.clone(), &graph).unwrap());
            });
            report(&format!("{name}/forward"), t);
        }
    }
}

/// Whether the filter selects `name`'s forward (or, with `train`, its training step): a filter
/// may name a whole case (`flownet/40x40/b1`) or one half (`flownet/40x40/b1/forward`).
fn wanted(name: &str, filter: &str, train: bool) -> bool {
    let half = if train { "train-step" } else { "forward" };
    format!("{name}/{half}").contains(filter)
}

/// Forces the lazy backend to finish by reading one value back.
fn m_sync<const D: usize>(t: Tensor<D>) -> f32 {
    t.sum().into_scalar::<f32>()
}

/// `kind`: the attention block (the default `Cross`; `Full` = DCP's block, named `flownet-full`).
fn bench_flownet(filter: &str, side: usize, batch: usize, kind: BlockKind) {
    let prefix = if kind == BlockKind::Full { "flownet-full" } else { "flownet" };
    let name = format!("{prefix}/{side}x{side}/b{batch}");
    if !wanted(&name, filter, false) && !wanted(&name, filter, true) {
        return;
    }
    let edges = common::grid_edges(side, side);
    let n = side * side;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for train in [false, true] {
        let device = if train { Device::default().autodiff() } else { Device::default() };
        let graph = mesh_graph(n, &edges, &device).unwrap().repeat(batch).unwrap();
        let obs = random_tensor(&mut rng, [batch, n, 3], 0.15, &device);
        let goal = random_tensor(&mut rng, [batch, n, 3], 0.15, &device);
        // After drawing the inputs, so that either half alone times the same inputs.
        if !wanted(&name, filter, train) {
            continue;
        }
        let model: FlowNet3d =
            FlowNet3dConfig::new().with_transformer(kind).init_seeded(&device, 1).unwrap();
        if train {
            let target = random_tensor(&mut rng, [batch, n, 3], 0.05, &device);
            let mut optim = AdamConfig::new().init();
            let loss_of = |m: &FlowNet3d| {
                let flow = m.forward(obs.clone(), goal.clone(), &graph).unwrap();
                (flow - target.clone()).powf_scalar(2.0).mean()
            };
            let mut model = Some(model);
            let t = time_ms(|| {
                model = Some(train_step(model.take().unwrap(), &mut optim, &loss_of));
            });
            report(&format!("{name}/train-step"), t);
        } else {
            let t = time_ms(|| {
                let _ = m_sync(model.forward(obs.clone(), goal.clone(), &graph).unwrap());
            });
            report(&format!("{name}/forward"), t);
        }
    }
}

/// CorrNet at TAX-Pose's size (`corrnet`: DGCNN 64-64-128-256 → 512, k = 20, residual
/// 256-128-64) or at the size `clothcorr train corrnet` trains (`corrnet-small`: 32-32-64-128 →
/// 256, k = 16, residual 128-64-32); 4 heads and DCP's full block in both.
fn bench_corrnet(filter: &str, small: bool, n: usize, batch: usize) {
    let prefix = if small { "corrnet-small" } else { "corrnet" };
    let name = format!("{prefix}/n{n}/b{batch}");
    if !wanted(&name, filter, false) && !wanted(&name, filter, true) {
        return;
    }
    let config = if small {
        CorrNetConfig::new()
            .with_encoder(
                DgcnnConfig::new().with_channels(vec![32, 32, 64, 128]).with_emb_dims(256),
            )
            .with_knn(16)
            .with_residual_hidden(vec![128, 64, 32])
    } else {
        CorrNetConfig::new()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cloud = |rng: &mut ChaCha8Rng| -> Vec<nalgebra::Point3<f32>> {
        (0..n)
            .map(|_| {
                nalgebra::Point3::new(
                    rng.random_range(-0.15..0.15),
                    rng.random_range(-0.15..0.15),
                    rng.random_range(0.0..0.02),
                )
            })
            .collect()
    };
    let obs: Vec<_> = (0..batch).map(|_| cloud(&mut rng)).collect();
    let goal: Vec<_> = (0..batch).map(|_| cloud(&mut rng)).collect();
    for train in [false, true] {
        if !wanted(&name, filter, train) {
            continue;
        }
        let device = if train { Device::default().autodiff() } else { Device::default() };
        let obs_knn = knn_index(&obs, config.knn, &device).unwrap();
        let goal_knn = knn_index(&goal, config.knn, &device).unwrap();
        let obs_t = clothcorr_nets::models::clouds_tensor(&obs, &device).unwrap();
        let goal_t = clothcorr_nets::models::clouds_tensor(&goal, &device).unwrap();
        let model: CorrNet = config.init_seeded(&device, 1).unwrap();
        let forward = |m: &CorrNet| {
            m.forward(obs_t.clone(), goal_t.clone(), &obs_knn, &goal_knn).unwrap().flow
        };
        if train {
            let target = random_tensor(&mut rng, [batch, n, 3], 0.05, &device);
            let mut optim = AdamConfig::new().init();
            let loss_of = |m: &CorrNet| (forward(m) - target.clone()).powf_scalar(2.0).mean();
            let mut model = Some(model);
            let t = time_ms(|| {
                model = Some(train_step(model.take().unwrap(), &mut optim, &loss_of));
            });
            report(&format!("{name}/train-step"), t);
        } else {
            let model = model.valid();
            let t = time_ms(|| {
                let _ = m_sync(forward(&model));
            });
            report(&format!("{name}/forward"), t);
        }
    }
}

/// Where the dense attention's time goes at N = M = 1600, 4 heads of 16 channels: the batched
/// 4-D matmul as the layer writes it, the same product on 3-D `[B·H, N, d]` tensors, and the
/// softmax over the scores.
fn bench_attention_parts(filter: &str) {
    if !"probe/attention".contains(filter) {
        return;
    }
    let device = Device::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (h, n, d) = (4, 1600, 16);
    let q4: Tensor<4> = random_tensor(&mut rng, [h, n, d], 1.0, &device).unsqueeze_dim(0);
    let k4: Tensor<4> = random_tensor(&mut rng, [h, n, d], 1.0, &device).unsqueeze_dim(0);
    let t = time_ms(|| {
        let _ = m_sync(q4.clone().matmul(k4.clone().swap_dims(2, 3)));
    });
    report("probe/attention/scores-matmul-4d", t);
    let q3: Tensor<3> = q4.clone().reshape([h, n, d]);
    let k3t: Tensor<3> = k4.clone().reshape([h, n, d]).swap_dims(1, 2);
    let t = time_ms(|| {
        let _ = m_sync(q3.clone().matmul(k3t.clone()));
    });
    report("probe/attention/scores-matmul-3d", t);
    let k3c: Tensor<3> = k3t.clone() * 1.0; // materialised transpose
    let t = time_ms(|| {
        let _ = m_sync(q3.clone().matmul(k3c.clone()));
    });
    report("probe/attention/scores-matmul-3d-contig", t);
    let scores = q3.matmul(k3t);
    let t = time_ms(|| {
        let _ = m_sync(burn::tensor::activation::softmax(scores.clone(), 2));
    });
    report("probe/attention/softmax", t);
    // The blocked op FlowNet3d uses: forward, and forward + backward on an autodiff device.
    let v4: Tensor<4> = random_tensor(&mut rng, [h, n, d], 1.0, &device).unsqueeze_dim(0);
    let t = time_ms(|| {
        let _ = m_sync(softmax_attention(q4.clone(), k4.clone(), v4.clone()).unwrap());
    });
    report("probe/attention/blocked-forward", t);
    let [q, k, v] = [&q4, &k4, &v4].map(|x| x.clone().autodiff().require_grad());
    let t = time_ms(|| {
        let out = softmax_attention(q.clone(), k.clone(), v.clone()).unwrap();
        let grads = (out.clone() * out).sum().backward();
        let _ = m_sync(q.grad(&grads).unwrap());
    });
    report("probe/attention/blocked-forward-backward", t);
}

fn main() {
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-')).unwrap_or_default();
    bench_attention_parts(&filter);
    bench_flownet(&filter, 40, 1, BlockKind::Full);
    for batch in [1, 8] {
        bench_flownet(&filter, 40, batch, BlockKind::Cross);
        bench_flownet(&filter, 48, batch, BlockKind::Cross);
        bench_corrnet(&filter, false, 400, batch);
        bench_corrnet(&filter, true, 400, batch);
        bench_corrnet(&filter, false, 2000, batch);
        bench_picknet(&filter, 48, batch);
    }
}
