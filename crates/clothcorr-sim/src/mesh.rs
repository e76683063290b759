use crate::SimError;

/// The fixed topology of a rectangular towel: a `rows × cols` particle grid, its triangle mesh and
/// its mesh edges. Particle (i, j) has index `i * cols + j`; rows run along +y, columns along +x.
#[derive(Debug, Clone, PartialEq)]
pub struct ClothMesh {
    /// Particle rows (along +y).
    pub rows: usize,
    /// Particle columns (along +x).
    pub cols: usize,
    /// Rest distance between grid neighbours, metres.
    pub spacing: f32,
    /// Two triangles per grid cell, counter-clockwise seen from +z in the flat rest pose.
    pub faces: Vec<[u32; 3]>,
    /// Undirected mesh edges (structural and the cell diagonal used by the triangles), `a < b`.
    pub edges: Vec<[u32; 2]>,
}

impl ClothMesh {
    /// Builds the grid mesh of a `rows × cols` towel with the given particle spacing (metres).
    pub fn grid(rows: usize, cols: usize, spacing: f32) -> Result<Self, SimError> {
        if !(3..=512).contains(&rows) || !(3..=512).contains(&cols) {
            return Err(SimError::InvalidSize { rows, cols });
        }
        let id = |i: usize, j: usize| (i * cols + j) as u32;
        let mut faces = Vec::with_capacity(2 * (rows - 1) * (cols - 1));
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
                    // Split each cell along its (i, j)–(i+1, j+1) diagonal.
                    edges.push([id(i, j), id(i + 1, j + 1)]);
                    faces.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                    faces.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
                }
            }
        }
        Ok(Self { rows, cols, spacing, faces, edges })
    }

    /// Number of particles, `rows * cols`.
    pub fn len(&self) -> usize {
        self.rows * self.cols
    }

    /// Always false: a mesh has at least 3 × 3 particles.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Total area of the triangles with the given particle positions, m².
    pub fn area(&self, positions: &[nalgebra::Point3<f32>]) -> f32 {
        let mut sum = 0.0f64;
        for f in &self.faces {
            let [a, b, c] = f.map(|v| positions.get(v as usize).copied());
            if let (Some(a), Some(b), Some(c)) = (a, b, c) {
                sum += 0.5 * (b - a).cross(&(c - a)).norm() as f64;
            }
        }
        sum as f32
    }

    /// Index of particle (i, j).
    pub fn index(&self, i: usize, j: usize) -> usize {
        i * self.cols + j
    }

    /// Squared rest-pose distance between particles `a` and `b`, m²: on the flat grid it is
    /// also the shortest way along the cloth, which no deformation can shorten.
    pub fn rest_distance_squared(&self, a: usize, b: usize) -> f32 {
        let (di, dj) =
            ((a / self.cols).abs_diff(b / self.cols), (a % self.cols).abs_diff(b % self.cols));
        self.spacing * self.spacing * (di * di + dj * dj) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_counts() {
        let m = ClothMesh::grid(4, 3, 0.01).unwrap();
        assert_eq!(m.len(), 12);
        assert_eq!(m.faces.len(), 2 * 3 * 2);
        // 4*2 horizontal + 3*3 vertical + 3*2 diagonals
        assert_eq!(m.edges.len(), 8 + 9 + 6);
        assert!(m.edges.iter().all(|e| e[0] < e[1]));
    }

    #[test]
    fn rejects_bad_sizes() {
        assert!(ClothMesh::grid(2, 48, 0.01).is_err());
        assert!(ClothMesh::grid(48, 1000, 0.01).is_err());
    }
}
