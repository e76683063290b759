//! numpy arrays in and out: points as `(N, 3)` float32, images as `(H, W)` / `(H, W, 3)`.
//! Shapes and finiteness are checked here, before any array reaches the libraries.

use nalgebra::Point3;
use ndarray::{Array, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::bad;

/// A float32 array of `shape` holding `data` (row-major).
pub fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let a = Array::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| bad(format!("internal: array of shape {shape:?}: {e}")))?;
    Ok(a.into_pyarray(py))
}

/// `(N, 3)` float32 of `points`.
pub fn points<'py>(
    py: Python<'py>,
    points: &[Point3<f32>],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    array(py, &[points.len(), 3], points.iter().flat_map(|p| [p.x, p.y, p.z]).collect())
}

/// The `(N, 3)` array `a` as points; `rows` is the N it must have, when fixed. Non-finite
/// values are refused, naming `what`.
pub fn read_points(
    a: &PyReadonlyArrayDyn<'_, f32>,
    what: &str,
    rows: Option<usize>,
) -> PyResult<Vec<Point3<f32>>> {
    let shape = a.shape();
    if shape.len() != 2 || shape[1] != 3 || rows.is_some_and(|n| n != shape[0]) {
        let want = rows.map_or("(N, 3)".to_owned(), |n| format!("({n}, 3)"));
        return Err(bad(format!("{what}: shape {shape:?}, expected {want}")));
    }
    let view = a.as_array();
    let values: Vec<f32> = view.iter().copied().collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("{what}: row {} is not finite ({})", i / 3, values[i])));
    }
    Ok(values.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect())
}

/// The values of `a`, whose shape must be `shape`, row-major (non-finite values kept: the
/// libraries name them in their own errors).
pub fn read_exact(
    a: &PyReadonlyArrayDyn<'_, f32>,
    what: &str,
    shape: &[usize],
) -> PyResult<Vec<f32>> {
    if a.shape() != shape {
        return Err(bad(format!("{what}: shape {:?}, expected {shape:?}", a.shape())));
    }
    Ok(a.as_array().iter().copied().collect())
}
