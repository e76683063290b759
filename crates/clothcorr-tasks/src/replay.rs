//! Replaying an episode from its recorded actions. The simulator is deterministic (the same
//! start and actions give the same bits), so the action list an `eval --json` file keeps is
//! enough to get back every state the episode went through: for pictures, GIFs and the metrics
//! after each action, without storing states in the results.

use clothcorr_sim::{ClothSim, ClothState, PickPlace};

use crate::TaskError;
use crate::metrics::EpisodeMetrics;
use crate::policy::CaseResult;
use crate::suite::{Case, Suite};

/// How far (mm) a replayed end state's particle distance may be from the recorded one. The
/// replay is bit-identical on the same build; this only absorbs the JSON's decimal rounding.
pub const REPLAY_TOLERANCE_MM: f32 = 1e-3;

/// The start of `case` and the state after each of `actions`, simulated as `eval` simulates
/// them (`policy` names who chose the actions, for errors).
pub fn replay(
    suite: &Suite,
    case: &Case,
    actions: &[PickPlace],
    policy: &str,
) -> Result<Vec<ClothState>, TaskError> {
    // Built exactly as `run_episode` builds its simulator, so the replay is bit-identical.
    let mut sim =
        ClothSim::new(suite.mesh.clone(), suite.towel.mass, suite.params.clone(), &case.start)?;
    let mut states = Vec::with_capacity(actions.len() + 1);
    states.push(case.start.clone());
    for (step, action) in actions.iter().enumerate() {
        sim.pick_place(action).map_err(|source| TaskError::ActionRejected {
            policy: policy.to_owned(),
            step,
            case: case.id.clone(),
            source,
        })?;
        states.push(sim.state());
    }
    Ok(states)
}

/// The metrics of each of `states` (the start first) against the case's goal.
pub fn step_metrics(
    suite: &Suite,
    case: &Case,
    states: &[ClothState],
) -> Result<Vec<EpisodeMetrics>, TaskError> {
    states
        .iter()
        .map(|s| EpisodeMetrics::measure(&suite.mesh, &case.start, s, &case.goal))
        .collect()
}

/// Refuses a replay whose end state is not the one `recorded` measured.
pub fn check_replay(recorded: &CaseResult, end: &EpisodeMetrics) -> Result<(), TaskError> {
    let (replayed_mm, recorded_mm) = (end.particle_distance_mm, recorded.particle_distance_mm);
    // A NaN on either side is a mismatch too.
    let close = (replayed_mm - recorded_mm).abs() <= REPLAY_TOLERANCE_MM;
    if close {
        Ok(())
    } else {
        Err(TaskError::ReplayMismatch {
            case: recorded.id.clone(),
            actions: recorded.action_list.len(),
            replayed_mm,
            recorded_mm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::suite::{generate_suite, suite_spec};
    use clothcorr_sim::{SimParams, TowelParams};

    fn one_case_suite() -> Suite {
        let spec = crate::SuiteSpec { count: 1, ..*suite_spec("fold-aligned").unwrap() };
        generate_suite(&spec, &TowelParams::default(), &SimParams::default(), None).unwrap()
    }

    #[test]
    fn replaying_the_goal_actions_reaches_the_goal_bit_for_bit() {
        let suite = one_case_suite();
        let case = &suite.cases[0];
        let states = replay(&suite, case, &case.goal_actions, "test").unwrap();
        assert_eq!(states.len(), case.goal_actions.len() + 1);
        assert_eq!(states[0], case.start);
        assert_eq!(states.last().unwrap().positions, case.goal.positions);
        let steps = step_metrics(&suite, case, &states).unwrap();
        assert_eq!(steps.last().unwrap().particle_distance_mm, 0.0);
        assert_eq!(steps.len(), states.len());
    }

    #[test]
    fn a_replay_that_ends_elsewhere_is_refused() {
        let suite = one_case_suite();
        let case = &suite.cases[0];
        let states = replay(&suite, case, &case.goal_actions, "test").unwrap();
        let end = *step_metrics(&suite, case, &states).unwrap().last().unwrap();
        let mut recorded = crate::CaseResult {
            id: case.id.clone(),
            particle_distance_mm: 0.0,
            particle_distance_sym_mm: 0.0,
            particle_distance_aligned_mm: 0.0,
            particle_distance_aligned_sym_mm: 0.0,
            ni: end.ni,
            coverage: end.coverage,
            actions: case.goal_actions.len(),
            policy_ms: 0.0,
            sim_ms: 0.0,
            covered_area_m2: end.covered_area_m2,
            goal_rotation_deg: 0.0,
            action_list: case.goal_actions.clone(),
            subgoals: 0,
        };
        check_replay(&recorded, &end).unwrap();
        recorded.particle_distance_mm = 12.5;
        let err = check_replay(&recorded, &end).unwrap_err().to_string();
        assert!(err.contains("12.5 mm") && err.contains("rerun `clothcorr eval`"), "{err}");
    }
}
