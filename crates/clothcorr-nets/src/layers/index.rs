//! Validated index inputs shared by the layers: edge lists with self-loops and fixed-k
//! neighbour lists, each kept both on the host (to batch them) and as burn `Int` tensors.

use std::sync::Arc;

use burn::tensor::{Device, Int, Tensor, TensorData};

use super::LayerError;
use super::graph_attention::IncomingEdges;

fn index_tensor(host: &[i64], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(TensorData::new(host.to_vec(), [host.len()]), device)
}

/// A directed graph as PyG's `edge_index` `[2, E]` (row 0 sources `j`, row 1 targets `i`; a
/// message flows `j → i`), with **exactly one self-loop per node**: existing self-loops are
/// removed and one is appended per node, as PyG's `GATConv` does (`remove_self_loops` then
/// `add_self_loops`). A batch of graphs is their disjoint union ([`GraphEdges::disjoint_union`],
/// [`GraphEdges::repeat`]) with node indices offset by the nodes before them.
#[derive(Debug, Clone)]
pub struct GraphEdges {
    num_nodes: usize,
    sources_host: Vec<i64>,
    targets_host: Vec<i64>,
    sources: Tensor<1, Int>,
    targets: Tensor<1, Int>,
    /// The edges grouped by target, for GATConv's fused aggregation (shared by clones).
    incoming: Arc<IncomingEdges>,
}

impl GraphEdges {
    /// Builds the edge set from directed `(source, target)` pairs on `num_nodes` nodes.
    ///
    /// Errors if an index is `>= num_nodes` or the graph has no nodes.
    pub fn with_self_loops(
        num_nodes: usize,
        edges: &[[usize; 2]],
        device: &Device,
    ) -> Result<Self, LayerError> {
        if num_nodes == 0 {
            return Err(LayerError::Empty { what: "graph", fix: "give at least one node" });
        }
        let mut sources_host = Vec::with_capacity(edges.len() + num_nodes);
        let mut targets_host = Vec::with_capacity(edges.len() + num_nodes);
        for &[s, t] in edges {
            for index in [s, t] {
                if index >= num_nodes {
                    return Err(LayerError::IndexOutOfRange {
                        what: "graph edge",
                        index,
                        len: num_nodes,
                    });
                }
            }
            if s != t {
                sources_host.push(s as i64);
                targets_host.push(t as i64);
            }
        }
        for n in 0..num_nodes as i64 {
            sources_host.push(n);
            targets_host.push(n);
        }
        Ok(Self::from_host(num_nodes, sources_host, targets_host, device))
    }

    /// Like [`GraphEdges::with_self_loops`] for undirected edges (a mesh's edge list): each
    /// `[a, b]` becomes the two directed edges `a → b` and `b → a`.
    pub fn undirected_with_self_loops(
        num_nodes: usize,
        edges: &[[usize; 2]],
        device: &Device,
    ) -> Result<Self, LayerError> {
        let directed: Vec<[usize; 2]> = edges.iter().flat_map(|&[a, b]| [[a, b], [b, a]]).collect();
        Self::with_self_loops(num_nodes, &directed, device)
    }

    fn from_host(
        num_nodes: usize,
        sources_host: Vec<i64>,
        targets_host: Vec<i64>,
        device: &Device,
    ) -> Self {
        let sources = index_tensor(&sources_host, device);
        let targets = index_tensor(&targets_host, device);
        let incoming = Arc::new(IncomingEdges::new(num_nodes, &sources_host, &targets_host));
        Self { num_nodes, sources_host, targets_host, sources, targets, incoming }
    }

    /// The disjoint union of `graphs` (a batch): graph `g`'s nodes follow those of graphs `< g`.
    /// The tensors live on `device`.
    pub fn disjoint_union(graphs: &[&GraphEdges], device: &Device) -> Result<Self, LayerError> {
        if graphs.is_empty() {
            return Err(LayerError::Empty { what: "graph batch", fix: "give at least one graph" });
        }
        let mut offset = 0i64;
        let mut sources_host = Vec::new();
        let mut targets_host = Vec::new();
        for graph in graphs {
            sources_host.extend(graph.sources_host.iter().map(|s| s + offset));
            targets_host.extend(graph.targets_host.iter().map(|t| t + offset));
            offset += graph.num_nodes as i64;
        }
        Ok(Self::from_host(offset as usize, sources_host, targets_host, device))
    }

    /// `batch` copies of this graph as one disjoint union (the same mesh for every sample).
    pub fn repeat(&self, batch: usize) -> Result<Self, LayerError> {
        let copies = vec![self; batch];
        Self::disjoint_union(&copies, &self.sources.device())
    }

    /// The same graph with its tensors on `device` (e.g. an autodiff device for training).
    pub fn to_device(&self, device: &Device) -> Self {
        Self::from_host(
            self.num_nodes,
            self.sources_host.clone(),
            self.targets_host.clone(),
            device,
        )
    }

    /// Number of nodes.
    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }

    /// Edges arriving at each node, self-loops not counted (on the mesh graph: 2 or 3 at a
    /// corner, fewer on the border than inside).
    pub fn in_degrees(&self) -> Vec<usize> {
        // Every node has exactly one self-loop (the constructors add it).
        self.incoming.counts().map(|c| c - 1).collect()
    }

    /// Number of directed edges, self-loops included.
    pub fn num_edges(&self) -> usize {
        self.sources_host.len()
    }

    /// Source node `j` of every edge, `[E]`.
    pub fn sources(&self) -> &Tensor<1, Int> {
        &self.sources
    }

    /// Target node `i` of every edge, `[E]`.
    pub fn targets(&self) -> &Tensor<1, Int> {
        &self.targets
    }

    /// The edges grouped by target node.
    pub(crate) fn incoming(&self) -> &Arc<IncomingEdges> {
        &self.incoming
    }
}

/// `k` neighbours for each of `num_queries` query rows, as indices into `num_sources` rows
/// (kNN for EdgeConv, ball query for set abstraction, 3-NN for feature propagation). Stored
/// flat, `[num_queries * k]`, query-major. Batches of clouds stack their indices with offsets
/// ([`NeighbourIndex::stack`], [`NeighbourIndex::repeat`]), matching the `[B * N, C]` row layout.
#[derive(Debug, Clone)]
pub struct NeighbourIndex {
    k: usize,
    num_sources: usize,
    host: Vec<i64>,
    flat: Tensor<1, Int>,
}

impl NeighbourIndex {
    /// Wraps `flat` (`num_queries * k` indices, query-major) into `num_sources` rows.
    ///
    /// Errors if `k == 0`, `flat.len()` is not a multiple of `k`, or an index is out of range.
    pub fn new(
        flat: &[usize],
        k: usize,
        num_sources: usize,
        device: &Device,
    ) -> Result<Self, LayerError> {
        if k == 0 || flat.is_empty() || !flat.len().is_multiple_of(k) {
            return Err(LayerError::Shape {
                what: "neighbour index",
                expected: format!("a non-empty multiple of k = {k} indices"),
                got: vec![flat.len()],
                fix: "give k >= 1 neighbours for every query point",
            });
        }
        if let Some(&index) = flat.iter().find(|&&i| i >= num_sources) {
            return Err(LayerError::IndexOutOfRange {
                what: "neighbour index",
                index,
                len: num_sources,
            });
        }
        let host: Vec<i64> = flat.iter().map(|&i| i as i64).collect();
        let flat = index_tensor(&host, device);
        Ok(Self { k, num_sources, host, flat })
    }

    /// Stacks per-cloud indices into one batch: cloud `b`'s queries follow those of clouds `< b`
    /// and its indices are offset by their source rows. All must share `k`.
    pub fn stack(indices: &[&NeighbourIndex], device: &Device) -> Result<Self, LayerError> {
        let Some(first) = indices.first() else {
            return Err(LayerError::Empty {
                what: "neighbour index batch",
                fix: "give at least one cloud",
            });
        };
        let k = first.k;
        let mut offset = 0usize;
        let mut flat = Vec::new();
        for index in indices {
            if index.k != k {
                return Err(LayerError::Config(format!(
                    "stacked neighbour indices have k = {} and {k}; use one k per batch",
                    index.k
                )));
            }
            flat.extend(index.host.iter().map(|&i| i as usize + offset));
            offset += index.num_sources;
        }
        Self::new(&flat, k, offset, device)
    }

    /// `batch` copies of this index as one batch (the same neighbourhoods for every sample).
    pub fn repeat(&self, batch: usize) -> Result<Self, LayerError> {
        let copies = vec![self; batch];
        Self::stack(&copies, &self.flat.device())
    }

    /// The same index with its tensor on `device`.
    pub fn to_device(&self, device: &Device) -> Self {
        Self {
            k: self.k,
            num_sources: self.num_sources,
            host: self.host.clone(),
            flat: index_tensor(&self.host, device),
        }
    }

    /// Neighbours per query.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Number of query rows.
    pub fn num_queries(&self) -> usize {
        self.host.len() / self.k
    }

    /// Number of rows the indices point into.
    pub fn num_sources(&self) -> usize {
        self.num_sources
    }

    /// The indices, `[num_queries * k]`, query-major.
    pub fn flat(&self) -> &Tensor<1, Int> {
        &self.flat
    }

    /// The indices on the host, query-major.
    pub fn as_host(&self) -> &[i64] {
        &self.host
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn self_loops_are_replaced_by_exactly_one_per_node() {
        let device = Device::flex();
        let graph =
            GraphEdges::with_self_loops(3, &[[0, 1], [1, 1], [2, 0], [0, 0]], &device).unwrap();
        assert_eq!(graph.sources_host, vec![0, 2, 0, 1, 2]);
        assert_eq!(graph.targets_host, vec![1, 0, 0, 1, 2]);
        let batch = graph.repeat(2).unwrap();
        assert_eq!(batch.num_nodes(), 6);
        assert_eq!(batch.sources_host[5..], [3, 5, 3, 4, 5]);
    }

    #[test]
    fn bad_indices_are_errors() {
        let device = Device::flex();
        assert!(matches!(
            GraphEdges::with_self_loops(2, &[[0, 2]], &device),
            Err(LayerError::IndexOutOfRange { index: 2, .. })
        ));
        assert!(GraphEdges::with_self_loops(0, &[], &device).is_err());
        assert!(NeighbourIndex::new(&[0, 1, 2], 2, 3, &device).is_err());
        assert!(NeighbourIndex::new(&[0, 3], 2, 3, &device).is_err());
        let index = NeighbourIndex::new(&[0, 1, 1, 0], 2, 2, &device).unwrap();
        let stacked = index.repeat(2).unwrap();
        assert_eq!(stacked.as_host(), &[0, 1, 1, 0, 2, 3, 3, 2]);
        assert_eq!(stacked.num_queries(), 4);
    }
}
