//! The towel's grid graph for the tests and benchmarks, without the simulator.

/// The mesh edges of a `rows × cols` towel grid, in the order and orientation of
/// `clothcorr_sim::ClothMesh::grid`'s: per particle (i, j) (index `i * cols + j`), its edge to
/// (i, j+1), to (i+1, j) and the cell diagonal to (i+1, j+1).
pub fn grid_edges(rows: usize, cols: usize) -> Vec<[u32; 2]> {
    let id = |i: usize, j: usize| (i * cols + j) as u32;
    let mut edges = Vec::with_capacity(3 * rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            if j + 1 < cols {
                edges.push([id(i, j), id(i, j + 1)]);
            }
            if i + 1 < rows {
                edges.push([id(i, j), id(i + 1, j)]);
            }
            if i + 1 < rows && j + 1 < cols {
                edges.push([id(i, j), id(i + 1, j + 1)]);
            }
        }
    }
    edges
}
