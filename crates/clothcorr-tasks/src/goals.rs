//! Goal generators: random pick-and-place actions biased towards corners and edges, the named
//! multi-step folds, and the smoothing starts. Everything takes a seed (ChaCha8), so the same
//! seed gives the same action and, the simulator being deterministic, the same bits.

use clothcorr_sim::{
    Arm, ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams, scene,
};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::TaskError;

/// The seeded generator every goal and dataset sample draws from.
pub fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// The four corner particles of the grid: (0,0), (0,c−1), (r−1,0), (r−1,c−1).
pub fn corners(mesh: &ClothMesh) -> [usize; 4] {
    let (r, c) = (mesh.rows, mesh.cols);
    [0, c - 1, (r - 1) * c, r * c - 1]
}

/// A particle drawn with a bias: 60 % a corner (or within 2 particles of it), 30 % an edge
/// particle, 10 % any particle (the datasets of FabricFlowNet and the thesis: "random actions
/// biased towards grasping the edges and corners").
pub fn biased_particle(mesh: &ClothMesh, rng: &mut ChaCha8Rng) -> usize {
    let (r, c) = (mesh.rows, mesh.cols);
    let u: f32 = rng.random();
    if u < 0.6 {
        let k = corners(mesh)[rng.random_range(0..4)];
        let (i, j) = (k / c, k % c);
        let di = rng.random_range(0..3usize);
        let dj = rng.random_range(0..3usize);
        let i = if i == 0 { di } else { i - di };
        let j = if j == 0 { dj } else { j - dj };
        i * c + j
    } else if u < 0.9 {
        match rng.random_range(0..4) {
            0 => rng.random_range(0..c),
            1 => (r - 1) * c + rng.random_range(0..c),
            2 => rng.random_range(0..r) * c,
            _ => rng.random_range(0..r) * c + c - 1,
        }
    } else {
        rng.random_range(0..r * c)
    }
}

pub(crate) fn clamp_to_workspace(p: Point3<f32>, params: &SimParams) -> Point3<f32> {
    let (lo, hi) = (params.workspace_min, params.workspace_max);
    let m = 1e-3;
    Point3::new(
        p.x.clamp(lo[0] + m, hi[0] - m),
        p.y.clamp(lo[1] + m, hi[1] - m),
        p.z.clamp(lo[2].max(0.0), hi[2] - m),
    )
}

/// A random folding action on `state`: one arm (50 %) or two (50 %) picking biased particles.
/// The first place is the first pick moved towards (and possibly past) the towel's centre by a
/// fraction U(0.3, 1.0) of the distance to its mirror point across the centre, plus a small
/// jitter; that defines a fold line (the perpendicular bisector of pick and place). A second
/// arm picks a biased particle on the same side of the line, at least a third of the towel from
/// the first, and places it at its mirror image across the line: both hands make the same fold.
pub fn random_fold_action(
    mesh: &ClothMesh,
    state: &ClothState,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> PickPlace {
    random_fold_action_indexed(mesh, state, params, rng).0
}

/// [`random_fold_action`] with the picked particle of each arm.
pub fn random_fold_action_indexed(
    mesh: &ClothMesh,
    state: &ClothState,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> (PickPlace, Vec<usize>) {
    let centre = scene::xy_centroid(state);
    let first = biased_particle(mesh, rng);
    let p1 = state.positions[first];
    let mirror = Point3::new(2.0 * centre.x - p1.x, 2.0 * centre.y - p1.y, 0.0);
    let t: f32 = rng.random_range(0.3..1.0);
    let side = (mesh.cols.max(mesh.rows) - 1) as f32 * mesh.spacing;
    let jitter =
        Vector3::new(rng.random_range(-0.1..0.1) * side, rng.random_range(-0.1..0.1) * side, 0.0);
    let d = (mirror - Point3::new(p1.x, p1.y, 0.0)) * t + jitter;
    let q1 = Point3::new(p1.x + d.x, p1.y + d.y, 0.0);
    let one = Arm { pick: clamp_to_workspace(p1, params), place: clamp_to_workspace(q1, params) };
    let normal = d.xy().try_normalize(1e-9);
    if let (true, Some(n)) = (rng.random_bool(0.5), normal) {
        let mid = 0.5 * (p1.xy().coords + q1.xy().coords);
        // Signed distance from the fold line; p1 is on the negative side.
        let side_of = |p: &Point3<f32>| (p.xy().coords - mid).dot(&n);
        for _ in 0..32 {
            let second = biased_particle(mesh, rng);
            let p2 = state.positions[second];
            let s2 = side_of(&p2);
            if s2 < -0.01 && (p2.xy() - p1.xy()).norm() > side / 3.0 {
                let q2 = p2.xy().coords - 2.0 * s2 * n;
                let two = Arm {
                    pick: clamp_to_workspace(p2, params),
                    place: clamp_to_workspace(Point3::new(q2.x, q2.y, 0.0), params),
                };
                return (PickPlace::two_arms(one, two), vec![first, second]);
            }
        }
    }
    (PickPlace { arms: vec![one] }, vec![first])
}

/// A small random action for the smoothing-with-alignment starts: a biased particle moved by
/// U(0.05, 0.3) of the towel side in a random direction.
pub fn random_small_action(
    mesh: &ClothMesh,
    state: &ClothState,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> PickPlace {
    let side = (mesh.cols.max(mesh.rows) - 1) as f32 * mesh.spacing;
    let k = biased_particle(mesh, rng);
    let p = state.positions[k];
    let angle: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let len = rng.random_range(0.05..0.3) * side;
    let place = Point3::new(p.x + len * angle.cos(), p.y + len * angle.sin(), 0.0);
    PickPlace::one_arm(clamp_to_workspace(p, params), clamp_to_workspace(place, params))
}

/// Runs `actions` from `start` in a fresh simulation; returns the end state. The episode runner
/// builds its simulation the same way, which is what makes a replay bit-identical.
pub fn apply_actions(
    towel: &TowelParams,
    params: &SimParams,
    start: &ClothState,
    actions: &[PickPlace],
) -> Result<ClothState, TaskError> {
    let mut sim = ClothSim::new(towel.mesh()?, towel.mass, params.clone(), start)?;
    for a in actions {
        sim.pick_place(a)?;
    }
    Ok(sim.state())
}

/// Where a step of a named fold places an arm.
#[derive(Debug, Clone, Copy)]
enum Target {
    /// The current position of a particle (i, j).
    Particle(usize, usize),
    /// A fraction `t` of the way from the pick to the towel's centroid.
    TowardsCentre(f32),
    /// The point (x, y) in fractions of the flat towel's half-width around the origin.
    Point(f32, f32),
}

/// One arm of a step: pick particle (i, j) where it is now, place at a target.
type NamedArm = ((usize, usize), Target);

/// The names of the multi-step goals, in suite order.
pub const NAMED_MULTISTEP: [&str; 6] = [
    "all-corners-in",
    "opposite-corners-in",
    "two-sides-horizontal",
    "triangle",
    "double-triangle",
    "double-square",
];

fn named_steps(name: &str, r: usize, c: usize) -> Option<Vec<Vec<NamedArm>>> {
    let (e, f) = (r - 1, c - 1);
    let into = Target::TowardsCentre(0.85);
    Some(match name {
        // Each corner folded (one arm at a time) most of the way to the centre.
        "all-corners-in" => vec![
            vec![((0, 0), into)],
            vec![((e, f), into)],
            vec![((0, f), into)],
            vec![((e, 0), into)],
        ],
        "opposite-corners-in" => vec![vec![((0, 0), into)], vec![((e, f), into)]],
        // The −y edge folded up to the middle, then the +y edge down to it, both with two arms.
        "two-sides-horizontal" => vec![
            vec![((0, 0), Target::Point(-1.0, -0.02)), ((0, f), Target::Point(1.0, -0.02))],
            vec![((e, 0), Target::Point(-1.0, 0.02)), ((e, f), Target::Point(1.0, 0.02))],
        ],
        // A corner in to the centre, then the same corner on to the opposite corner: a
        // diagonal fold made in two moves.
        "triangle" => {
            vec![vec![((0, 0), Target::TowardsCentre(0.5))], vec![((0, 0), Target::Particle(e, f))]]
        }
        // The diagonal fold, then the triangle folded in half (its two acute corners together).
        "double-triangle" => {
            vec![vec![((0, 0), Target::Particle(e, f))], vec![((0, f), Target::Particle(e, 0))]]
        }
        // In half along y (−y edge onto +y edge), then in half along x (−x side onto +x side).
        "double-square" => vec![
            vec![((0, 0), Target::Particle(e, 0)), ((0, f), Target::Particle(e, f))],
            vec![
                ((e, 0), Target::Particle(e, f)),
                ((e / 2 + 1, 0), Target::Particle(e / 2 + 1, f)),
            ],
        ],
        _ => return None,
    })
}

/// The action sequence of a named multi-step goal ([`NAMED_MULTISTEP`]) and its end state, built
/// from the flat towel step by step (each step's picks are where the named particles are then).
pub fn named_multistep_goal(
    name: &str,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<Option<(Vec<PickPlace>, ClothState)>, TaskError> {
    let mesh = towel.mesh()?;
    let Some(steps) = named_steps(name, mesh.rows, mesh.cols) else {
        return Ok(None);
    };
    let half_w = 0.5 * (mesh.cols - 1) as f32 * mesh.spacing;
    let half_h = 0.5 * (mesh.rows - 1) as f32 * mesh.spacing;
    let start = scene::flat(&mesh, params);
    let mut sim = ClothSim::new(mesh.clone(), towel.mass, params.clone(), &start)?;
    let mut actions = Vec::new();
    for step in steps {
        let state = sim.state();
        let centre = scene::xy_centroid(&state);
        let arms = step
            .iter()
            .map(|&((i, j), target)| {
                let p = state.positions[mesh.index(i, j)];
                let place = match target {
                    Target::Particle(a, b) => state.positions[mesh.index(a, b)],
                    Target::TowardsCentre(t) => p + (centre - Point3::new(p.x, p.y, p.z)) * t,
                    Target::Point(x, y) => Point3::new(x * half_w, y * half_h, 0.0),
                };
                Arm {
                    pick: clamp_to_workspace(p, params),
                    place: clamp_to_workspace(Point3::new(place.x, place.y, 0.0), params),
                }
            })
            .collect();
        let action = PickPlace { arms };
        sim.pick_place(&action)?;
        actions.push(action);
    }
    Ok(Some((actions, sim.state())))
}

/// Steps `sim` until every particle is slower than 0.01 m/s, at most `max_steps` steps.
pub fn settle(sim: &mut ClothSim, max_steps: usize) {
    for _ in 0..max_steps {
        if sim.max_speed() < 0.01 {
            break;
        }
        sim.step();
    }
}

/// A simulator holding the flat towel after 1..=`max_actions` actions drawn by `action` (the count
/// drawn first, then each action from the state it acts on), as the smoothing starts begin.
fn flat_sim_after_random_actions(
    towel: &TowelParams,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
    max_actions: i32,
    action: fn(&ClothMesh, &ClothState, &SimParams, &mut ChaCha8Rng) -> PickPlace,
) -> Result<ClothSim, TaskError> {
    let mesh = towel.mesh()?;
    let mut sim =
        ClothSim::new(mesh.clone(), towel.mass, params.clone(), &scene::flat(&mesh, params))?;
    for _ in 0..rng.random_range(1..=max_actions) {
        let a = action(&mesh, &sim.state(), params, rng);
        sim.pick_place(&a)?;
    }
    Ok(sim)
}

/// A flipped smoothing start: one or two random folds of the flat towel, turned over (the folds
/// end underneath), settled and re-centred.
pub fn flipped_start(
    towel: &TowelParams,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> Result<ClothState, TaskError> {
    let mut sim = flat_sim_after_random_actions(towel, params, rng, 2, random_fold_action)?;
    let flipped = scene::flip(&sim.state());
    let c = scene::xy_centroid(&flipped);
    sim.set_state(&scene::translate(&flipped, -c.coords))?;
    settle(&mut sim, 200);
    Ok(sim.state())
}

/// An alignment+smoothing start: one to three small random folds of the flat towel, then the
/// towel rotated about z by U(0°, 360°) and moved by up to ±0.1 m in x and y.
pub fn align_start(
    towel: &TowelParams,
    params: &SimParams,
    rng: &mut ChaCha8Rng,
) -> Result<ClothState, TaskError> {
    let sim = flat_sim_after_random_actions(towel, params, rng, 3, random_small_action)?;
    let angle = rng.random_range(0.0..std::f32::consts::TAU);
    let offset = Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 0.0);
    Ok(scene::translate(&scene::rotate_about_z(&sim.state(), angle), offset))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn biased_particles_favour_corners() {
        let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
        let mut r = rng(1, 0);
        let near_corner = (0..2000)
            .filter(|_| {
                let k = biased_particle(&mesh, &mut r);
                let (i, j) = (k / 48, k % 48);
                i.min(47 - i) <= 2 && j.min(47 - j) <= 2
            })
            .count();
        // 60 % by design plus the edge draws that land near a corner (~ 4 %).
        assert!((1150..1400).contains(&near_corner), "{near_corner}");
    }

    #[test]
    fn fold_actions_are_valid_and_seeded() {
        let towel = TowelParams::default();
        let mesh = towel.mesh().unwrap();
        let params = SimParams::default();
        let flat = scene::flat(&mesh, &params);
        for seed in 0..50 {
            let a = random_fold_action(&mesh, &flat, &params, &mut rng(seed, 3));
            a.validate(&params).unwrap();
            assert_eq!(a, random_fold_action(&mesh, &flat, &params, &mut rng(seed, 3)));
        }
    }
}
