//! Flow averaged over the towel's symmetries (`ffan:sym=mesh|grid`, beyond the thesis).
//!
//! A square towel's grid maps onto itself under a half turn and mirrors (and, square, quarter
//! turns and transposes): relabel every particle by such a symmetry and move both clouds by the
//! matching isometry of the table, and the pair (observation, goal) is another valid input whose
//! flow is the original's, moved the same way. 3DFlowNet is not equivariant to these maps, and
//! its errors differ between the copies, so the flow of each copy, mapped back, is averaged
//! (test-time augmentation). `mesh` keeps the symmetries that also map the simulator's triangle
//! diagonals onto themselves (so the graph the net sees is exactly the training one); `grid`
//! takes all of [`grid_symmetries`].

use std::collections::HashSet;

use clothcorr_sim::ClothMesh;
use clothcorr_tasks::{TaskError, grid_symmetries};
use nalgebra::{Matrix2, Point3, Vector2, Vector3};

use super::FlowEstimator;

/// Which of the towel's symmetries [`SymmetrizedFlow`] averages over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Symmetries {
    /// The grid symmetries that map the mesh's edges onto edges (4 for the simulator's mesh:
    /// identity, half turn and the two diagonal mirrors).
    Mesh,
    /// Every grid symmetry (8 for a square towel, 4 for an oblong one).
    Grid,
}

/// One symmetry: `perm[k]` is the particle that takes particle k's place, `linear` the map of
/// the table plane that carries the rest grid along (about the towel's centre).
#[derive(Debug, Clone)]
pub(crate) struct Symmetry {
    pub(crate) perm: Vec<u32>,
    pub(crate) linear: Matrix2<f32>,
}

impl Symmetry {
    /// The copy of `cloud` this symmetry makes: particle k of the copy is particle `perm[k]`,
    /// its xy carried about `centre` by `linear`.
    pub(crate) fn map_cloud(
        &self,
        cloud: &[Point3<f32>],
        centre: Vector2<f32>,
    ) -> Vec<Point3<f32>> {
        self.perm
            .iter()
            .map(|&p| {
                let q = cloud[p as usize];
                let xy = self.linear * (q.xy().coords - centre) + centre;
                Point3::new(xy.x, xy.y, q.z)
            })
            .collect()
    }

    /// The copy of a per-particle vector field (a flow): relabelled and turned, not moved.
    pub(crate) fn map_field(&self, field: &[Vector3<f32>]) -> Vec<Vector3<f32>> {
        self.perm
            .iter()
            .map(|&p| {
                let f = field[p as usize];
                let xy = self.linear * f.xy();
                Vector3::new(xy.x, xy.y, f.z)
            })
            .collect()
    }

    /// The copy of per-particle values that do not turn (scores, counts).
    pub(crate) fn map_values<T: Copy>(&self, values: &[T]) -> Vec<T> {
        self.perm.iter().map(|&p| values[p as usize]).collect()
    }
}

/// A [`FlowEstimator`] that averages another over the towel's symmetries (module docs).
pub struct SymmetrizedFlow {
    inner: Box<dyn FlowEstimator>,
    which: Symmetries,
    name: String,
    cache: Option<((usize, usize), Vec<Symmetry>)>,
}

impl SymmetrizedFlow {
    /// `inner` averaged over `which`.
    pub fn new(inner: Box<dyn FlowEstimator>, which: Symmetries) -> Self {
        let name = format!("{}+sym", inner.name());
        Self { inner, which, name, cache: None }
    }

    /// Makes the cached symmetries `mesh`'s.
    fn cache_symmetries(&mut self, mesh: &ClothMesh) {
        let key = (mesh.rows, mesh.cols);
        if self.cache.as_ref().is_none_or(|(k, _)| *k != key) {
            self.cache = Some((key, symmetries_of(mesh, self.which)));
        }
    }
}

/// The xy centroid of a cloud: the point the symmetries turn it about.
pub(crate) fn xy_centre(cloud: &[Point3<f32>]) -> Vector2<f32> {
    cloud.iter().fold(Vector2::zeros(), |s, p| s + p.xy().coords) / cloud.len().max(1) as f32
}

pub(crate) fn symmetries_of(mesh: &ClothMesh, which: Symmetries) -> Vec<Symmetry> {
    let edges: HashSet<[u32; 2]> = mesh.edges.iter().copied().collect();
    let rest = |k: usize| {
        let (i, j) = ((k / mesh.cols) as f64, (k % mesh.cols) as f64);
        Vector2::new(j - (mesh.cols - 1) as f64 / 2.0, i - (mesh.rows - 1) as f64 / 2.0)
    };
    grid_symmetries(mesh)
        .into_iter()
        .filter(|perm| {
            which == Symmetries::Grid
                || mesh.edges.iter().all(|&[a, b]| {
                    let (x, y) = (perm[a as usize], perm[b as usize]);
                    edges.contains(&[x.min(y), x.max(y)])
                })
        })
        .filter_map(|perm| {
            // The linear map L with L (rest(perm k) − centre) = rest(k) − centre, by least
            // squares over the grid (exact: a grid symmetry is an isometry).
            let (mut a, mut b) = (Matrix2::<f64>::zeros(), Matrix2::<f64>::zeros());
            for (k, &p) in perm.iter().enumerate() {
                let (d, s) = (rest(k), rest(p as usize));
                a += d * s.transpose();
                b += s * s.transpose();
            }
            let linear = (a * b.try_inverse()?).cast::<f32>();
            Some(Symmetry { perm, linear })
        })
        .collect()
}

impl FlowEstimator for SymmetrizedFlow {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_ground_truth(&self) -> bool {
        self.inner.is_ground_truth()
    }

    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        super::check_clouds_of(obs, goal, mesh)?;
        let centre = xy_centre(obs);
        self.cache_symmetries(mesh);
        // Borrows the cache and the inner estimator, two fields, side by side.
        let symmetries = self.cache.as_ref().map_or(&[][..], |(_, s)| s.as_slice());
        let mut total = vec![Vector3::zeros(); obs.len()];
        for s in symmetries {
            let flow =
                self.inner.flow(&s.map_cloud(obs, centre), &s.map_cloud(goal, centre), mesh)?;
            // L is orthogonal: its inverse is its transpose.
            let back = s.linear.transpose();
            for (f, &p) in flow.iter().zip(&s.perm) {
                let xy = back * f.xy();
                total[p as usize] += Vector3::new(xy.x, xy.y, f.z);
            }
        }
        let count = symmetries.len().max(1) as f32;
        Ok(total.into_iter().map(|f| f / count).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::super::GroundTruthFlow;
    use super::*;

    #[test]
    fn the_simulator_mesh_has_four_symmetries_and_the_exact_flow_survives_averaging() {
        let mesh = ClothMesh::grid(6, 6, 0.02).unwrap();
        assert_eq!(symmetries_of(&mesh, Symmetries::Mesh).len(), 4);
        assert_eq!(symmetries_of(&mesh, Symmetries::Grid).len(), 8);
        // Every symmetry carries the flat grid onto itself.
        let flat: Vec<Point3<f32>> = (0..36)
            .map(|k| Point3::new((k % 6) as f32 * 0.02 + 0.1, (k / 6) as f32 * 0.02 - 0.3, 0.0))
            .collect();
        let centre = Vector2::new(0.15, -0.25);
        for s in symmetries_of(&mesh, Symmetries::Grid) {
            for (k, &p) in s.perm.iter().enumerate() {
                let xy = s.linear * (flat[p as usize].xy().coords - centre) + centre;
                assert!((xy - flat[k].xy().coords).norm() < 1e-5);
            }
        }
        // An exact estimator stays exact: each copy's flow maps back to the same one.
        let goal: Vec<Point3<f32>> = flat
            .iter()
            .enumerate()
            .map(|(k, p)| p + Vector3::new(0.01 * k as f32, -0.002 * k as f32, 0.001))
            .collect();
        for which in [Symmetries::Mesh, Symmetries::Grid] {
            let mut sym = SymmetrizedFlow::new(Box::new(GroundTruthFlow), which);
            let f = sym.flow(&flat, &goal, &mesh).unwrap();
            for ((f, g), o) in f.iter().zip(&goal).zip(&flat) {
                assert!((f - (g - o)).norm() < 1e-5);
            }
        }
    }
}
