//! The fold generators the learned folding methods are trained on, by name.
//!
//! `centre` is the original one ([`goals::random_fold_action`]): a boundary particle pulled
//! towards (and past) the towel's centre, so nearly every place lies on the line from the pick
//! to the centre. `wide` draws from a much broader family, FabricFlowNet-style: corner-biased
//! picks placed anywhere on or beside the towel, folds along arbitrary lines with one or two
//! arms, two arms with independent folds, and starts that are already folded once or twice.

use clothcorr_sim::{
    Arm, ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams, scene,
};
use nalgebra::{Point3, Vector2};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::TaskError;
use crate::goals::{self, biased_particle, clamp_to_workspace};

/// Which fold generator makes a dataset's actions (and folded starts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FoldGenerator {
    /// A boundary particle pulled towards the centre ([`goals::random_fold_action`]); starts:
    /// flat (50 %) or one such fold (50 %). The data every model before `wide` was trained on.
    #[default]
    Centre,
    /// The broad family ([`wide_fold_action`]); starts: flat (40 %), one wide fold (40 %) or
    /// two (20 %).
    Wide,
}

impl FoldGenerator {
    /// The name `--generator` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Centre => "centre",
            Self::Wide => "wide",
        }
    }

    /// A random folding action on `state` and the picked particle of each arm.
    pub fn action(
        self,
        mesh: &ClothMesh,
        state: &ClothState,
        params: &SimParams,
        rng: &mut ChaCha8Rng,
    ) -> (PickPlace, Vec<usize>) {
        match self {
            Self::Centre => goals::random_fold_action_indexed(mesh, state, params, rng),
            Self::Wide => wide_fold_action(mesh, state, params, rng),
        }
    }

    /// A start state for a fold sample: the flat towel or the flat towel after this
    /// generator's folds.
    pub fn start(
        self,
        towel: &TowelParams,
        params: &SimParams,
        rng: &mut ChaCha8Rng,
    ) -> Result<ClothState, TaskError> {
        let mesh = towel.mesh()?;
        let flat = scene::flat(&mesh, params);
        let folds = match self {
            Self::Centre => usize::from(!rng.random_bool(0.5)),
            Self::Wide => match rng.random::<f32>() {
                u if u < 0.4 => 0,
                u if u < 0.8 => 1,
                _ => 2,
            },
        };
        if folds == 0 {
            return Ok(flat);
        }
        if self == Self::Centre {
            // Exactly the draws `clothcorr gen --kind fold` made before generators had names.
            let a = goals::random_fold_action(&mesh, &flat, params, rng);
            return goals::apply_actions(towel, params, &flat, &[a]);
        }
        let mut sim = ClothSim::new(mesh.clone(), towel.mass, params.clone(), &flat)?;
        for _ in 0..folds {
            let (a, _) = self.action(&mesh, &sim.state(), params, rng);
            sim.pick_place(&a)?;
        }
        Ok(sim.state())
    }
}

/// The towel's current xy bounding box, (min, max).
fn xy_bounds(state: &ClothState) -> (Vector2<f32>, Vector2<f32>) {
    let mut lo = Vector2::repeat(f32::INFINITY);
    let mut hi = Vector2::repeat(f32::NEG_INFINITY);
    for p in &state.positions {
        lo = lo.inf(&p.xy().coords);
        hi = hi.sup(&p.xy().coords);
    }
    (lo, hi)
}

fn arm(pick: Point3<f32>, place: Vector2<f32>, params: &SimParams) -> Arm {
    Arm {
        pick: clamp_to_workspace(pick, params),
        place: clamp_to_workspace(Point3::new(place.x, place.y, 0.0), params),
    }
}

/// A place anywhere on or beside the towel: uniform over its xy bounding box grown by 20 % of
/// its size on every side.
fn place_anywhere(state: &ClothState, rng: &mut ChaCha8Rng) -> Vector2<f32> {
    let (lo, hi) = xy_bounds(state);
    let margin = 0.2 * (hi - lo);
    let (lo, hi) = (lo - margin, hi + margin);
    Vector2::new(rng.random_range(lo.x..=hi.x), rng.random_range(lo.y..=hi.y))
}

/// A fold along a random line: the line's normal at a uniform angle, through a point up to 60 %
/// of the half-extent from the centroid; one or two biased particles on its far side are each
/// carried U(60, 100) % of the way to their mirror image across it. `None` when no biased draw
/// lands on the far side.
fn line_fold(
    mesh: &ClothMesh,
    state: &ClothState,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> Option<(PickPlace, Vec<usize>)> {
    let (lo, hi) = xy_bounds(state);
    let centre = scene::xy_centroid(state).xy().coords;
    let angle = rng.random_range(0.0..std::f32::consts::TAU);
    let normal = Vector2::new(angle.cos(), angle.sin());
    let half = 0.5 * (hi - lo).abs().max();
    let through = centre + normal * rng.random_range(-0.6..0.6) * half;
    // Signed distance from the line; the particles folded over lie on its positive side.
    let side = |p: &Point3<f32>| (p.xy().coords - through).dot(&normal);
    let two = rng.random_bool(0.5);
    let t: f32 = rng.random_range(0.6..=1.0);
    let mut arms = Vec::new();
    let mut picks = Vec::new();
    for _ in 0..32 {
        let k = biased_particle(mesh, rng);
        let p = state.positions[k];
        let s = side(&p);
        let far_enough =
            picks.iter().all(|&q: &usize| (state.positions[q].xy() - p.xy()).norm() > 0.25 * half);
        if s > 0.01 && far_enough {
            let mirror = p.xy().coords - 2.0 * s * normal;
            arms.push(arm(p, p.xy().coords + (mirror - p.xy().coords) * t, params));
            picks.push(k);
            if arms.len() == 1 + usize::from(two) {
                break;
            }
        }
    }
    (!arms.is_empty()).then_some((PickPlace { arms }, picks))
}

/// One action of the `wide` family, from `state`:
/// - 25 %: one corner-biased pick placed anywhere on or beside the towel;
/// - 35 %: a fold along a random line, one or two arms ([`line_fold`]);
/// - 20 %: two arms, independent corner-biased picks a third of the towel apart, each placed
///   anywhere on or beside the towel;
/// - 20 %: the `centre` family's fold ([`goals::random_fold_action_indexed`]).
pub fn wide_fold_action(
    mesh: &ClothMesh,
    state: &ClothState,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> (PickPlace, Vec<usize>) {
    let u: f32 = rng.random();
    if u < 0.25 {
        let k = biased_particle(mesh, rng);
        let place = place_anywhere(state, rng);
        return (PickPlace { arms: vec![arm(state.positions[k], place, params)] }, vec![k]);
    }
    if u < 0.6 {
        if let Some(fold) = line_fold(mesh, state, params, rng) {
            return fold;
        }
    } else if u < 0.8 {
        let side = (mesh.cols.max(mesh.rows) - 1) as f32 * mesh.spacing;
        let first = biased_particle(mesh, rng);
        let p1 = state.positions[first];
        let one = arm(p1, place_anywhere(state, rng), params);
        for _ in 0..32 {
            let second = biased_particle(mesh, rng);
            let p2 = state.positions[second];
            if (p2.xy() - p1.xy()).norm() > side / 3.0 {
                let two = arm(p2, place_anywhere(state, rng), params);
                return (PickPlace::two_arms(one, two), vec![first, second]);
            }
        }
        return (PickPlace { arms: vec![one] }, vec![first]);
    }
    goals::random_fold_action_indexed(mesh, state, params, rng)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Angle (degrees) between the first arm's place direction and the line to the centre.
    fn angle_to_centre(state: &ClothState, a: &PickPlace) -> f32 {
        let c = scene::xy_centroid(state).xy().coords;
        let arm = a.arms[0];
        let (d, e) = (arm.place.xy().coords - arm.pick.xy().coords, c - arm.pick.xy().coords);
        (d.dot(&e) / (d.norm() * e.norm()).max(1e-9)).clamp(-1.0, 1.0).acos().to_degrees()
    }

    fn median(mut v: Vec<f32>) -> f32 {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    }

    #[test]
    fn wide_actions_are_valid_seeded_and_broader_than_centre() {
        let towel = TowelParams::default();
        let mesh = towel.mesh().unwrap();
        let params = SimParams::default();
        let flat = scene::flat(&mesh, &params);
        let mut angles = [Vec::new(), Vec::new()];
        let mut two_arms = 0;
        for seed in 0..400 {
            for (g, generator) in
                [FoldGenerator::Centre, FoldGenerator::Wide].into_iter().enumerate()
            {
                let (a, picks) = generator.action(&mesh, &flat, &params, &mut goals::rng(seed, 9));
                a.validate(&params).unwrap();
                assert_eq!(a.arms.len(), picks.len());
                assert_eq!(a, generator.action(&mesh, &flat, &params, &mut goals::rng(seed, 9)).0);
                if (a.arms[0].place - a.arms[0].pick).xy().norm() > 1e-3 {
                    angles[g].push(angle_to_centre(&flat, &a));
                }
                two_arms += usize::from(g == 1 && a.arms.len() == 2);
            }
        }
        let (centre, wide) = (median(angles[0].clone()), median(angles[1].clone()));
        assert!(centre < 8.0, "centre's places lie near the line to the centre: {centre}");
        assert!(wide > 3.0 * centre.max(5.0), "wide {wide} vs centre {centre}");
        assert!((80..=280).contains(&two_arms), "{two_arms} two-arm wide actions of 400");
    }

    #[test]
    fn wide_starts_are_sometimes_folded_twice() {
        let towel = TowelParams { rows: 16, cols: 16, spacing: 0.0125, ..TowelParams::default() };
        let params = SimParams::default();
        let flat = scene::flat(&towel.mesh().unwrap(), &params);
        let mut folded = 0;
        for seed in 0..10 {
            let s = FoldGenerator::Wide.start(&towel, &params, &mut goals::rng(seed, 1)).unwrap();
            folded += usize::from(s != flat);
            let again = FoldGenerator::Wide.start(&towel, &params, &mut goals::rng(seed, 1));
            assert_eq!(s, again.unwrap());
        }
        assert!((3..=9).contains(&folded), "{folded} of 10 starts folded");
    }
}
