//! How close an achieved cloth state is to its goal.
//!
//! - [`particle_distance_mm`]: mean ‖achieved_k − goal_k‖ over particles, in mm, the way
//!   FabricFlowNet reports it (particle k of one state against particle k of the other).
//! - [`particle_distance_sym_mm`]: its minimum over the towel's grid symmetries (relabelling the
//!   particles: 8 for a square grid, 4 for a rectangular one), since a towel folded into its
//!   mirror image looks the same to a camera.
//! - [`particle_distance_aligned_mm`]: the distance after the best rigid motion of the achieved
//!   state in the table plane (rotation about z + xy translation, least squares on the
//!   particles). Rotated folding suites are judged on it: one pick-and-place folds a towel but
//!   does not turn it.
//! - covered area, normalized coverage and normalized improvement come from `clothcorr-vision`
//!   (SoftGym's recipe) and are gathered in [`EpisodeMetrics`].

use clothcorr_sim::{ClothMesh, ClothState, PARTICLE_RADIUS};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::TaskError;

/// Success thresholds on the judged particle distance, mm.
pub const SUCCESS_THRESHOLDS_MM: [f32; 3] = [5.0, 10.0, 20.0];

fn check_pair(mesh: &ClothMesh, achieved: &ClothState, goal: &ClothState) -> Result<(), TaskError> {
    let n = mesh.len();
    for (what, s) in [("achieved state", achieved), ("goal state", goal)] {
        if s.positions.is_empty() {
            return Err(TaskError::Empty { what });
        }
        if s.positions.len() != n {
            return Err(TaskError::ParticleCountMismatch {
                what,
                expected: n,
                got: s.positions.len(),
            });
        }
        if let Some(index) =
            s.positions.iter().position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(TaskError::NotFinite { what, index });
        }
    }
    Ok(())
}

fn mean_distance_m(a: &[Point3<f32>], b: &[Point3<f32>], relabel: Option<&[u32]>) -> f64 {
    let sum: f64 = match relabel {
        None => a.iter().zip(b).map(|(p, q)| (p - q).norm() as f64).sum(),
        Some(perm) => perm.iter().zip(b).map(|(&k, q)| (a[k as usize] - q).norm() as f64).sum(),
    };
    sum / a.len() as f64
}

/// Mean particle distance between `achieved` and `goal` of `mesh`, mm (no symmetry handling).
pub fn particle_distance_mm(
    mesh: &ClothMesh,
    achieved: &ClothState,
    goal: &ClothState,
) -> Result<f32, TaskError> {
    check_pair(mesh, achieved, goal)?;
    Ok((1e3 * mean_distance_m(&achieved.positions, &goal.positions, None)) as f32)
}

/// The relabellings of particles that map the towel's grid onto itself: `perm[k]` is the particle
/// that takes particle k's place. The identity first; 8 for a square grid (the dihedral group),
/// 4 for a rectangular one (identity, both mirrors, the half turn).
pub fn grid_symmetries(mesh: &ClothMesh) -> Vec<Vec<u32>> {
    let (r, c) = (mesh.rows, mesh.cols);
    // Symmetry `s` maps grid cell (i, j) to the cell whose particle replaces it; 4..8 transpose,
    // which keeps the grid only when it is square.
    let map = |s: usize, i: usize, j: usize| match s {
        0 => (i, j),
        1 => (i, c - 1 - j),
        2 => (r - 1 - i, j),
        3 => (r - 1 - i, c - 1 - j),
        4 => (j, i),
        5 => (c - 1 - j, i),
        6 => (j, r - 1 - i),
        _ => (c - 1 - j, r - 1 - i),
    };
    let count = if r == c { 8 } else { 4 };
    (0..count)
        .map(|s| {
            (0..r * c)
                .map(|k| {
                    let (a, b) = map(s, k / c, k % c);
                    (a * c + b) as u32
                })
                .collect()
        })
        .collect()
}

/// The minimum of the mean particle distance over the towel's [`grid_symmetries`], mm.
pub fn particle_distance_sym_mm(
    mesh: &ClothMesh,
    achieved: &ClothState,
    goal: &ClothState,
) -> Result<f32, TaskError> {
    check_pair(mesh, achieved, goal)?;
    let best = grid_symmetries(mesh)
        .iter()
        .map(|perm| mean_distance_m(&achieved.positions, &goal.positions, Some(perm)))
        .fold(f64::INFINITY, f64::min);
    Ok((1e3 * best) as f32)
}

/// The mean particle distance after moving `achieved` by its best rigid motion in the table
/// plane onto `goal` (rotation about z + xy translation, least squares over corresponding
/// particles: `clothcorr_geom::fit_rigid_planar`), mm. Heights are left as they are.
pub fn particle_distance_aligned_mm(
    mesh: &ClothMesh,
    achieved: &ClothState,
    goal: &ClothState,
) -> Result<f32, TaskError> {
    check_pair(mesh, achieved, goal)?;
    let sum = aligned_distance_sum_m(&achieved.positions, &goal.positions)?;
    Ok((1e3 * sum / achieved.positions.len() as f64) as f32)
}

/// Summed distance (m) between `goal` and `achieved` after the best turn about z + xy shift of
/// `achieved` onto it.
fn aligned_distance_sum_m(
    achieved: &[Point3<f32>],
    goal: &[Point3<f32>],
) -> Result<f64, clothcorr_geom::GeomError> {
    let goal_from_achieved = clothcorr_geom::fit_rigid_planar(achieved, goal, None)?;
    Ok(achieved.iter().zip(goal).map(|(p, q)| (goal_from_achieved * p - q).norm() as f64).sum())
}

/// The smallest [`aligned_distance_sum_m`] over the towel's relabellings other than the
/// identity, and `identity_m` (the identity's, already measured).
fn aligned_sym_distance_sum_m(
    mesh: &ClothMesh,
    achieved: &ClothState,
    goal: &ClothState,
    identity_m: f64,
) -> f64 {
    grid_symmetries(mesh)
        .iter()
        .skip(1)
        .filter_map(|perm| {
            let relabelled: Vec<Point3<f32>> =
                perm.iter().map(|&k| achieved.positions[k as usize]).collect();
            // A relabelling under which no turn relates the clouds is simply not a candidate.
            aligned_distance_sum_m(&relabelled, &goal.positions).ok()
        })
        .fold(identity_m, f64::min)
}

/// [`particle_distance_aligned_mm`] up to the towel's symmetry: its minimum over the
/// [`grid_symmetries`] relabellings of the achieved particles, mm. A flat towel's fold turned by
/// 90° is the same cloth as a fold of the neighbouring corner, so on turned goals from a flat
/// start no method that sees only the two clouds can know which labelling the goal used; this
/// is the distance such a method can be held to.
pub fn particle_distance_aligned_sym_mm(
    mesh: &ClothMesh,
    achieved: &ClothState,
    goal: &ClothState,
) -> Result<f32, TaskError> {
    check_pair(mesh, achieved, goal)?;
    let identity = aligned_distance_sum_m(&achieved.positions, &goal.positions)?;
    let best = aligned_sym_distance_sum_m(mesh, achieved, goal, identity);
    Ok((1e3 * best / achieved.positions.len() as f64) as f32)
}

/// Which particle distance a suite is judged on (and its success rates computed from).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JudgedOn {
    /// [`particle_distance_mm`].
    ParticleDistance,
    /// [`particle_distance_aligned_mm`].
    Aligned,
    /// [`particle_distance_sym_mm`].
    Symmetric,
}

/// The covered area of the flat towel of `mesh`, m²: the A_max of the normalized improvement
/// and of the coverage.
pub fn flat_covered_area(mesh: &ClothMesh) -> Result<f32, TaskError> {
    let flat = ClothState::flat(mesh, 0.0);
    Ok(clothcorr_vision::covered_area(&flat.positions, PARTICLE_RADIUS)?)
}

/// The covered area of `state` over the flat towel's, A / A_max, *not* clamped to 1 (a towel
/// turned on the table can cover a little more of SoftGym's grid than the flat one).
pub fn covered_fraction(mesh: &ClothMesh, state: &ClothState) -> Result<f32, TaskError> {
    let area = clothcorr_vision::covered_area(&state.positions, PARTICLE_RADIUS)?;
    Ok(area / flat_covered_area(mesh)?)
}

/// Every metric of one episode's end state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// [`particle_distance_mm`], mm.
    pub particle_distance_mm: f32,
    /// [`particle_distance_sym_mm`], mm.
    pub particle_distance_sym_mm: f32,
    /// [`particle_distance_aligned_mm`], mm.
    pub particle_distance_aligned_mm: f32,
    /// [`particle_distance_aligned_sym_mm`], mm.
    pub particle_distance_aligned_sym_mm: f32,
    /// SoftGym's covered area of the achieved state, m².
    pub covered_area_m2: f32,
    /// Normalized improvement of the covered area, (A − A₀)/(A_max − A₀), ≤ 1; A_max = the flat
    /// towel's area.
    pub ni: f32,
    /// Normalized coverage A / A_max, ≤ 1.
    pub coverage: f32,
}

impl EpisodeMetrics {
    /// Measures `achieved` against `goal`, with `start` for the normalized improvement.
    pub fn measure(
        mesh: &ClothMesh,
        start: &ClothState,
        achieved: &ClothState,
        goal: &ClothState,
    ) -> Result<Self, TaskError> {
        let area = clothcorr_vision::covered_area(&achieved.positions, PARTICLE_RADIUS)?;
        let start_area = clothcorr_vision::covered_area(&start.positions, PARTICLE_RADIUS)?;
        let max_area = flat_covered_area(mesh)?;
        // The aligned fit of the identity serves both aligned columns.
        check_pair(mesh, achieved, goal)?;
        let aligned = aligned_distance_sum_m(&achieved.positions, &goal.positions)?;
        let aligned_sym = aligned_sym_distance_sum_m(mesh, achieved, goal, aligned);
        let per_particle_mm = |sum: f64| (1e3 * sum / achieved.positions.len() as f64) as f32;
        Ok(Self {
            particle_distance_mm: particle_distance_mm(mesh, achieved, goal)?,
            particle_distance_sym_mm: particle_distance_sym_mm(mesh, achieved, goal)?,
            particle_distance_aligned_mm: per_particle_mm(aligned),
            particle_distance_aligned_sym_mm: per_particle_mm(aligned_sym),
            covered_area_m2: area,
            ni: clothcorr_vision::normalized_improvement(area, start_area, max_area),
            coverage: clothcorr_vision::normalized_coverage(area, max_area),
        })
    }

    /// The particle distance the suite is judged on, mm.
    pub fn judged_mm(&self, judged_on: JudgedOn) -> f32 {
        match judged_on {
            JudgedOn::ParticleDistance => self.particle_distance_mm,
            JudgedOn::Aligned => self.particle_distance_aligned_mm,
            JudgedOn::Symmetric => self.particle_distance_sym_mm,
        }
    }
}

/// Mean, standard deviation (population) and median of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// The mean.
    pub mean: f64,
    /// The population standard deviation.
    pub std: f64,
    /// The median (the mean of the middle two for an even count).
    pub median: f64,
}

impl Stats {
    /// The statistics of `values`; all NaN when empty.
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self { mean: f64::NAN, std: f64::NAN, median: f64::NAN };
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let m = sorted.len() / 2;
        let median =
            if sorted.len() % 2 == 1 { sorted[m] } else { 0.5 * (sorted[m - 1] + sorted[m]) };
        Self { mean, std, median }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_sim::scene;
    use nalgebra::Vector3;

    fn towel(rows: usize, cols: usize) -> (ClothMesh, ClothState) {
        let mesh = ClothMesh::grid(rows, cols, 0.00625).unwrap();
        let state = ClothState::flat(&mesh, 0.0025);
        (mesh, state)
    }

    #[test]
    fn translated_towel() {
        let (mesh, goal) = towel(48, 48);
        let moved = scene::translate(&goal, Vector3::new(0.03, -0.04, 0.0));
        let d = particle_distance_mm(&mesh, &moved, &goal).unwrap();
        assert!((d - 50.0).abs() < 1e-3, "plain distance is the 50 mm translation, got {d}");
        let a = particle_distance_aligned_mm(&mesh, &moved, &goal).unwrap();
        assert!(a < 1e-3, "aligned distance of a translated towel ≈ 0, got {a}");
    }

    #[test]
    fn rotated_towel_is_aligned_back() {
        let (mesh, mut goal) = towel(12, 20);
        // Some height variation so the fit is not trivially of a flat sheet.
        for (k, p) in goal.positions.iter_mut().enumerate() {
            p.z += 0.001 * (k % 7) as f32;
        }
        let turned =
            scene::translate(&scene::rotate_about_z(&goal, 0.8), Vector3::new(0.1, 0.05, 0.0));
        assert!(particle_distance_mm(&mesh, &turned, &goal).unwrap() > 40.0);
        let a = particle_distance_aligned_mm(&mesh, &turned, &goal).unwrap();
        assert!(a < 1e-3, "got {a}");
        let fit =
            clothcorr_geom::fit_rigid_planar(&turned.positions, &goal.positions, None).unwrap();
        assert!((fit.rotation.angle() - 0.8).abs() < 1e-5 && fit.rotation.axis().unwrap().z < 0.0);
    }

    #[test]
    fn mirrored_towel_symmetric_column() {
        let (mesh, goal) = towel(48, 48);
        // Relabel: particle (i, j) takes the place of (i, cols-1-j) — the same shape, mirrored labels.
        let mirrored = ClothState {
            positions: (0..mesh.len())
                .map(|k| goal.positions[(k / 48) * 48 + (47 - k % 48)])
                .collect(),
            velocities: goal.velocities.clone(),
        };
        let plain = particle_distance_mm(&mesh, &mirrored, &goal).unwrap();
        // Mean |x - (-x)| = 2 mean |x| over the columns: 2 · 12 spacings · 6.25 mm = 150 mm.
        assert!((plain - 150.0).abs() < 0.01, "plain {plain}");
        let sym = particle_distance_sym_mm(&mesh, &mirrored, &goal).unwrap();
        assert!(sym < 1e-4, "sym {sym}");
    }

    #[test]
    fn a_corner_fold_turned_a_quarter_is_the_neighbouring_corners_fold_up_to_symmetry() {
        // Corner (0, 0) folded over its diagonal, as goal; the achieved state folds the corner
        // (0, 47) instead, and is then turned and moved. Only the symmetric aligned distance sees
        // that it is the same cloth.
        let (mesh, flat) = towel(48, 48);
        let fold = |state: &ClothState, corner_at_max_x: bool| {
            let mut s = state.clone();
            for (k, p) in s.positions.iter_mut().enumerate() {
                let (i, j) = (k / 48, k % 48);
                let j = if corner_at_max_x { 47 - j } else { j };
                if i + j < 20 {
                    // Reflect across the line i + j = 20 (in grid units) and lift one layer.
                    let (x, y) = (p.x, p.y);
                    let sgn = if corner_at_max_x { -1.0 } else { 1.0 };
                    let h = 20.0 * 0.00625;
                    let c = -23.5 * 0.00625;
                    // Line: sgn * (x - c_x) + (y - c) = h, with c_x = sgn * c.
                    let d = (sgn * (x - sgn * c) + (y - c) - h) / 2.0;
                    p.x = x - 2.0 * d * sgn;
                    p.y = y - 2.0 * d;
                    p.z += 0.005;
                }
            }
            s
        };
        let goal = fold(&flat, false);
        let other = fold(&flat, true);
        let achieved = scene::translate(
            &scene::rotate_about_z(&other, std::f32::consts::FRAC_PI_2),
            Vector3::new(0.02, -0.01, 0.0),
        );
        let aligned = particle_distance_aligned_mm(&mesh, &achieved, &goal).unwrap();
        let sym = particle_distance_aligned_sym_mm(&mesh, &achieved, &goal).unwrap();
        assert!(aligned > 10.0, "the labels differ: {aligned} mm");
        assert!(sym < 0.5, "the same cloth up to symmetry: {sym} mm");
        assert!(particle_distance_aligned_sym_mm(&mesh, &goal, &goal).unwrap() < 1e-3);
    }

    #[test]
    fn symmetry_counts() {
        assert_eq!(grid_symmetries(&ClothMesh::grid(5, 5, 0.01).unwrap()).len(), 8);
        let rect = grid_symmetries(&ClothMesh::grid(4, 6, 0.01).unwrap());
        assert_eq!(rect.len(), 4);
        for perm in &rect {
            let mut s = perm.clone();
            s.sort();
            assert_eq!(s, (0..24).collect::<Vec<u32>>(), "each symmetry is a permutation");
        }
    }

    #[test]
    fn half_covered_area() {
        let (mesh, flat) = towel(48, 48);
        // Fold the top half exactly onto the bottom half: rows i >= 24 mirrored onto 47 - i.
        let mut folded = flat.clone();
        for i in 24..48 {
            for j in 0..48 {
                let below = flat.positions[(47 - i) * 48 + j];
                folded.positions[i * 48 + j] = Point3::new(below.x, below.y, below.z + 0.005);
            }
        }
        let m = EpisodeMetrics::measure(&mesh, &flat, &folded, &flat).unwrap();
        // The grid follows the bounding box; half the towel covers 24 of 48 particle rows.
        assert!((m.coverage - 0.5).abs() < 0.03, "coverage {}", m.coverage);
        assert!(m.ni < -0.45, "losing half the area from flat: ni {}", m.ni);
        let whole = EpisodeMetrics::measure(&mesh, &folded, &flat, &flat).unwrap();
        assert!((whole.coverage - 1.0).abs() < 1e-6 && (whole.ni - 1.0).abs() < 1e-6);
        assert_eq!(whole.particle_distance_mm, 0.0);
    }

    #[test]
    fn bad_input_is_an_error() {
        let (mesh, goal) = towel(10, 10);
        let (_, small) = towel(5, 5);
        assert!(matches!(
            particle_distance_mm(&mesh, &small, &goal),
            Err(TaskError::ParticleCountMismatch { .. })
        ));
        let mut nan = goal.clone();
        nan.positions[3].x = f32::NAN;
        assert!(matches!(
            particle_distance_sym_mm(&mesh, &nan, &goal),
            Err(TaskError::NotFinite { index: 3, .. })
        ));
        let empty = ClothState { positions: vec![], velocities: vec![] };
        assert!(matches!(
            particle_distance_aligned_mm(&mesh, &empty, &goal),
            Err(TaskError::Empty { .. })
        ));
    }

    #[test]
    fn stats() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 10.0]);
        assert_eq!(s.mean, 4.0);
        assert_eq!(s.median, 2.5);
        assert!((s.std - (12.5f64).sqrt()).abs() < 1e-12);
    }
}
