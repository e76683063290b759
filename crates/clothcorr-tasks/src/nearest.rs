//! How far each goal of a suite lies from the nearest goal of a training set.
//!
//! A method that retrieves training examples (FFAN's pick bank) does well where the test goals
//! have near-copies in its training data, so its results are reported beside this distance.
//! The distance is the one the suite is judged on ([`JudgedOn`]), between the case's goal and
//! each training sample's goal: the plain mean particle distance for `fold-aligned` and
//! `fold-canonical`, the aligned one for the turned suites, the minimum over the towel's grid
//! symmetries for the smoothing suites.

use clothcorr_sim::{ClothMesh, ClothState};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::metrics::{
    JudgedOn, Stats, particle_distance_aligned_mm, particle_distance_mm, particle_distance_sym_mm,
};
use crate::{FoldData, Suite, TaskError};

/// The training goal nearest to one case's goal.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NearestGoal {
    /// The case's id.
    pub id: String,
    /// The distance from the case's goal to the nearest training goal, mm (the suite's judged
    /// distance).
    pub nearest_mm: f32,
    /// The generator's index of that training sample (`sample_index` in its shard).
    pub nearest_sample: i64,
}

/// Every case's [`NearestGoal`] and their summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NearestReport {
    /// The suite's name.
    pub suite: String,
    /// The distance used: the suite's judged distance.
    pub judged_on: JudgedOn,
    /// The number of training goals searched.
    pub samples: usize,
    /// One entry per case, in suite order.
    pub cases: Vec<NearestGoal>,
    /// The median of the cases' `nearest_mm` (the mean of the middle two for an even count).
    pub median_nearest_mm: f64,
    /// The smallest `nearest_mm`.
    pub min_nearest_mm: f64,
    /// The largest `nearest_mm`.
    pub max_nearest_mm: f64,
}

/// The suite's judged distance between two states of `mesh`, mm.
fn judged_mm(
    judged_on: JudgedOn,
    mesh: &ClothMesh,
    training: &ClothState,
    goal: &ClothState,
) -> Result<f32, TaskError> {
    match judged_on {
        JudgedOn::ParticleDistance => particle_distance_mm(mesh, training, goal),
        JudgedOn::Aligned => particle_distance_aligned_mm(mesh, training, goal),
        JudgedOn::Symmetric => particle_distance_sym_mm(mesh, training, goal),
    }
}

/// For every case of `suite`, the distance from its goal to the nearest goal among `data`'s
/// samples. The training set must be of the suite's towel (same grid and spacing). Cases are
/// searched in parallel (rayon); ties go to the sample read first, so the result does not depend
/// on the thread count.
pub fn nearest_training_goals(suite: &Suite, data: &FoldData) -> Result<NearestReport, TaskError> {
    if data.samples.is_empty() {
        return Err(TaskError::Data {
            path: data.dir.clone(),
            problem: "holds no samples; make it with `clothcorr gen --kind fold`".into(),
        });
    }
    let (t, d) = (&suite.towel, &data.spec.towel);
    if (t.rows, t.cols, t.spacing) != (d.rows, d.cols, d.spacing) {
        return Err(TaskError::Data {
            path: data.dir.clone(),
            problem: format!(
                "made with a {} x {} towel at {} m spacing, suite {} with {} x {} at {} m; \
                 compare a suite with training data of its own towel",
                d.rows, d.cols, d.spacing, suite.spec.name, t.rows, t.cols, t.spacing
            ),
        });
    }
    let goals: Vec<ClothState> = data
        .samples
        .iter()
        .map(|s| {
            let positions: Vec<Point3<f32>> =
                s.goal.chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect();
            ClothState { velocities: vec![Vector3::zeros(); positions.len()], positions }
        })
        .collect();
    let judged_on = suite.spec.judged_on;
    let cases = suite
        .cases
        .par_iter()
        .map(|case| {
            let mut best = (f32::INFINITY, 0usize);
            for (k, g) in goals.iter().enumerate() {
                let d = judged_mm(judged_on, &suite.mesh, g, &case.goal)?;
                if d < best.0 {
                    best = (d, k);
                }
            }
            Ok(NearestGoal {
                id: case.id.clone(),
                nearest_mm: best.0,
                nearest_sample: data.samples[best.1].sample_index,
            })
        })
        .collect::<Result<Vec<_>, TaskError>>()?;
    let values: Vec<f64> = cases.iter().map(|c| c.nearest_mm as f64).collect();
    if values.is_empty() {
        return Err(TaskError::Empty { what: "suite" });
    }
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Ok(NearestReport {
        suite: suite.spec.name.to_owned(),
        judged_on,
        samples: goals.len(),
        median_nearest_mm: Stats::of(&values).median,
        min_nearest_mm: min,
        max_nearest_mm: max,
        cases,
    })
}
