//! Where does a flow-placed fold lose against the goal? With the goal's own pick particles
//! (privileged), places each at pick + flow at the pick, or at the pick's mirror image across
//! the fold line RANSAC fits to the whole flow (`clothcorr_geom::ransac_fold_line`), for the
//! ground-truth flow, for a 3DFlowNet's, and for the flow `ffan:pass2=aligned` ends with (after
//! its first pass and RANSAC; `PIPELINE=POLICY` for another `ffan` variant). `cargo run --release -p clothcorr-train --example
//! pick_diag -- SUITE [WEIGHTS]` (default `fold-val`, `models/flownet_aligned.safetensors`).

use std::sync::Arc;
use std::sync::Mutex;

use clothcorr_geom::{RansacConfig, ransac_fold_line_from_flow};
use clothcorr_policies::PolicyError;
use clothcorr_policies::config::FfanConfig;
use clothcorr_policies::ffan::net::NetFlow;
use clothcorr_policies::ffan::{FlowEstimator, GroundTruthFlow};
use clothcorr_sim::{Arm, PickPlace};
use clothcorr_tasks::{
    Decision, EpisodeOptions, Observation, Policy, Privilege, TaskError, default_suite_root,
    evaluate, load_or_generate,
};
use nalgebra::{Point3, Vector3};

/// The flow `ffan:pass2=aligned` ends with (first pass, RANSAC, the aligned-goal net's pass),
/// from the observation to the aligned goal.
struct PipelineFlow(clothcorr_policies::ffan::Ffan);

impl FlowEstimator for PipelineFlow {
    fn name(&self) -> &str {
        "pipeline"
    }
    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &clothcorr_sim::ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        Ok(self.0.plan(obs, goal, mesh)?.flow)
    }
}

struct TruePicks {
    name: String,
    flow: Box<dyn FlowEstimator>,
    fold_line: bool,
    fallbacks: Arc<Mutex<usize>>,
}

impl Policy for TruePicks {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self, _seed: u64) {}
    fn privileges(&self) -> Vec<Privilege> {
        vec![Privilege::FullState, Privilege::GoalActions]
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let Some(a) = obs.privileged.goal_actions.get(obs.history.len()) else {
            return Ok(Decision::Done);
        };
        let cur = &obs.privileged.state.positions;
        let flow: Vec<Vector3<f32>> =
            self.flow.flow(cur, &obs.privileged.goal.positions, obs.privileged.mesh)?;
        let config = RansacConfig { iterations: 200, inlier_threshold: 0.01, seed: 0 };
        let line = if self.fold_line {
            ransac_fold_line_from_flow(cur, &flow, 0.01, &config).ok().map(|f| f.line)
        } else {
            None
        };
        let arms = a
            .arms
            .iter()
            .map(|arm| {
                let k = (0..cur.len())
                    .min_by(|&i, &j| {
                        (cur[i] - arm.pick).norm().total_cmp(&(cur[j] - arm.pick).norm())
                    })
                    .unwrap_or(0);
                let g = match line {
                    Some(l) if l.folds(&cur[k]) => l.reflect(&cur[k]),
                    _ => {
                        if self.fold_line {
                            *self.fallbacks.lock().unwrap() += 1;
                        }
                        cur[k] + flow[k]
                    }
                };
                Arm { pick: cur[k], place: Point3::new(g.x, g.y, 0.0) }
            })
            .collect();
        Ok(Decision::Act(PickPlace { arms }))
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).cloned().unwrap_or_else(|| "fold-val".into());
    let weights =
        args.get(2).cloned().unwrap_or_else(|| "models/flownet_aligned.safetensors".into());
    let (suite, _) = load_or_generate(&default_suite_root(), &name)?;
    // PIPELINE=POLICY: the ffan variant whose final flow and alignment are measured.
    let pipeline = std::env::var("PIPELINE").unwrap_or_else(|_| "ffan:pass2=aligned".into());
    let modes =
        [("gt", false), ("gt", true), ("net", false), ("net", true), (pipeline.as_str(), false)];
    for (flow, fold_line) in modes {
        let fallbacks = Arc::new(Mutex::new(0));
        let e = evaluate(
            &suite,
            &|| {
                let estimator: Box<dyn FlowEstimator> = match flow {
                    "gt" => Box::new(GroundTruthFlow),
                    "net" => Box::new(NetFlow::load(weights.as_ref())?),
                    policy => {
                        let config = FfanConfig::resolve(policy)
                            .map_err(|e| PolicyError::from(e).at(policy))?;
                        Box::new(PipelineFlow(clothcorr_policies::ffan::make_ffan(&config)?))
                    }
                };
                Ok(Box::new(TruePicks {
                    name: format!(
                        "true picks, {flow} flow, place {}",
                        if fold_line { "across the fold line" } else { "pick + flow" }
                    ),
                    flow: estimator,
                    fold_line,
                    fallbacks: fallbacks.clone(),
                }))
            },
            &EpisodeOptions::default(),
            None,
        )?;
        let s = &e.summary.particle_distance_mm;
        println!(
            "{name}: {}: {:.2} ± {:.2} mm (median {:.2}), {} arms placed by flow",
            e.policy,
            s.mean,
            s.std,
            s.median,
            fallbacks.lock().unwrap()
        );
    }
    // How far RANSAC's `goal_from_obs` moves the observed particles on these goals (an aligned
    // goal's right answer is the identity).
    let mut ffan = clothcorr_policies::ffan::make_ffan(&FfanConfig::resolve(&pipeline)?)?;
    let mut moved_mm: Vec<f32> = Vec::new();
    for case in &suite.cases {
        let (start, goal) = (&case.start, &case.goal);
        let t = ffan.plan(&start.positions, &goal.positions, &suite.mesh)?.goal_from_obs;
        let d = start.positions.iter().map(|p| (t * p - p).norm()).sum::<f32>()
            / start.positions.len() as f32;
        moved_mm.push(d * 1e3);
    }
    println!(
        "{name}: RANSAC's goal_from_obs moves the observed particles by a mean {:.2} mm ({})",
        moved_mm.iter().sum::<f32>() / moved_mm.len() as f32,
        quantiles(moved_mm)
    );
    // The aligned-goal net's own RANSAC on the raw goal: its inlier share and turn.
    let mut net = NetFlow::load(weights.as_ref())?;
    let (mut shares, mut yaws) = (Vec::new(), Vec::new());
    for case in &suite.cases {
        let (start, goal) = (&case.start.positions, &case.goal.positions);
        let flow = net.flow(start, goal, &suite.mesh)?;
        let config = clothcorr_policies::ffan::FfanParams::default().ransac;
        let (t, n) = clothcorr_policies::ffan::align_planar(start, &flow, &config)?;
        shares.push(n as f32 / start.len() as f32);
        yaws.push(clothcorr_policies::ffan::yaw_deg(&t).abs());
    }
    for (what, v) in [("inlier share", shares), ("|yaw| (deg)", yaws)] {
        println!("{name}: the aligned-goal net's RANSAC on the raw goal, {what}: {}", quantiles(v));
    }
    Ok(())
}

/// "min …, 10 % …, median …, 90 % …, max …" of `v`.
fn quantiles(mut v: Vec<f32>) -> String {
    v.sort_by(f32::total_cmp);
    let q = |f: f32| v.get(((v.len().max(1) - 1) as f32 * f).round() as usize).copied();
    let show = |x: Option<f32>| x.map_or("-".to_owned(), |x| format!("{x:.2}"));
    format!(
        "min {}, 10 % {}, median {}, 90 % {}, max {}",
        show(q(0.0)),
        show(q(0.1)),
        show(q(0.5)),
        show(q(0.9)),
        show(q(1.0))
    )
}
