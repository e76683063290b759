//! The `fold-canonical` suite's goals: 40 named single-step folds of the flat towel, each one
//! pick-and-place with one or two arms, of the kinds FabricFlowNet's test set holds (corner and
//! diagonal folds, half and third folds, corners and edges brought in).
//!
//! Unlike `fold-aligned`'s random goals, these are made by named rules, so a score on them says
//! which kinds of fold a method can do. Every pick is a particle of the flat towel and every
//! place a fraction of the way from that pick to a landmark of the flat towel (a corner, the
//! centre, the middle of an edge), on the table.
//!
//! Names: corners are numbered as [`crate::goals::corners`] lists them (bit 0 set: the +x side,
//! bit 1 set: the +y side; particle (i, j) lies at x ∝ j, y ∝ i), so 0 = (−x, −y), 1 = (+x, −y),
//! 2 = (−x, +y), 3 = (+x, +y). A suffix `x-pos`, `x-neg`, `y-pos`, `y-neg` is the direction the
//! picks move in: `half-x-pos` folds the −x half onto the +x half.

use clothcorr_sim::{Arm, ClothMesh, ClothState, PickPlace, SimParams, TowelParams, scene};
use nalgebra::Point3;

use crate::TaskError;
use crate::goals::{self, corners};

/// The case ids of `fold-canonical`, in suite order (a contract: results are keyed by them).
pub const CANONICAL_FOLDS: [&str; 40] = [
    "corner-to-centre-0",
    "corner-to-centre-1",
    "corner-to-centre-2",
    "corner-to-centre-3",
    "corner-three-quarters-in-0",
    "corner-three-quarters-in-1",
    "corner-three-quarters-in-2",
    "corner-three-quarters-in-3",
    "diagonal-0",
    "diagonal-1",
    "diagonal-2",
    "diagonal-3",
    "diagonal-two-arms-0",
    "diagonal-two-arms-1",
    "half-x-pos",
    "half-x-neg",
    "half-y-pos",
    "half-y-neg",
    "third-x-pos",
    "third-x-neg",
    "third-y-pos",
    "third-y-neg",
    "two-corners-to-centre-x-pos",
    "two-corners-to-centre-x-neg",
    "two-corners-to-centre-y-pos",
    "two-corners-to-centre-y-neg",
    "opposite-corners-to-centre-0",
    "opposite-corners-to-centre-1",
    "edge-to-centre-x-pos",
    "edge-to-centre-x-neg",
    "edge-to-centre-y-pos",
    "edge-to-centre-y-neg",
    "corner-to-side-middle-0",
    "corner-to-side-middle-1",
    "corner-to-side-middle-2",
    "corner-to-side-middle-3",
    "corner-to-far-middle-0",
    "corner-to-far-middle-1",
    "corner-to-far-middle-2",
    "corner-to-far-middle-3",
];

/// A side of the towel: the edge at −x (j = 0), +x (j = cols − 1), −y (i = 0) or +y
/// (i = rows − 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    XNeg,
    XPos,
    YNeg,
    YPos,
}

impl Side {
    fn opposite(self) -> Self {
        match self {
            Side::XNeg => Side::XPos,
            Side::XPos => Side::XNeg,
            Side::YNeg => Side::YPos,
            Side::YPos => Side::YNeg,
        }
    }

    /// Its two corners, as indices into [`corners`].
    fn corners(self) -> [usize; 2] {
        match self {
            Side::XNeg => [0, 2],
            Side::XPos => [1, 3],
            Side::YNeg => [0, 1],
            Side::YPos => [2, 3],
        }
    }

    /// The edge that starts at corner `k` going counter-clockwise round the towel (seen from +z),
    /// so that the four corners' choices are quarter turns of each other.
    fn counter_clockwise_from(k: usize) -> Self {
        [Side::YNeg, Side::XPos, Side::XNeg, Side::YPos][k]
    }

    /// The particle in the middle of this edge. With an even count the middle falls between two
    /// particles; the one taken is chosen so that the four sides' picks are quarter turns of
    /// each other on a square grid.
    fn middle_particle(self, mesh: &ClothMesh) -> (usize, usize) {
        let (e, f) = (mesh.rows - 1, mesh.cols - 1);
        match self {
            Side::YNeg => (0, mesh.cols / 2),
            Side::XPos => (mesh.rows / 2, f),
            Side::YPos => (e, f - mesh.cols / 2),
            Side::XNeg => (e - mesh.rows / 2, 0),
        }
    }
}

/// Which edge moves for a direction suffix: the picks moving in +x start on the −x edge.
fn moving_side(direction: &str) -> Option<Side> {
    Some(match direction {
        "x-pos" => Side::XNeg,
        "x-neg" => Side::XPos,
        "y-pos" => Side::YNeg,
        "y-neg" => Side::YPos,
        _ => return None,
    })
}

/// A landmark of the flat towel that a place is aimed at.
#[derive(Debug, Clone, Copy)]
enum Landmark {
    /// A corner, by its index into [`corners`].
    Corner(usize),
    /// The towel's xy centroid.
    Centre,
    /// The middle of an edge: halfway between its two corners.
    EdgeMiddle(Side),
}

/// One arm of a canonical fold: pick particle (i, j) and place it `fraction` of the way from the
/// pick to `to`.
#[derive(Debug, Clone, Copy)]
struct ArmRule {
    pick: (usize, usize),
    to: Landmark,
    fraction: f32,
}

/// The grid cell (i, j) of corner `k` ([`corners`]).
fn corner_cell(mesh: &ClothMesh, k: usize) -> (usize, usize) {
    let p = corners(mesh)[k];
    (p / mesh.cols, p % mesh.cols)
}

/// The families of [`CANONICAL_FOLDS`], each name being `FAMILY-VARIANT`; a family that is a
/// prefix of another comes after it.
const FAMILIES: [&str; 11] = [
    "corner-to-centre",
    "corner-three-quarters-in",
    "diagonal-two-arms",
    "diagonal",
    "half",
    "third",
    "two-corners-to-centre",
    "opposite-corners-to-centre",
    "edge-to-centre",
    "corner-to-side-middle",
    "corner-to-far-middle",
];

/// The arm rules of fold `name`, or `None` for a name not in [`CANONICAL_FOLDS`].
fn rules(name: &str, mesh: &ClothMesh) -> Option<Vec<ArmRule>> {
    if !CANONICAL_FOLDS.contains(&name) {
        return None;
    }
    let (family, variant) =
        FAMILIES.iter().find_map(|f| Some((*f, name.strip_prefix(f)?.strip_prefix('-')?)))?;
    let corner = || variant.parse::<usize>().ok().filter(|&k| k < 4);
    let arm = |pick, to, fraction| ArmRule { pick, to, fraction };
    let corner_arm = |k, to, fraction| arm(corner_cell(mesh, k), to, fraction);
    Some(match family {
        // One corner all the way to the centre: a triangle an eighth of the towel's area.
        "corner-to-centre" => vec![corner_arm(corner()?, Landmark::Centre, 1.0)],
        // Three quarters of the way to the centre: a smaller triangle.
        "corner-three-quarters-in" => vec![corner_arm(corner()?, Landmark::Centre, 0.75)],
        // A corner onto the opposite corner: the towel folded along a diagonal.
        "diagonal" => {
            let k = corner()?;
            vec![corner_arm(k, Landmark::Corner(3 - k), 1.0)]
        }
        // The same diagonal fold held at two points: the corner, and the middle of the edge
        // that starts at it, which the fold carries onto the middle of the next edge round.
        "diagonal-two-arms" => {
            let k = corner()?;
            let side = Side::counter_clockwise_from(k);
            let next = Side::counter_clockwise_from(other_corner(side, k));
            vec![
                corner_arm(k, Landmark::Corner(3 - k), 1.0),
                arm(side.middle_particle(mesh), Landmark::EdgeMiddle(next), 1.0),
            ]
        }
        // The moving edge's two corners onto the opposite edge's (half), or two thirds of the way
        // there (the fold line a third of the way in).
        "half" | "third" => {
            let side = moving_side(variant)?;
            let fraction = if family == "half" { 1.0 } else { 2.0 / 3.0 };
            side.corners()
                .iter()
                .zip(side.opposite().corners())
                .map(|(&k, o)| corner_arm(k, Landmark::Corner(o), fraction))
                .collect()
        }
        "two-corners-to-centre" => moving_side(variant)?
            .corners()
            .iter()
            .map(|&k| corner_arm(k, Landmark::Centre, 1.0))
            .collect(),
        "opposite-corners-to-centre" => {
            let k = corner().filter(|&k| k < 2)?;
            vec![corner_arm(k, Landmark::Centre, 1.0), corner_arm(3 - k, Landmark::Centre, 1.0)]
        }
        "edge-to-centre" => {
            vec![arm(moving_side(variant)?.middle_particle(mesh), Landmark::Centre, 1.0)]
        }
        // A corner to the middle of the edge that starts at it (counter-clockwise), or of the
        // edge opposite that one.
        "corner-to-side-middle" | "corner-to-far-middle" => {
            let k = corner()?;
            let side = Side::counter_clockwise_from(k);
            let side = if family == "corner-to-side-middle" { side } else { side.opposite() };
            vec![corner_arm(k, Landmark::EdgeMiddle(side), 1.0)]
        }
        _ => return None,
    })
}

/// The corner of `side` other than `k`.
fn other_corner(side: Side, k: usize) -> usize {
    let [a, b] = side.corners();
    if a == k { b } else { a }
}

/// The action of canonical fold `name` ([`CANONICAL_FOLDS`]) on the flat towel `flat` of `mesh`,
/// `Ok(None)` for an unknown name, an error when a pick or place falls outside the workspace.
pub fn canonical_fold_action(
    name: &str,
    mesh: &ClothMesh,
    flat: &ClothState,
    params: &SimParams,
) -> Result<Option<PickPlace>, TaskError> {
    let Some(rules) = rules(name, mesh) else { return Ok(None) };
    let corner = |k: usize| flat.positions[corners(mesh)[k]];
    let landmark = |l: Landmark| match l {
        Landmark::Corner(k) => corner(k),
        Landmark::Centre => scene::xy_centroid(flat),
        Landmark::EdgeMiddle(side) => {
            let [a, b] = side.corners();
            nalgebra::center(&corner(a), &corner(b))
        }
    };
    let arms = rules
        .iter()
        .map(|r| {
            let pick = flat.positions[mesh.index(r.pick.0, r.pick.1)];
            let to = landmark(r.to);
            let place = pick + (to - pick) * r.fraction;
            Arm { pick, place: Point3::new(place.x, place.y, 0.0) }
        })
        .collect();
    let action = PickPlace { arms };
    action.validate(params)?;
    Ok(Some(action))
}

/// Canonical fold `name`'s action and the state it leaves, from the flat towel; `Ok(None)` for a
/// name not in [`CANONICAL_FOLDS`].
pub fn canonical_fold_goal(
    name: &str,
    towel: &TowelParams,
    params: &SimParams,
) -> Result<Option<(PickPlace, ClothState)>, TaskError> {
    let mesh = towel.mesh()?;
    let flat = scene::flat(&mesh, params);
    let Some(action) = canonical_fold_action(name, &mesh, &flat, params)? else {
        return Ok(None);
    };
    let goal = goals::apply_actions(towel, params, &flat, std::slice::from_ref(&action))?;
    Ok(Some((action, goal)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::particle_distance_mm;
    use crate::suite::{generate_suite, suite_spec};

    fn bits(s: &ClothState) -> Vec<u32> {
        let p = s.positions.iter().flat_map(|p| p.coords.iter().map(|c| c.to_bits()));
        p.chain(s.velocities.iter().flat_map(|v| v.iter().map(|c| c.to_bits()))).collect()
    }

    #[test]
    fn fold_canonical_is_forty_valid_distinct_deterministic_folds() {
        let (towel, params) = (TowelParams::default(), SimParams::default());
        let spec = suite_spec("fold-canonical").unwrap();
        assert_eq!((spec.count, spec.horizon), (40, 1));
        assert_eq!(spec.judged_on, suite_spec("fold-aligned").unwrap().judged_on);
        let mut ids: Vec<&str> = CANONICAL_FOLDS.to_vec();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 40, "the case ids are unique");

        let a = generate_suite(spec, &towel, &params, None).unwrap();
        let b = generate_suite(spec, &towel, &params, None).unwrap();
        let flat = scene::flat(&a.mesh, &params);
        for (case, name) in a.cases.iter().zip(CANONICAL_FOLDS) {
            assert_eq!(case.id, name);
            assert_eq!(bits(&case.start), bits(&flat), "{name} starts flat");
            let [action] = &case.goal_actions[..] else { panic!("{name}: one action") };
            assert!((1..=2).contains(&action.arms.len()), "{name}");
            action.validate(&params).unwrap();
            // A goal within the 5 mm success threshold of its start would be reached by doing
            // nothing; the largest folds (halves) move the towel by about 85 mm.
            let moved = particle_distance_mm(&a.mesh, &case.goal, &flat).unwrap();
            assert!((5.0..120.0).contains(&moved), "{name} moves the towel {moved} mm");
        }
        for (x, y) in a.cases.iter().zip(&b.cases) {
            assert_eq!(bits(&x.goal), bits(&y.goal), "{}: same bits twice", x.id);
            assert_eq!(x.goal_actions, y.goal_actions);
        }
        // No two folds make the same goal (each variant is its own fold).
        for (i, x) in a.cases.iter().enumerate() {
            for y in &a.cases[i + 1..] {
                let d = particle_distance_mm(&a.mesh, &x.goal, &y.goal).unwrap();
                assert!(d > 5.0, "{} and {} are {d} mm apart", x.id, y.id);
            }
        }
    }

    #[test]
    fn unknown_names_and_small_towels() {
        let params = SimParams::default();
        let towel = TowelParams { rows: 9, cols: 12, ..TowelParams::default() };
        for name in ["diagonal-4", "half-z-pos", "opposite-corners-to-centre-2", "diagonal"] {
            assert!(canonical_fold_goal(name, &towel, &params).unwrap().is_none(), "{name}");
        }
        // The rules hold for any grid, a rectangular one too.
        let mesh = towel.mesh().unwrap();
        let flat = scene::flat(&mesh, &params);
        for name in CANONICAL_FOLDS {
            let a = canonical_fold_action(name, &mesh, &flat, &params).unwrap().unwrap();
            a.validate(&params).unwrap();
        }
    }
}
