//! The simulator and the camera from Python: `Simulator` (a towel you pick-and-place, as
//! `clothcorr sim pick-place` does), state files, and the camera's view of a state.

use std::path::PathBuf;
use std::sync::Mutex;

use clothcorr_sim::{
    Arm, ClothMesh, ClothSim, ClothState, PickPlace, SimParams, TowelParams, load_state_npz,
    save_state_npz,
};
use clothcorr_vision::{ObserveOptions, PinholeCamera};
use nalgebra::{Point3, Vector3};
use numpy::{PyArrayDyn, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{array, points, read_points};
use crate::{bad, py_err};

/// The default towel's mesh at `rows × cols` (default 48 × 48).
pub(crate) fn default_mesh(
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<(TowelParams, ClothMesh)> {
    let d = TowelParams::default();
    let towel = TowelParams { rows: rows.unwrap_or(d.rows), cols: cols.unwrap_or(d.cols), ..d };
    let mesh = towel.mesh().map_err(py_err)?;
    Ok((towel, mesh))
}

/// A state of `mesh` from `positions` (and `velocities`, default zero), checked.
pub(crate) fn checked_state(
    mesh: &ClothMesh,
    positions: &PyReadonlyArrayDyn<'_, f32>,
    velocities: Option<&PyReadonlyArrayDyn<'_, f32>>,
) -> PyResult<ClothState> {
    let positions = read_points(positions, "positions", Some(mesh.len()))?;
    let velocities = match velocities {
        Some(v) => {
            read_points(v, "velocities", Some(mesh.len()))?.into_iter().map(|p| p.coords).collect()
        }
        None => vec![Vector3::zeros(); mesh.len()],
    };
    let state = ClothState { positions, velocities };
    state.validate(mesh).map_err(py_err)?;
    Ok(state)
}

/// A pick-and-place from `pick` and `place`, `(3,)` for one arm or `(A, 3)` for A arms.
fn action_of(
    pick: &PyReadonlyArrayDyn<'_, f32>,
    place: &PyReadonlyArrayDyn<'_, f32>,
) -> PyResult<PickPlace> {
    let rows = |a: &PyReadonlyArrayDyn<'_, f32>, what: &str| -> PyResult<Vec<Point3<f32>>> {
        if a.shape() == [3] {
            let v: Vec<f32> = a.as_array().iter().copied().collect();
            Ok(vec![Point3::new(v[0], v[1], v[2])])
        } else if a.shape().len() == 2 && a.shape()[1] == 3 {
            Ok(a.as_array().rows().into_iter().map(|r| Point3::new(r[0], r[1], r[2])).collect())
        } else {
            Err(bad(format!("{what}: shape {:?}, expected (3,) or (arms, 3)", a.shape())))
        }
    };
    let (picks, places) = (rows(pick, "pick")?, rows(place, "place")?);
    if picks.len() != places.len() {
        return Err(bad(format!("{} picks but {} places", picks.len(), places.len())));
    }
    Ok(PickPlace {
        arms: picks.into_iter().zip(places).map(|(pick, place)| Arm { pick, place }).collect(),
    })
}

use numpy::PyUntypedArrayMethods;

/// One simulated towel (**privileged**: it is the simulator itself).
#[pyclass(module = "clothcorr._clothcorr")]
pub struct Simulator {
    sim: Mutex<ClothSim>,
}

impl Simulator {
    fn sim(&self) -> PyResult<std::sync::MutexGuard<'_, ClothSim>> {
        self.sim.try_lock().map_err(|_| bad("the simulator is in use by another thread"))
    }
}

#[pymethods]
impl Simulator {
    /// The default towel (48 × 48, or `rows × cols`) lying flat, or the state in the state
    /// file `state` (as `clothcorr sim pick-place --from`).
    #[new]
    #[pyo3(signature = (state = None, rows = None, cols = None))]
    fn new(state: Option<PathBuf>, rows: Option<usize>, cols: Option<usize>) -> PyResult<Self> {
        let params = SimParams::default();
        let sim = match state {
            Some(path) => {
                if rows.is_some() || cols.is_some() {
                    return Err(bad("give a state file or rows/cols, not both"));
                }
                let (mesh, state) = load_state_npz(&path).map_err(py_err)?;
                ClothSim::new(mesh, TowelParams::default().mass, params, &state)
            }
            None => ClothSim::flat(&default_mesh(rows, cols)?.0, params),
        }
        .map_err(py_err)?;
        Ok(Self { sim: Mutex::new(sim) })
    }

    /// Runs one pick-and-place: `pick` and `place` are `(3,)` (one arm) or `(A, 3)` (A arms),
    /// world frame, m. Returns the report (steps simulated, particles grasped, …) as a dict.
    fn pick_place<'py>(
        &self,
        py: Python<'py>,
        pick: PyReadonlyArrayDyn<'py, f32>,
        place: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let action = action_of(&pick, &place)?;
        let mut guard = self.sim()?;
        let sim: &mut ClothSim = &mut guard;
        let report = py.detach(|| sim.pick_place(&action)).map_err(py_err)?;
        let d = PyDict::new(py);
        d.set_item("steps_simulated", report.steps_simulated)?;
        d.set_item("steps_skipped", report.steps_skipped)?;
        d.set_item("settle_steps", report.settle_steps)?;
        d.set_item("grasped", report.grasped)?;
        d.set_item("release_z", report.release_z)?;
        d.set_item("final_max_speed", report.final_max_speed)?;
        d.set_item("settled", report.settled)?;
        Ok(d)
    }

    /// Particle positions, `(P, 3)` float32, m.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        points(py, &self.sim()?.state().positions)
    }

    /// Particle velocities, `(P, 3)` float32, m/s.
    #[getter]
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let v: Vec<f32> =
            self.sim()?.state().velocities.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
        array(py, &[v.len() / 3, 3], v)
    }

    /// Particle rows and columns of the towel.
    #[getter]
    fn shape(&self) -> PyResult<(usize, usize)> {
        let sim = self.sim()?;
        Ok((sim.mesh().rows, sim.mesh().cols))
    }

    /// Writes the state as a state file (`.npz`, readable with `numpy.load`).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        let sim = self.sim()?;
        save_state_npz(&path, sim.mesh(), &sim.state()).map_err(py_err)
    }
}

/// Reads a state file, checked: `positions`, `velocities` (`(P, 3)` float32), `rows`, `cols`.
#[pyfunction]
fn load_state<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let (mesh, state) = load_state_npz(&path).map_err(py_err)?;
    let d = PyDict::new(py);
    d.set_item("positions", points(py, &state.positions)?)?;
    let v: Vec<f32> = state.velocities.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
    d.set_item("velocities", array(py, &[v.len() / 3, 3], v)?)?;
    d.set_item("rows", mesh.rows)?;
    d.set_item("cols", mesh.cols)?;
    Ok(d)
}

/// Writes `positions` (and `velocities`) of the `rows × cols` towel as a state file.
#[pyfunction]
#[pyo3(signature = (path, positions, velocities = None, rows = None, cols = None))]
fn save_state(
    path: PathBuf,
    positions: PyReadonlyArrayDyn<'_, f32>,
    velocities: Option<PyReadonlyArrayDyn<'_, f32>>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<()> {
    let (_, mesh) = default_mesh(rows, cols)?;
    let state = checked_state(&mesh, &positions, velocities.as_ref())?;
    save_state_npz(&path, &mesh, &state).map_err(py_err)
}

/// The camera's view of `positions` (the `rows × cols` towel): `depth` (`(H, W)` float32, m
/// along the optical axis, 0 = background), `visible` (`(P,)` bool per particle) and `cloud`
/// (the back-projected depth pixels, world frame, m; resampled to `points` with `seed` when
/// given).
#[pyfunction]
#[pyo3(signature = (positions, rows = None, cols = None, points = None, seed = 0))]
fn observe<'py>(
    py: Python<'py>,
    positions: PyReadonlyArrayDyn<'py, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
    points: Option<usize>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let (_, mesh) = default_mesh(rows, cols)?;
    let state = checked_state(&mesh, &positions, None)?;
    let camera = PinholeCamera::fabricflownet();
    let options = ObserveOptions { n: points, seed, ..ObserveOptions::default() };
    let view = clothcorr_vision::observe(&camera, &mesh, &state, &options).map_err(py_err)?;
    let d = PyDict::new(py);
    let (w, h) = (view.depth.width(), view.depth.height());
    d.set_item("depth", array(py, &[h, w], view.depth.depth().to_vec())?)?;
    d.set_item("visible", array(py, &[view.visible.len()], view.visible)?)?;
    d.set_item("cloud", crate::arrays::points(py, &view.cloud.points)?)?;
    Ok(d)
}

/// A shaded picture of `positions` through the camera, `(H, W, 3)` uint8.
#[pyfunction]
#[pyo3(signature = (positions, rows = None, cols = None))]
fn render<'py>(
    py: Python<'py>,
    positions: PyReadonlyArrayDyn<'py, f32>,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let (_, mesh) = default_mesh(rows, cols)?;
    let state = checked_state(&mesh, &positions, None)?;
    let camera = PinholeCamera::fabricflownet();
    let img = clothcorr_vision::render_rgb(&camera, &mesh, &state).map_err(py_err)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    array(py, &[h, w, 3], img.into_raw())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Simulator>()?;
    m.add_function(wrap_pyfunction!(load_state, m)?)?;
    m.add_function(wrap_pyfunction!(save_state, m)?)?;
    m.add_function(wrap_pyfunction!(observe, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    Ok(())
}
