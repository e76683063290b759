//! How well do 3DPickNet1/2 find the picks, and does PickNet2 tell one arm from two? On the
//! validation split of a fold dataset, with ground-truth flow: the first pick's distance to the
//! nearest true pick, and PickNet2's arm score (its best probability for a sigmoid net, its
//! particles' mass for a softmax one) for one- and two-arm samples, with the share each
//! threshold gets right (a second pick closer than `min_separation` to the first counts as a
//! score of 0: FFAN then uses one arm). `cargo run --release -p clothcorr-train --example arms_diag -- DATA
//! PICKNET1 PICKNET2 [SAMPLES]`
//! (`FLAT=1`: flat observations only; `FLOW=WEIGHTS`: a 3DFlowNet's flow on the raw goal
//! instead of the ground truth).

use clothcorr_nets::models::PickOutput;
use clothcorr_policies::ffan::net::NetPicks;
use clothcorr_tasks::FoldData;
use nalgebra::{Point3, Vector3};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 4, "usage: arms_diag DATA PICKNET1 PICKNET2 [SAMPLES]");
    let data = FoldData::load(args[1].as_ref(), None)?;
    let mut nets = NetPicks::load_files([args[2].clone().into(), args[3].clone().into()])?
        .ok_or_else(|| anyhow::anyhow!("no pick nets at {} / {}", args[2], args[3]))?;
    let limit: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(400);
    let (_, val) = data.split(0.1);
    let (mut first_mm, mut scores): (Vec<f32>, [Vec<f32>; 2]) = (Vec::new(), Default::default());
    let mut output = PickOutput::Sigmoid;
    // FLOW=WEIGHTS: a 3DFlowNet's estimate (on the raw goal) instead of the ground truth.
    let mut net = match std::env::var_os("FLOW") {
        Some(w) => Some(clothcorr_policies::ffan::net::NetFlow::load(w.as_ref())?),
        None => None,
    };
    // FLAT=1: only samples whose observation is the flat towel (as every folding suite starts).
    let flat_only = std::env::var_os("FLAT").is_some();
    for i in val.take(limit) {
        let s = &data.samples[i];
        let z_span = s.obs.chunks_exact(3).map(|p| p[2]).fold(f32::MIN, f32::max)
            - s.obs.chunks_exact(3).map(|p| p[2]).fold(f32::MAX, f32::min);
        if flat_only && z_span > 1e-3 {
            continue;
        }
        let pts: Vec<Point3<f32>> =
            s.obs.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect();
        let goal: Vec<Point3<f32>> =
            s.goal.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect();
        let flow: Vec<Vector3<f32>> = match net.as_mut() {
            Some(net) => {
                use clothcorr_policies::ffan::FlowEstimator;
                net.flow(&pts, &goal, &data.mesh)?
            }
            None => s.flow().chunks_exact(3).map(|f| Vector3::new(f[0], f[1], f[2])).collect(),
        };
        let sc = nets.scores(&pts, &flow, &goal, &data.mesh)?;
        output = sc.output;
        let d = s.picks.iter().map(|&p| (pts[p] - pts[sc.first]).norm()).fold(f32::MAX, f32::min);
        first_mm.push(d * 1e3);
        // A second pick within `min_separation` of the first is one arm whatever the score.
        let apart = (pts[sc.second].xy() - pts[sc.first].xy()).norm() >= nets.min_separation;
        scores[s.picks.len().clamp(1, 2) - 1].push(if apart { sc.arm_score() } else { 0.0 });
    }
    first_mm.sort_by(f32::total_cmp);
    let q = |v: &[f32], f: f32| v[((v.len() - 1) as f32 * f).round() as usize];
    println!(
        "{} samples ({output:?}): first pick to the nearest true pick: mean {:.1} mm, median {:.1}, 90 % {:.1}; within 7 mm {:.0} %",
        first_mm.len(),
        first_mm.iter().sum::<f32>() / first_mm.len() as f32,
        q(&first_mm, 0.5),
        q(&first_mm, 0.9),
        100.0 * first_mm.iter().filter(|&&d| d <= 7.0).count() as f32 / first_mm.len() as f32
    );
    for (arms, v) in scores.iter_mut().enumerate() {
        v.sort_by(f32::total_cmp);
        if !v.is_empty() {
            println!(
                "{} arm(s), {} samples: arm score 10 % {:.3}, median {:.3}, 90 % {:.3}",
                arms + 1,
                v.len(),
                q(v, 0.1),
                q(v, 0.5),
                q(v, 0.9)
            );
        }
    }
    for t in [0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7] {
        let right = scores[0].iter().filter(|&&s| s < t).count()
            + scores[1].iter().filter(|&&s| s >= t).count();
        println!(
            "threshold {t}: {:.0} % of arm counts right",
            100.0 * right as f32 / (scores[0].len() + scores[1].len()) as f32
        );
    }
    Ok(())
}
