//! Where does a flow-placed fold lose against the goal? With the goal's own pick particles
//! (privileged), places each at pick + flow at the pick, or at the pick's mirror image across
//! the fold line RANSAC fits to the whole flow (`clothcorr_geom::ransac_fold_line`), for the
//! ground-truth flow and for a 3DFlowNet's. `cargo run --release -p clothcorr-agents --example
//! pick_diag -- SUITE [WEIGHTS]` (default `fold-val`, `models/flownet_aligned.safetensors`).

use std::sync::Arc;
use std::sync::Mutex;

use clothcorr_agents::ffan::net::NetFlow;
use clothcorr_agents::ffan::{FlowEstimator, GroundTruthFlow};
use clothcorr_geom::{RansacConfig, ransac_fold_line_from_flow};
use clothcorr_sim::{Arm, PickPlace};
use clothcorr_tasks::{
    Decision, EpisodeOptions, Observation, Policy, TaskError, default_suite_root, evaluate,
    load_or_generate,
};
use nalgebra::{Point3, Vector3};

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
    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let Some(a) = obs.goal_actions.get(obs.history.len()) else { return Ok(Decision::Done) };
        let cur = &obs.state.positions;
        let flow: Vec<Vector3<f32>> = self.flow.flow(cur, &obs.goal.positions, obs.mesh)?;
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
    for (flow, fold_line) in [("gt", false), ("gt", true), ("net", false), ("net", true)] {
        let fallbacks = Arc::new(Mutex::new(0));
        let e = evaluate(
            &suite,
            &|| {
                let estimator: Box<dyn FlowEstimator> = if flow == "gt" {
                    Box::new(GroundTruthFlow)
                } else {
                    Box::new(NetFlow::load(weights.as_ref())?)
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
    Ok(())
}
