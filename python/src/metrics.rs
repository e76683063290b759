//! The metrics from Python, on positions arrays of the default towel (or `rows × cols`).

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_tasks::TaskError;
use clothcorr_tasks::metrics::{
    EpisodeMetrics, particle_distance_aligned_mm, particle_distance_mm, particle_distance_sym_mm,
};
use numpy::PyReadonlyArrayDyn;
use pyo3::prelude::*;

use crate::sim::{checked_state, default_mesh};
use crate::{bad, py_err};

/// `metric` of `achieved` against `goal`, both checked against the towel of `rows × cols`.
fn distance(
    metric: fn(&ClothMesh, &ClothState, &ClothState) -> Result<f32, TaskError>,
    achieved: &PyReadonlyArrayDyn<'_, f32>,
    goal: &PyReadonlyArrayDyn<'_, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<f32> {
    let (_, mesh) = default_mesh(rows, cols)?;
    let (a, g) = (checked_state(&mesh, achieved, None)?, checked_state(&mesh, goal, None)?);
    metric(&mesh, &a, &g).map_err(py_err)
}

/// Mean particle distance between `achieved` and `goal` (`(P, 3)`, m), mm.
#[pyfunction]
#[pyo3(signature = (achieved, goal, rows = None, cols = None))]
fn particle_distance(
    achieved: PyReadonlyArrayDyn<'_, f32>,
    goal: PyReadonlyArrayDyn<'_, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<f32> {
    distance(particle_distance_mm, &achieved, &goal, rows, cols)
}

/// The particle distance minimised over the towel's symmetries (what smoothing is judged on), mm.
#[pyfunction]
#[pyo3(signature = (achieved, goal, rows = None, cols = None))]
fn particle_distance_sym(
    achieved: PyReadonlyArrayDyn<'_, f32>,
    goal: PyReadonlyArrayDyn<'_, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<f32> {
    distance(particle_distance_sym_mm, &achieved, &goal, rows, cols)
}

/// The particle distance after the least-squares rigid motion of `achieved` onto `goal` in the table plane (heights kept), mm.
#[pyfunction]
#[pyo3(signature = (achieved, goal, rows = None, cols = None))]
fn particle_distance_aligned(
    achieved: PyReadonlyArrayDyn<'_, f32>,
    goal: PyReadonlyArrayDyn<'_, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<f32> {
    distance(particle_distance_aligned_mm, &achieved, &goal, rows, cols)
}

/// Every episode metric of `achieved` against `goal` from `start` (as `clothcorr eval`'s
/// per-case rows), JSON text.
#[pyfunction]
#[pyo3(signature = (start, achieved, goal, rows = None, cols = None))]
fn episode_metrics_json(
    start: PyReadonlyArrayDyn<'_, f32>,
    achieved: PyReadonlyArrayDyn<'_, f32>,
    goal: PyReadonlyArrayDyn<'_, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<String> {
    let (_, mesh) = default_mesh(rows, cols)?;
    let s = checked_state(&mesh, &start, None)?;
    let a = checked_state(&mesh, &achieved, None)?;
    let g = checked_state(&mesh, &goal, None)?;
    let m = EpisodeMetrics::measure(&mesh, &s, &a, &g).map_err(py_err)?;
    serde_json::to_string(&m).map_err(|e| bad(e.to_string()))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(particle_distance, m)?)?;
    m.add_function(wrap_pyfunction!(particle_distance_sym, m)?)?;
    m.add_function(wrap_pyfunction!(particle_distance_aligned, m)?)?;
    m.add_function(wrap_pyfunction!(episode_metrics_json, m)?)?;
    Ok(())
}
