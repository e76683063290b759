//! Where 3DFlowNet's flow error comes from: end-point error on the validation split, split by
//! particles that stay (ground-truth flow < 1 cm) and particles that move, and by aligned vs
//! rotated goals, beside zero flow. `cargo run --release -p clothcorr-train --example
//! flow_diag -- DATA WEIGHTS [SAMPLES]`.

use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::models::mesh_graph;
use clothcorr_policies::ffan::refine::{RefineParams, refine_flow};
use clothcorr_tasks::FoldData;
use clothcorr_train::load_flownet;
use nalgebra::{Point3, Vector3};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 3, "usage: flow_diag DATA WEIGHTS [SAMPLES]");
    let data = FoldData::load(args[1].as_ref(), None)?;
    let model = load_flownet(args[2].as_ref())?;
    let count: usize = args.get(3).map_or(Ok(48), |s| s.parse())?;
    let device = Device::default();
    let graph = mesh_graph(data.mesh.len(), &data.mesh.edges, &device)?;
    let n = data.mesh.len();
    let (_, val) = data.split(0.1);
    // CLOTHCORR_REFINE=1: sharpen the net's flow against the goal cloud
    // (`ffan::refine::refine_flow`, default settings) before scoring; CLOTHCORR_REFINE_LOG=1
    // prints each large part's residuals and errors beside those of the best rigid motion.
    let refine = std::env::var_os("CLOTHCORR_REFINE").map(|_| RefineParams::default());
    // [stay, move] × [net, zero] sums and counts, for flat / folded observations.
    let mut rows: Vec<(String, [f64; 4], [usize; 2], f64)> = Vec::new();
    for i in val.take(count) {
        let s = &data.samples[i];
        let t =
            |v: &Vec<f32>| Tensor::<3>::from_data(TensorData::new(v.clone(), [1, n, 3]), &device);
        let mut pred: Vec<f32> = model
            .forward(t(&s.obs), t(&s.goal), &graph)?
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        if let Some(cfg) = &refine {
            let obs: Vec<Point3<f32>> =
                s.obs.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
            let goal: Vec<Point3<f32>> =
                s.goal.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
            let flow: Vec<Vector3<f32>> =
                pred.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
            let r = refine_flow(&obs, &goal, &data.mesh, &flow, cfg)?;
            if std::env::var_os("CLOTHCORR_REFINE_LOG").is_some() {
                let truth = s.flow();
                let err = |p: &[usize], f: &dyn Fn(usize) -> Vector3<f32>| {
                    p.iter()
                        .map(|&k| {
                            (f(k) - Vector3::new(truth[3 * k], truth[3 * k + 1], truth[3 * k + 2]))
                                .norm()
                        })
                        .sum::<f32>()
                        / p.len() as f32
                        * 1e3
                };
                println!("sample {i}: staying {}", r.staying);
                for part in r.parts.iter().filter(|p| p.particles.len() > 20) {
                    let src: Vec<Point3<f32>> = part.particles.iter().map(|&k| obs[k]).collect();
                    let dst: Vec<Point3<f32>> = part.particles.iter().map(|&k| goal[k]).collect();
                    let best = clothcorr_geom::fit_rigid(&src, &dst, None)?;
                    let best_err = err(&part.particles, &|k| best * obs[k] - obs[k]);
                    print!("  [rigid from truth: error {best_err:.1} mm]");
                    println!(
                        "  part {} residual {:.1} -> {:.1} taken {} | truth error net {:.1} fit {:.1} mm",
                        part.particles.len(),
                        part.residual_before * 1e3,
                        part.residual * 1e3,
                        part.taken,
                        err(&part.particles, &|k| flow[k]),
                        err(&part.particles, &|k| r.flow[k]),
                    );
                }
            }
            for (p, v) in r.flow.iter().enumerate() {
                pred[3 * p..3 * p + 3].copy_from_slice(&[v.x, v.y, v.z]);
            }
        }
        let truth = s.flow();
        let flat_obs = s.obs.chunks_exact(3).all(|p| p[2] < 0.004);
        let mut acc = [0.0f64; 4];
        let mut cnt = [0usize; 2];
        for p in 0..n {
            let g = &truth[3 * p..3 * p + 3];
            let e: f64 =
                (0..3).map(|a| f64::from(pred[3 * p + a] - g[a]).powi(2)).sum::<f64>().sqrt();
            let z: f64 = g.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
            let k = usize::from(z >= 0.01);
            acc[2 * k] += e;
            acc[2 * k + 1] += z;
            cnt[k] += 1;
        }
        let pick_err: f64 = s
            .picks
            .iter()
            .map(|&p| {
                (0..3)
                    .map(|a| f64::from(pred[3 * p + a] - truth[3 * p + a]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .sum::<f64>()
            / s.picks.len() as f64;
        let rigid_moved = cnt[0] < n / 5;
        rows.push((
            format!(
                "{i}: obs {} goal {} picks {} pick_err {:.1} mm",
                if flat_obs { "flat" } else { "folded" },
                if rigid_moved { "moved" } else { "aligned" },
                s.picks.len(),
                pick_err * 1e3
            ),
            acc,
            cnt,
            pick_err,
        ));
    }
    // Per goal kind: mean end-point error over all particles, over those that stay, and at
    // the picked particles (what the place points are made of).
    let mut summary = [[0.0f64; 4]; 2];
    for (name, acc, cnt, pick_err) in &rows {
        println!(
            "{name}: stay {} net {:.1} zero {:.1} | move {} net {:.1} zero {:.1} mm",
            cnt[0],
            acc[0] / cnt[0].max(1) as f64 * 1e3,
            acc[1] / cnt[0].max(1) as f64 * 1e3,
            cnt[1],
            acc[2] / cnt[1].max(1) as f64 * 1e3,
            acc[3] / cnt[1].max(1) as f64 * 1e3
        );
        let k = usize::from(name.contains("goal moved"));
        summary[k][0] += (acc[0] + acc[2]) / (cnt[0] + cnt[1]) as f64 * 1e3;
        summary[k][1] += acc[0] / cnt[0].max(1) as f64 * 1e3;
        summary[k][2] += pick_err * 1e3;
        summary[k][3] += 1.0;
    }
    for (k, label) in ["aligned goals", "moved goals"].iter().enumerate() {
        let [all, stay, pick, m] = summary[k];
        let m = m.max(1.0);
        println!(
            "{label} ({m} samples): end-point error {:.1} mm, staying particles {:.1} mm, picked particles {:.1} mm",
            all / m,
            stay / m,
            pick / m
        );
    }
    Ok(())
}
