//! Input checks and small helpers shared by the models.

use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Point3;

use crate::error::{NetsError, Result, check_finite};
use crate::layers::{GraphEdges, NeighbourIndex};

/// Checks a batch of clouds `[B, N, C]`: `C == channels`, `B, N > 0`, every value finite.
/// Returns `[B, N]`.
pub(crate) fn check_cloud(what: &str, cloud: &Tensor<3>, channels: usize) -> Result<[usize; 2]> {
    let [b, n, c] = cloud.dims();
    if b == 0 || n == 0 {
        return Err(NetsError::Empty { what: what.into() });
    }
    if c != channels {
        return Err(NetsError::Shape {
            what: what.into(),
            expected: format!("[batch, points, {channels}]"),
            got: vec![b, n, c],
        });
    }
    let values: Vec<f32> =
        cloud.to_data().convert::<f32>().try_into_vec().map_err(|e| NetsError::Shape {
            what: format!("{what} (unreadable tensor data: {e:?})"),
            expected: "f32 data".into(),
            got: vec![b, n, c],
        })?;
    check_finite(what, &values)?;
    Ok([b, n])
}

/// Checks that a graph spans exactly the `rows = B·N` rows of a batch.
pub(crate) fn check_graph(
    what: &str,
    edges: &GraphEdges,
    batch: usize,
    points: usize,
) -> Result<()> {
    if edges.num_nodes() != batch * points {
        return Err(NetsError::Shape {
            what: what.into(),
            expected: format!(
                "a graph over B·N = {batch}·{points} = {} nodes (use GraphEdges::repeat(B) on \
                 the one-sample graph)",
                batch * points
            ),
            got: vec![edges.num_nodes()],
        });
    }
    Ok(())
}

/// Subtracts each cloud's centroid from its xyz: `[B, N, 3]` → `[B, N, 3]`, and returns the
/// centroids `[B, 1, 3]` too.
pub(crate) fn centre(xyz: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let mean = xyz.clone().mean_dim(1);
    (xyz - mean.clone(), mean)
}

/// The towel's mesh graph over `num_nodes` particles from its undirected mesh `edges` (both
/// directions of every edge, one self-loop per node), for one sample; [`GraphEdges::repeat`]
/// makes the batched one. A `ClothMesh` gives `mesh_graph(mesh.len(), &mesh.edges, device)`.
pub fn mesh_graph(num_nodes: usize, edges: &[[u32; 2]], device: &Device) -> Result<GraphEdges> {
    let edges: Vec<[usize; 2]> = edges.iter().map(|&[a, b]| [a as usize, b as usize]).collect();
    Ok(GraphEdges::undirected_with_self_loops(num_nodes, &edges, device)?)
}

/// The `k`-nearest-neighbour graph of each cloud (each point receives from its `k` nearest
/// others, plus one self-loop), stacked over the batch's `B·N` rows: the graph a pick net runs
/// on where there is no mesh (a camera's unlabelled points). Needs more than `k` points per
/// cloud.
pub fn knn_graph(clouds: &[Vec<Point3<f32>>], k: usize, device: &Device) -> Result<GraphEdges> {
    if clouds.is_empty() {
        return Err(NetsError::Empty { what: "kNN graph batch".into() });
    }
    let mut edges = Vec::new();
    let mut offset = 0usize;
    for cloud in clouds {
        if cloud.len() <= k {
            return Err(NetsError::Shape {
                what: "kNN graph cloud".into(),
                expected: format!("more than k = {k} points"),
                got: vec![cloud.len()],
            });
        }
        let neighbours = clothcorr_geom::knn_self(cloud, k, clothcorr_geom::SelfMatch::Exclude)?;
        for (i, row) in neighbours.rows().enumerate() {
            edges.extend(row.iter().map(|&j| [offset + j, offset + i]));
        }
        offset += cloud.len();
    }
    Ok(GraphEdges::with_self_loops(offset, &edges, device)?)
}

/// Serialises seeded initialisations: burn's backends keep one random generator per backend,
/// shared by every thread.
static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Builds a module with `build` after seeding `device`'s random generator with `seed`, and
/// materialises every (lazy) parameter before releasing the generator, so that the same seed
/// gives the same weights bit for bit. Deterministic as long as no other thread draws random
/// tensors on the same backend at the same time outside this function.
pub fn init_seeded<M: burn::module::Module>(
    device: &Device,
    seed: u64,
    build: impl FnOnce(&Device) -> Result<M>,
) -> Result<M> {
    struct Materialise;
    impl burn::module::ModuleVisitor for Materialise {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    let _guard = INIT_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    device.seed(seed);
    let module = build(device)?;
    module.visit(&mut Materialise);
    Ok(module)
}

/// Stacks equally sized clouds into a `[B, N, 3]` tensor.
pub fn clouds_tensor(clouds: &[Vec<Point3<f32>>], device: &Device) -> Result<Tensor<3>> {
    let n = clouds.first().map_or(0, Vec::len);
    if n == 0 {
        return Err(NetsError::Empty { what: "cloud batch".into() });
    }
    if let Some(other) = clouds.iter().find(|c| c.len() != n) {
        return Err(NetsError::Shape {
            what: "cloud batch".into(),
            expected: format!("every cloud with the first one's {n} points (resample them)"),
            got: vec![other.len()],
        });
    }
    let flat: Vec<f32> =
        clouds.iter().flat_map(|c| c.iter().flat_map(|p| [p.x, p.y, p.z])).collect();
    check_finite("cloud batch", &flat)?;
    Ok(Tensor::from_data(TensorData::new(flat, [clouds.len(), n, 3]), device))
}

/// The `k`-nearest-neighbour index (self included first, as DGCNN's `topk`) of each cloud,
/// stacked over the batch's `B·N` rows, from `clothcorr_geom::knn_self`.
pub fn knn_index(clouds: &[Vec<Point3<f32>>], k: usize, device: &Device) -> Result<NeighbourIndex> {
    let mut per_cloud = Vec::with_capacity(clouds.len());
    for cloud in clouds {
        if cloud.len() < k {
            return Err(NetsError::Shape {
                what: "kNN cloud".into(),
                expected: format!("at least k = {k} points"),
                got: vec![cloud.len()],
            });
        }
        let neighbours = clothcorr_geom::knn_self(cloud, k, clothcorr_geom::SelfMatch::Include)?;
        per_cloud.push(NeighbourIndex::new(neighbours.as_flat(), k, cloud.len(), device)?);
    }
    let refs: Vec<&NeighbourIndex> = per_cloud.iter().collect();
    Ok(NeighbourIndex::stack(&refs, device)?)
}
