//! Scene builders: the flat towel, rigid transforms of a state, VCD's crumple and a flip.

use nalgebra::{Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{ClothMesh, ClothSim, ClothState, SimError, SimParams, TowelParams};

/// The flat towel resting on the table (at `params.table_offset`), centred at the origin, edges
/// along x and y, particle 0 at the (−x, −y) corner, at rest.
pub fn flat(mesh: &ClothMesh, params: &SimParams) -> ClothState {
    ClothState::flat(mesh, params.table_offset)
}

/// The mean xy of the particles, at z = 0.
pub fn xy_centroid(state: &ClothState) -> Point3<f32> {
    let n = state.positions.len().max(1) as f32;
    let s = state.positions.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
    Point3::new(s.x / n, s.y / n, 0.0)
}

/// `state` rotated by `radians` (counter-clockwise seen from +z) about the vertical axis through
/// its xy centroid; velocities turn with it.
pub fn rotate_about_z(state: &ClothState, radians: f32) -> ClothState {
    let c = xy_centroid(state);
    let world_from_rotated = Rotation3::from_axis_angle(&Vector3::z_axis(), radians);
    ClothState {
        positions: state.positions.iter().map(|p| c + world_from_rotated * (p - c)).collect(),
        velocities: state.velocities.iter().map(|v| world_from_rotated * v).collect(),
    }
}

/// `state` moved by `offset` (metres).
pub fn translate(state: &ClothState, offset: Vector3<f32>) -> ClothState {
    ClothState {
        positions: state.positions.iter().map(|p| p + offset).collect(),
        velocities: state.velocities.clone(),
    }
}

/// `state` turned over: rotated by 180° about the x-parallel axis through its xy centroid and
/// mid-height, so the top layer becomes the bottom one and the lowest point keeps its height.
pub fn flip(state: &ClothState) -> ClothState {
    let c = xy_centroid(state);
    let (lo, hi) = state
        .positions
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| (lo.min(p.z), hi.max(p.z)));
    ClothState {
        positions: state
            .positions
            .iter()
            .map(|p| Point3::new(p.x, 2.0 * c.y - p.y, lo + hi - p.z))
            .collect(),
        velocities: state.velocities.iter().map(|v| Vector3::new(v.x, -v.y, -v.z)).collect(),
    }
}

/// A crumpled towel as VCD makes it: lay it flat, lift one random particle to U(0.5, 1.0) m,
/// step until every particle is slower than 0.01 m/s (at most 300 steps), release, step again
/// (at most 300), and re-centre it in xy. Same seed, same bits. The drop runs with at most
/// [`crate::FREE_FALL_DAMPING`], as a falling towel would.
pub fn crumple(towel: &TowelParams, params: &SimParams, seed: u64) -> Result<ClothState, SimError> {
    const STILL: f32 = 0.01;
    const MAX_STEPS: usize = 300;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let drop_params =
        SimParams { damping: params.damping.min(crate::FREE_FALL_DAMPING), ..params.clone() };
    let mut sim = ClothSim::flat(towel, drop_params)?;
    let n = sim.mesh().len();
    let particle = rng.random_range(0..n);
    let height: f32 = rng.random_range(0.5..1.0);
    let p = sim.state().positions[particle];
    sim.set_picker_position(0, p)?;
    sim.grasp_particles(0, &[particle])?;
    sim.set_picker_position(0, Point3::new(p.x, p.y, height))?;
    let settle = |sim: &mut ClothSim| {
        for _ in 0..MAX_STEPS {
            sim.step();
            if sim.max_speed() < STILL {
                break;
            }
        }
    };
    settle(&mut sim);
    sim.release(0)?;
    settle(&mut sim);
    let state = sim.state();
    let c = xy_centroid(&state);
    Ok(translate(&state, -c.coords))
}

/// A seeded single-arm fold of one corner towards the towel's centre: a random corner of
/// `state` is picked and placed 40–90 % of the way to the xy centroid. Used to make "flipped"
/// starts (fold, then [`flip`]) whose folds lie underneath.
pub fn random_corner_fold(mesh: &ClothMesh, state: &ClothState, seed: u64) -> crate::PickPlace {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let corners = [0, mesh.cols - 1, (mesh.rows - 1) * mesh.cols, mesh.rows * mesh.cols - 1];
    let corner = state.positions[corners[rng.random_range(0..4)]];
    let t: f32 = rng.random_range(0.4..0.9);
    let c = xy_centroid(state);
    let pick = Point3::new(corner.x, corner.y, 0.0);
    let place = Point3::new(corner.x + (c.x - corner.x) * t, corner.y + (c.y - corner.y) * t, 0.0);
    crate::PickPlace::one_arm(pick, place)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotate_and_flip_are_rigid() {
        let mesh = ClothMesh::grid(5, 6, 0.01).unwrap();
        let mut s = flat(&mesh, &SimParams::default());
        s.positions[7].z += 0.01;
        for t in [rotate_about_z(&s, 0.7), flip(&s), translate(&s, Vector3::new(0.1, 0.0, 0.0))] {
            for a in 0..s.positions.len() {
                for b in 0..s.positions.len() {
                    let d0 = (s.positions[a] - s.positions[b]).norm();
                    let d1 = (t.positions[a] - t.positions[b]).norm();
                    assert!((d0 - d1).abs() < 1e-6);
                }
            }
        }
        let r = rotate_about_z(&s, std::f32::consts::FRAC_PI_2);
        // Particle 0 at (−x, −y) goes to (+x, −y) under +90°, about the centroid.
        let c = xy_centroid(&s);
        let (p, q) = (s.positions[0] - c, r.positions[0] - c);
        assert!((q.x + p.y).abs() < 1e-6 && (q.y - p.x).abs() < 1e-6);
        let f = flip(&s);
        assert!((f.positions[7].z - s.positions[0].z).abs() < 1e-6, "raised particle goes lowest");
        assert!((f.positions[0].y + s.positions[0].y - 2.0 * c.y).abs() < 1e-6);
    }
}
