//! Does the goal look aligned after FFAN's RANSAC? On the validation split (aligned and turned
//! goals, `gen --rotate-fraction`), for aligned goals and for turned ones whose alignment came out
//! right (yaw within 15° of the ground-truth flow's alignment) or wrong: the share of observed
//! particles with a point of the aligned goal within 6 mm (`ffan::refine::staying_particles`),
//! and how far the flows of the first net and of the aligned-goal net lie apart on the aligned
//! goal. Both were tried as gates for `ffan:pass2=aligned` (README). `cargo run --release -p
//! clothcorr-train --example gate_diag -- DATA WEIGHTS ALIGNED_WEIGHTS`.

use clothcorr_policies::ffan::net::NetFlow;
use clothcorr_policies::ffan::refine::staying_particles;
use clothcorr_policies::ffan::{FfanParams, FlowEstimator, GroundTruthFlow, align_planar, yaw_deg};
use clothcorr_tasks::FoldData;
use nalgebra::Point3;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 4, "usage: gate_diag DATA WEIGHTS ALIGNED_WEIGHTS");
    let data = FoldData::load(args[1].as_ref(), None)?;
    let mut net = NetFlow::load(args[2].as_ref())?;
    let mut specialist = NetFlow::load(args[3].as_ref())?;
    let mut disagreement: [Vec<f32>; 3] = Default::default();
    let config = FfanParams::default().ransac;
    let (_, val) = data.split(0.1);
    let mut groups: [Vec<f32>; 3] = Default::default();
    for i in val {
        let s = &data.samples[i];
        let pts = |v: &[f32]| -> Vec<Point3<f32>> {
            v.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect()
        };
        let (obs, goal) = (pts(&s.obs), pts(&s.goal));
        let truth = GroundTruthFlow.flow(&obs, &goal, &data.mesh)?;
        let (t_gt, _) = align_planar(&obs, &truth, &config)?;
        let (t, _) = align_planar(&obs, &net.flow(&obs, &goal, &data.mesh)?, &config)?;
        let aligned: Vec<Point3<f32>> = goal.iter().map(|g| t.inverse() * g).collect();
        let (staying, _) = staying_particles(&obs, &aligned, 0.006)?;
        let share = staying.iter().filter(|&&x| x).count() as f32 / obs.len() as f32;
        let turned = yaw_deg(&t_gt).abs() > 1.0 || t_gt.translation.vector.norm() > 1e-3;
        let d_yaw = (yaw_deg(&t) - yaw_deg(&t_gt) + 540.0).rem_euclid(360.0) - 180.0;
        let group = match (turned, d_yaw.abs() <= 15.0) {
            (false, _) => 0,
            (true, true) => 1,
            (true, false) => 2,
        };
        groups[group].push(share);
        let a = net.flow(&obs, &aligned, &data.mesh)?;
        let b = specialist.flow(&obs, &aligned, &data.mesh)?;
        let d = a.iter().zip(&b).map(|(x, y)| (x - y).norm()).sum::<f32>() / a.len() as f32;
        disagreement[group].push(d * 1e3);
    }
    let names = ["aligned goals", "turned, aligned right", "turned, aligned wrong"];
    let rows = [("staying share", groups), ("the two nets' flows differ by (mm)", disagreement)];
    for (what, values) in rows {
        for (name, mut v) in names.into_iter().zip(values) {
            v.sort_by(f32::total_cmp);
            let q = |f: f32| v.get(((v.len() as f32 - 1.0) * f).round() as usize).copied();
            println!(
                "{name} ({}): {what} min {:?}, 10 % {:?}, median {:?}, 90 % {:?}, max {:?}",
                v.len(),
                q(0.0),
                q(0.1),
                q(0.5),
                q(0.9),
                q(1.0)
            );
        }
    }
    Ok(())
}
