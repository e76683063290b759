//! Choosing among the pick nets' candidate actions by simulating each (`ffan:look=N`).
//!
//! **Privileged**: the lookahead runs the true dynamics (the simulator, from the true full
//! state), which a robot does not have; it is an upper bound for what a learned dynamics model
//! (VCD's planning) could add to FFAN, not part of the thesis' method. What it aims at is not
//! privileged: each candidate is scored by how far its simulated result lies from the
//! *estimated* goal, observation + estimated flow, so the correspondences stay FFAN's own.
//!
//! Why: with the goal's own picks, the estimated flow places them within 4.24 mm on
//! `fold-aligned`, while the nets' picks reach 8–12 mm (docs/findings.md): which particle to
//! pick, and with one arm or two, is a question of dynamics that the goal cloud answers only
//! weakly.

use clothcorr_sim::{ClothSim, ClothState, PickPlace, SimParams, TowelParams};
use clothcorr_tasks::TaskError;

use crate::PolicyError;
use nalgebra::Point3;
use rayon::prelude::*;

/// How many candidates the lookahead tries (`look=N`: N first picks, each with one arm and
/// with each of PickNet2's N best second picks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LookaheadParams {
    /// PickNet1's best particles tried as the first pick.
    pub firsts: usize,
    /// PickNet2's best particles (given each first) tried as a second arm, besides one arm.
    pub seconds: usize,
}

impl LookaheadParams {
    /// `look=N`: N firsts × (one arm + N seconds).
    pub fn square(n: usize) -> Self {
        Self { firsts: n, seconds: n }
    }
}

/// What the lookahead found: the index of the chosen candidate and every candidate's score.
#[derive(Debug, Clone)]
pub struct LookaheadChoice {
    /// The index in the candidates of the lowest score (the first of equal ones).
    pub best: usize,
    /// Mean distance of each candidate's simulated result from the target, m.
    pub scores: Vec<f32>,
}

/// Simulates every candidate from `state` (in parallel) and returns the one whose result lies
/// nearest `target` (mean particle distance). Errors: no candidates, a target of another
/// length, or a simulation that fails.
pub fn best_by_simulation(
    towel: &TowelParams,
    params: &SimParams,
    state: &ClothState,
    candidates: &[PickPlace],
    target: &[Point3<f32>],
) -> Result<LookaheadChoice, TaskError> {
    if candidates.is_empty() {
        return Err(PolicyError::NoCandidates.at("ffan:look"));
    }
    if target.len() != state.positions.len() {
        return Err(TaskError::ParticleCountMismatch {
            what: "lookahead target",
            expected: state.positions.len(),
            got: target.len(),
        });
    }
    let mesh = towel.mesh()?;
    let scores = candidates
        .par_iter()
        .map(|a| -> Result<f32, TaskError> {
            let mut sim = ClothSim::new(mesh.clone(), towel.mass, params.clone(), state)?;
            sim.pick_place(a)?;
            let end = sim.state();
            let total: f32 = end.positions.iter().zip(target).map(|(p, t)| (p - t).norm()).sum();
            Ok(total / target.len() as f32)
        })
        .collect::<Result<Vec<f32>, TaskError>>()?;
    // The first of equal scores wins, so the nets' own choice (candidate 0) breaks ties.
    let best = scores
        .iter()
        .enumerate()
        .fold((0, f32::INFINITY), |b, (k, &s)| if s < b.1 { (k, s) } else { b })
        .0;
    Ok(LookaheadChoice { best, scores })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_sim::{ClothMesh, scene};

    fn small() -> (TowelParams, SimParams, ClothState, ClothMesh) {
        let towel = TowelParams { rows: 10, cols: 10, ..TowelParams::default() };
        let mesh = towel.mesh().unwrap();
        let params = SimParams::default();
        let state = scene::flat(&mesh, &params);
        (towel, params, state, mesh)
    }

    #[test]
    fn the_candidate_that_makes_the_target_wins() {
        let (towel, params, flat, mesh) = small();
        let corner = flat.positions[0];
        let centre = scene::xy_centroid(&flat);
        let fold = PickPlace::one_arm(corner, Point3::new(centre.x, centre.y, 0.0));
        let other = PickPlace::one_arm(
            flat.positions[mesh.len() - 1],
            Point3::new(centre.x, centre.y, 0.0),
        );
        let target = clothcorr_tasks::goals::apply_actions(
            &towel,
            &params,
            &flat,
            std::slice::from_ref(&fold),
        )
        .unwrap();
        let choice =
            best_by_simulation(&towel, &params, &flat, &[other, fold], &target.positions).unwrap();
        assert_eq!(choice.best, 1, "{:?}", choice.scores);
        assert!(choice.scores[1] < 1e-6 && choice.scores[0] > 0.01, "{:?}", choice.scores);
    }

    #[test]
    fn bad_input_is_an_error() {
        let (towel, params, flat, _) = small();
        assert!(best_by_simulation(&towel, &params, &flat, &[], &flat.positions).is_err());
        let a = PickPlace::one_arm(flat.positions[0], flat.positions[5]);
        assert!(best_by_simulation(&towel, &params, &flat, &[a], &flat.positions[1..]).is_err());
    }
}
