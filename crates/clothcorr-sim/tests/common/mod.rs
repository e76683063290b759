//! Measurements shared by the integration tests, written independently of the solver.
#![allow(dead_code)]

use clothcorr_sim::{ClothMesh, ClothState};
use nalgebra::Point3;

/// Smallest distance between two particles that do not share a mesh edge (brute force).
pub fn min_non_edge_distance(mesh: &ClothMesh, positions: &[Point3<f32>]) -> f32 {
    let n = positions.len();
    let mut is_edge = std::collections::HashSet::new();
    for e in &mesh.edges {
        is_edge.insert((e[0] as usize, e[1] as usize));
    }
    let mut best = f32::INFINITY;
    for a in 0..n {
        for b in a + 1..n {
            let d2 = (positions[a] - positions[b]).norm_squared();
            if d2 < best * best && !is_edge.contains(&(a, b)) {
                best = d2.sqrt();
            }
        }
    }
    best
}

pub fn min_z(state: &ClothState) -> f32 {
    state.positions.iter().map(|p| p.z).fold(f32::INFINITY, f32::min)
}

pub fn max_speed(state: &ClothState) -> f32 {
    state.velocities.iter().map(|v| v.norm()).fold(0.0, f32::max)
}

/// Fraction of particles lifted off the bottom layer (higher than `z`).
pub fn fraction_above(state: &ClothState, z: f32) -> f32 {
    state.positions.iter().filter(|p| p.z > z).count() as f32 / state.positions.len() as f32
}

/// Area of the xy occupancy grid (cells of `cell` metres touched by a particle), m².
pub fn footprint(state: &ClothState, cell: f32) -> f32 {
    let cells: std::collections::HashSet<(i64, i64)> = state
        .positions
        .iter()
        .map(|p| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64))
        .collect();
    cells.len() as f32 * cell * cell
}

/// Mean relative stretch of the 4-neighbour edges, (length − rest) / rest, and the largest.
pub fn stretch(mesh: &ClothMesh, positions: &[Point3<f32>]) -> (f32, f32) {
    let (mut sum, mut max, mut n) = (0.0f64, 0.0f32, 0usize);
    for i in 0..mesh.rows {
        for j in 0..mesh.cols {
            let a = mesh.index(i, j);
            for b in
                [(j + 1 < mesh.cols).then(|| a + 1), (i + 1 < mesh.rows).then(|| a + mesh.cols)]
                    .into_iter()
                    .flatten()
            {
                let s = (positions[a] - positions[b]).norm() / mesh.spacing - 1.0;
                sum += s as f64;
                max = max.max(s);
                n += 1;
            }
        }
    }
    ((sum / n as f64) as f32, max)
}
