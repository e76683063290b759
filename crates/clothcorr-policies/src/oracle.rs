use clothcorr_sim::{Arm, PickPlace};
use clothcorr_tasks::{Decision, Observation, Policy, Privilege, TaskError};
use nalgebra::{Point3, Vector3};

/// Settings of [`OracleFlow`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleFlowParams {
    /// The second pick must be farther than this fraction of the towel's longer side from the
    /// first (FFAN falls back to one arm when its picks are close).
    pub min_pick_separation: f32,
    /// One arm only if the second pick's flow is shorter than this fraction of the first's…
    pub second_arm_min_ratio: f32,
    /// …or shorter than this, m (FabricFlowNet drops actions shorter than 10 px ≈ 15 mm).
    pub min_flow_m: f32,
    /// Stop (declare done) once the mean flow over particles is below this, m.
    pub done_mean_flow_m: f32,
}

impl Default for OracleFlowParams {
    fn default() -> Self {
        Self {
            min_pick_separation: 1.0 / 3.0,
            second_arm_min_ratio: 0.5,
            min_flow_m: 0.01,
            done_mean_flow_m: 0.003,
        }
    }
}

/// The ground-truth-flow oracle (`oracle-flow`): flow = goal − current per particle (privileged:
/// the particles' correspondence is known). Like FFAN's pick nets: the first pick is the particle
/// with the longest flow; the second the particle with the longest flow among those farther than
/// [`OracleFlowParams::min_pick_separation`] of the towel from the first; one arm if the second's
/// flow is short; each place = pick + flow (on the table). Repeats until the horizon or until the
/// mean flow is small.
#[derive(Debug, Clone, Default)]
pub struct OracleFlow {
    /// Its settings.
    pub params: OracleFlowParams,
}

impl OracleFlow {
    /// The oracle with `params`.
    pub fn new(params: OracleFlowParams) -> Self {
        Self { params }
    }

    /// The action for the given per-particle flow at the given positions.
    pub fn pick_place_from_flow(
        &self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        towel_side: f32,
    ) -> Option<PickPlace> {
        let p = &self.params;
        let len: Vec<f32> = flow.iter().map(|f| f.norm()).collect();
        let first = argmax(len.iter().copied().enumerate())?;
        if len[first] < p.min_flow_m {
            return None;
        }
        let arm = |k: usize| {
            let pick = positions[k];
            let goal = pick + flow[k];
            Arm { pick, place: Point3::new(goal.x, goal.y, 0.0) }
        };
        let second = longest_flow_apart(positions, &len, first, p.min_pick_separation * towel_side);
        Some(match second {
            Some(s) if len[s] >= p.min_flow_m && len[s] >= p.second_arm_min_ratio * len[first] => {
                PickPlace::two_arms(arm(first), arm(s))
            }
            _ => PickPlace { arms: vec![arm(first)] },
        })
    }
}

/// The particle with the longest flow (`len`: flow lengths) among those farther than `far` (m,
/// xy) from `first`: the oracle's second pick, and FFAN's with `second-pick=flow`.
pub fn longest_flow_apart(
    positions: &[Point3<f32>],
    len: &[f32],
    first: usize,
    far: f32,
) -> Option<usize> {
    let from = positions.get(first)?.xy();
    argmax(
        len.iter()
            .copied()
            .enumerate()
            .filter(|&(k, _)| positions.get(k).is_some_and(|q| (q.xy() - from).norm() > far)),
    )
}

fn argmax(values: impl Iterator<Item = (usize, f32)>) -> Option<usize> {
    // First index wins ties, so the choice is deterministic.
    values
        .fold(None, |best: Option<(usize, f32)>, (k, v)| match best {
            Some((_, b)) if b >= v => best,
            _ => Some((k, v)),
        })
        .map(|(k, _)| k)
}

impl Policy for OracleFlow {
    fn name(&self) -> &str {
        "oracle-flow"
    }

    fn reset(&mut self, _seed: u64) {}

    fn privileges(&self) -> Vec<Privilege> {
        vec![Privilege::FullState, Privilege::GroundTruthFlow]
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let (cur, goal) = (&obs.privileged.state.positions, &obs.privileged.goal.positions);
        if cur.len() != goal.len() {
            return Err(TaskError::ParticleCountMismatch {
                what: "goal state",
                expected: cur.len(),
                got: goal.len(),
            });
        }
        if cur.is_empty() {
            return Err(TaskError::Empty { what: "observed state" });
        }
        let flow: Vec<Vector3<f32>> = cur.iter().zip(goal).map(|(c, g)| g - c).collect();
        let mean = flow.iter().map(|f| f.norm()).sum::<f32>() / flow.len() as f32;
        if mean < self.params.done_mean_flow_m {
            return Ok(Decision::Done);
        }
        let side = (obs.privileged.mesh.rows.max(obs.privileged.mesh.cols) - 1) as f32
            * obs.privileged.mesh.spacing;
        Ok(match self.pick_place_from_flow(cur, &flow, side) {
            // A goal may lie partly outside the workspace: every point is kept inside it.
            Some(a) => Decision::Act(crate::ffan::clamp(a, obs)),
            None => Decision::Done,
        })
    }
}

/// Replays the actions that made the goal (`oracle-replay`), one per step, then declares done:
/// an upper bound on what pick-and-place reaches and a check that the simulator is deterministic.
#[derive(Debug, Clone, Default)]
pub struct OracleReplay;

impl Policy for OracleReplay {
    fn name(&self) -> &str {
        "oracle-replay"
    }

    fn reset(&mut self, _seed: u64) {}

    fn privileges(&self) -> Vec<Privilege> {
        vec![Privilege::GoalActions]
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        Ok(match obs.privileged.goal_actions.get(obs.history.len()) {
            Some(a) => Decision::Act(a.clone()),
            None => Decision::Done,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_longest_flow_and_a_far_second() {
        let positions: Vec<Point3<f32>> =
            (0..10).map(|k| Point3::new(k as f32 * 0.03, 0.0, 0.0)).collect();
        let mut flow = vec![Vector3::zeros(); 10];
        flow[0] = Vector3::new(0.2, 0.0, 0.0);
        flow[1] = Vector3::new(0.19, 0.0, 0.0); // long but next to the first: not the second pick
        flow[9] = Vector3::new(-0.15, 0.0, 0.0);
        let o = OracleFlow::default();
        let a = o.pick_place_from_flow(&positions, &flow, 0.27).unwrap();
        assert_eq!(a.arms.len(), 2);
        assert_eq!(a.arms[0].pick, positions[0]);
        assert!((a.arms[0].place - Point3::new(0.2, 0.0, 0.0)).norm() < 1e-6);
        assert_eq!(a.arms[1].pick, positions[9]);
        // The far particle's flow is short: one arm.
        flow[9] = Vector3::new(-0.05, 0.0, 0.0);
        assert_eq!(o.pick_place_from_flow(&positions, &flow, 0.27).unwrap().arms.len(), 1);
        // No flow: nothing to do.
        assert!(o.pick_place_from_flow(&positions, &[Vector3::zeros(); 10], 0.27).is_none());
    }
}
