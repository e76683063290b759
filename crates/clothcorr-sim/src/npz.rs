//! State files: `.npz` archives that numpy reads with `np.load`.
//!
//! Keys: `positions` (N,3) float32, metres; `velocities` (N,3) float32, m/s; `faces` (F,3) int32,
//! counter-clockwise seen from +z in the flat rest pose; `rows`, `cols` int32 scalars. Particle
//! (i, j) is row `i * cols + j`. The rest spacing is not stored: it is SoftGym's 0.00625 m unless
//! loaded with [`load_state_npz_with_spacing`].

use std::path::Path;

use nalgebra::{Point3, Vector3};
use ndarray::{Array0, Array2};

use crate::{ClothMesh, ClothState, PARTICLE_RADIUS, SimError};

/// Writes `state` of `mesh` to `path` atomically.
pub fn save_state_npz(path: &Path, mesh: &ClothMesh, state: &ClothState) -> Result<(), SimError> {
    state.validate(mesh)?;
    let n = mesh.len();
    let positions = Array2::from_shape_fn((n, 3), |(i, a)| state.positions[i][a]);
    let velocities = Array2::from_shape_fn((n, 3), |(i, a)| state.velocities[i][a]);
    let faces = Array2::from_shape_fn((mesh.faces.len(), 3), |(f, a)| mesh.faces[f][a] as i32);
    let rows = Array0::from_elem((), mesh.rows as i32);
    let cols = Array0::from_elem((), mesh.cols as i32);
    clothcorr_io::write_npz_atomic(path, |npz| {
        npz.add("positions", &positions)?;
        npz.add("velocities", &velocities)?;
        npz.add("faces", &faces)?;
        npz.add("rows", &rows)?;
        npz.add("cols", &cols)
    })
    .map_err(|source| SimError::Io { action: "write", path: path.to_owned(), source })
}

/// Reads a state file written by [`save_state_npz`], with the default spacing (0.00625 m).
pub fn load_state_npz(path: &Path) -> Result<(ClothMesh, ClothState), SimError> {
    load_state_npz_with_spacing(path, PARTICLE_RADIUS)
}

/// Reads a state file; `spacing` (m) is the rest distance of the towel it holds. Every key is
/// checked: missing keys, wrong dtypes or shapes, faces that are not the grid's, non-finite
/// numbers all give [`SimError::MalformedStateFile`].
pub fn load_state_npz_with_spacing(
    path: &Path,
    spacing: f32,
) -> Result<(ClothMesh, ClothState), SimError> {
    let bad = |problem: String| SimError::MalformedStateFile { path: path.to_owned(), problem };
    let mut npz = clothcorr_io::open_npz(path).map_err(|e| match e {
        clothcorr_io::NpzError::Io { source, .. } => {
            SimError::Io { action: "open", path: path.to_owned(), source }
        }
        other => bad(other.problem()),
    })?;
    let mut scalar = |name: &str| -> Result<usize, SimError> {
        let a: Array0<i32> = npz
            .by_name(name)
            .map_err(|e| bad(format!("`{name}` must be an int32 scalar ({e})")))?;
        usize::try_from(a.into_scalar()).map_err(|_| bad(format!("`{name}` is negative")))
    };
    let rows = scalar("rows")?;
    let cols = scalar("cols")?;
    let mesh = ClothMesh::grid(rows, cols, spacing).map_err(|e| bad(e.to_string()))?;
    let n = mesh.len();
    let mut vectors = |name: &str| -> Result<Array2<f32>, SimError> {
        let a: Array2<f32> = npz
            .by_name(name)
            .map_err(|e| bad(format!("`{name}` must be a float32 (N,3) array ({e})")))?;
        if a.dim() != (n, 3) {
            return Err(bad(format!(
                "`{name}` has shape {:?} but rows x cols = {rows} x {cols} needs ({n}, 3)",
                a.dim()
            )));
        }
        if let Some(v) = a.iter().find(|v| !v.is_finite()) {
            return Err(bad(format!("`{name}` holds a non-finite value ({v})")));
        }
        Ok(a)
    };
    let positions = vectors("positions")?;
    let velocities = vectors("velocities")?;
    let faces: Array2<i32> = npz
        .by_name("faces")
        .map_err(|e| bad(format!("`faces` must be an int32 (F,3) array ({e})")))?;
    let grid_faces = mesh.faces.iter().flatten().map(|&v| v as i32);
    if faces.dim() != (mesh.faces.len(), 3) || !faces.iter().copied().eq(grid_faces) {
        return Err(bad(format!(
            "`faces` (shape {:?}) are not the triangles of a {rows} x {cols} grid",
            faces.dim()
        )));
    }
    let state = ClothState {
        positions: positions.outer_iter().map(|r| Point3::new(r[0], r[1], r[2])).collect(),
        velocities: velocities.outer_iter().map(|r| Vector3::new(r[0], r[1], r[2])).collect(),
    };
    Ok((mesh, state))
}
