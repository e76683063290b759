//! How far FFAN's RANSAC alignment on the estimated flow lands from the alignment on the
//! ground-truth flow, on the validation split's moved goals (`--rotate-fraction` samples: under a fifth of the particles stay), for a
//! few inlier thresholds ε and sample counts m: the mean distance between the two transforms'
//! images of the observed particles, and their yaw difference. Chooses FFAN's RANSAC settings on
//! validation data instead of on the test suites. `cargo run --release -p clothcorr-train
//! --example align_diag -- DATA WEIGHTS`.

use clothcorr_geom::RansacConfig;
use clothcorr_policies::ffan::net::NetFlow;
use clothcorr_policies::ffan::{FlowEstimator, GroundTruthFlow, align_planar, yaw_deg};
use clothcorr_tasks::FoldData;
use nalgebra::Point3;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 3, "usage: align_diag DATA WEIGHTS");
    let data = FoldData::load(args[1].as_ref(), None)?;
    let mut net = NetFlow::load(args[2].as_ref())?;
    let (_, val) = data.split(0.1);
    let settings: Vec<(usize, f32)> =
        [(200, 0.005), (200, 0.01), (200, 0.02), (200, 0.03), (1000, 0.01), (1000, 0.02)].to_vec();
    let mut sums = vec![(0.0f64, 0.0f64, 0usize, 0usize); settings.len()];
    let mut cases = 0;
    for i in val {
        let s = &data.samples[i];
        // A moved goal (as `flow_diag` tells them): under a fifth of the particles stay put.
        let flow = s.flow();
        let staying = flow.chunks_exact(3).filter(|f| f.iter().map(|x| x * x).sum::<f32>() < 1e-4);
        if staying.count() >= flow.len() / 15 {
            continue;
        }
        let pts = |v: &[f32]| -> Vec<Point3<f32>> {
            v.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect()
        };
        let (obs, goal) = (pts(&s.obs), pts(&s.goal));
        let truth = GroundTruthFlow.flow(&obs, &goal, &data.mesh)?;
        let estimate = net.flow(&obs, &goal, &data.mesh)?;
        let reference = RansacConfig { iterations: 200, inlier_threshold: 0.01, seed: 0 };
        let (t_gt, _) = align_planar(&obs, &truth, &reference)?;
        let mut line = format!("{i}: goal yaw {:6.1}°", yaw_deg(&t_gt));
        for (k, &(iterations, eps)) in settings.iter().enumerate() {
            let config = RansacConfig { iterations, inlier_threshold: eps, seed: 0 };
            let (t, _) = align_planar(&obs, &estimate, &config)?;
            let dist: f64 = obs.iter().map(|p| f64::from((t * p - t_gt * p).norm())).sum::<f64>()
                / obs.len() as f64;
            let d_yaw = (yaw_deg(&t) - yaw_deg(&t_gt) + 540.0).rem_euclid(360.0) - 180.0;
            sums[k].0 += dist * 1e3;
            sums[k].1 += f64::from(d_yaw.abs());
            sums[k].2 += usize::from(d_yaw.abs() > 15.0);
            // Off by a quarter turn or a half: the towel's symmetry, which a flat observation
            // cannot resolve.
            let quarter = (d_yaw.abs() + 45.0).rem_euclid(90.0) - 45.0;
            sums[k].3 += usize::from(d_yaw.abs() > 15.0 && quarter.abs() <= 15.0);
            line += &format!(" | {:6.1} mm {:6.1}°", dist * 1e3, d_yaw);
        }
        println!("{line}");
        cases += 1;
    }
    println!("{cases} moved goals; mean alignment error against the ground-truth-flow alignment:");
    for ((iterations, eps), (d, a, off, quarter)) in settings.iter().zip(&sums) {
        println!(
            "  m = {iterations:4}, ε = {:4.1} cm: {:6.1} mm, yaw {:5.1}°, {off} off by > 15° \
             ({quarter} of them by a multiple of 90° ± 15°)",
            eps * 100.0,
            d / cases.max(1) as f64,
            a / cases.max(1) as f64
        );
    }
    Ok(())
}
