//! Self-collision broad phase: a uniform cell grid over the cloth's bounding box, built with a
//! counting sort, and a cached list of candidate pairs (a Verlet list). Pairs that are grid
//! neighbours in the rest pose (the 8 around a particle: the stretch and shear partners) are
//! filtered out, as FleX's SelfCollideFilter does; every other pair is kept at least the
//! collision distance apart.

use nalgebra::Point3;

use crate::ClothMesh;
use crate::simd::{Lanes4, SearchLanes};
#[cfg(target_arch = "x86_64")]
use crate::simd::{Lanes8, Lanes16};
use clothcorr_io::dispatched;

/// Whether particles `a` and `b` of a grid with `cols` columns are rest-pose grid neighbours
/// (the 8-neighbourhood, which includes every mesh edge).
#[inline]
pub(crate) fn are_grid_neighbours(a: u32, b: u32, cols: u32) -> bool {
    let (ra, ca) = (a / cols, a % cols);
    let (rb, cb) = (b / cols, b % cols);
    ra.abs_diff(rb) <= 1 && ca.abs_diff(cb) <= 1
}

/// A reusable cell grid: particles sorted by cell.
///
/// The cells are stored with a margin of empty ones (one column before and after each row,
/// one row before and after each layer, one layer on top), so every forward neighbour of a
/// real cell exists and the pair search needs no bounds tests; the real cells keep their
/// (z, y, x) order.
#[derive(Debug, Default, Clone)]
pub(crate) struct CellGrid {
    origin: [f32; 3],
    inv_cell: f32,
    /// Real cells along x, y, z.
    dims: [usize; 3],
    /// First entry in `sorted` of each stored cell, and one past the last.
    cell_start: Vec<u32>,
    sorted: Vec<u32>,
    /// x, y and z of the particles in `sorted` order (padded by `PAD` lanes), so the pair
    /// search tests its candidates with contiguous loads.
    sorted_x: Vec<f32>,
    sorted_y: Vec<f32>,
    sorted_z: Vec<f32>,
    cell_of: Vec<u32>,
}

/// Where a [`CellGrid`]'s cells lie: what the stored index of a point's cell needs.
#[derive(Clone, Copy)]
struct Geometry {
    origin: [f32; 3],
    inv_cell: f32,
    /// Real cells along x, y, z.
    dims: [usize; 3],
    /// Stored cells along x and y.
    px: usize,
    py: usize,
}

impl Geometry {
    /// The stored index of the cell holding `p`.
    #[inline(always)]
    fn index(&self, p: [f32; 3]) -> usize {
        let mut c = [0usize; 3];
        for a in 0..3 {
            // Through i32 (saturating, NaN to 0, as `as usize` is) because f32 to i32 is one
            // instruction on x86-64; a grid has far fewer than 2^31 cells per axis.
            let v = ((p[a] - self.origin[a]) * self.inv_cell) as i32;
            c[a] = (v.max(0) as usize).min(self.dims[a] - 1);
        }
        (c[2] * self.py + c[1] + 1) * self.px + c[0] + 1
    }
}

/// Lanes of the padding after the sorted coordinates: a four-lane load may start at the last
/// particle.
const PAD: usize = 4;
const _: () = assert!(PAD >= Lanes4::OVERREAD);

impl CellGrid {
    /// Sorts `positions` into cells of at least `cell` metres (larger when the bounding box would
    /// need more than ~4 cells per particle).
    pub(crate) fn build(&mut self, positions: impl Fn(usize) -> [f32; 3], n: usize, cell: f32) {
        build_grid(self, positions, n, cell);
    }

    /// [`build`](Self::build)'s body.
    #[inline(always)]
    fn build_body(&mut self, positions: impl Fn(usize) -> [f32; 3], n: usize, cell: f32) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for i in 0..n {
            let p = positions(i);
            // Comparisons, not f32::min / max: the same bounds (NaN is skipped either way;
            // which zero is kept cannot change a cell) at a fraction of the cost.
            for a in 0..3 {
                if p[a] < lo[a] {
                    lo[a] = p[a];
                }
                if p[a] > hi[a] {
                    hi[a] = p[a];
                }
            }
        }
        let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let mut cell = cell.max(1e-6);
        loop {
            let dims = extent.map(|e| (e / cell) as usize + 1);
            if dims[0] * dims[1] * dims[2] <= 4 * n.max(16) {
                self.dims = dims;
                break;
            }
            cell *= 1.25;
        }
        self.origin = lo;
        self.inv_cell = 1.0 / cell;
        let [px, py, pz] = self.stored_dims();
        let cells = px * py * pz;
        // A counting sort whose cursors end up as the cell starts: cell c's count goes to
        // `cell_start[c + 2]`, the prefix sums leave its start in `cell_start[c + 1]`, and
        // placing its particles moves that to its end, the start of cell c + 1. (One slot more
        // than the cells' starts and the end; no copy of the starts as cursors.)
        self.cell_start.clear();
        self.cell_start.resize(cells + 2, 0);
        // Indexed writes into vectors sized up front, not pushes (no capacity checks), and the
        // sorted coordinates written where each particle lands (one pass fewer). The loops
        // work on local slices and a copy of the cell geometry: through `self` every field
        // was reloaded after each store.
        self.cell_of.clear();
        self.cell_of.resize(n, 0);
        let geometry = self.geometry();
        let cell_start = &mut self.cell_start[..];
        for (i, cell) in self.cell_of.iter_mut().enumerate() {
            let c = geometry.index(positions(i));
            *cell = c as u32;
            cell_start[c + 2] += 1;
        }
        let mut sum = 0;
        for s in &mut cell_start[1..] {
            sum += *s;
            *s = sum;
        }
        self.sorted.clear();
        self.sorted.resize(n, 0);
        for v in [&mut self.sorted_x, &mut self.sorted_y, &mut self.sorted_z] {
            v.clear();
            v.resize(n + PAD, f32::INFINITY);
        }
        let (sorted, xs, ys, zs) = (
            &mut self.sorted[..],
            &mut self.sorted_x[..],
            &mut self.sorted_y[..],
            &mut self.sorted_z[..],
        );
        for (i, &c) in self.cell_of.iter().enumerate() {
            let cursor = &mut cell_start[c as usize + 1];
            let slot = *cursor as usize;
            *cursor += 1;
            let p = positions(i);
            sorted[slot] = i as u32;
            xs[slot] = p[0];
            ys[slot] = p[1];
            zs[slot] = p[2];
        }
    }

    /// Stored cells along x, y, z: the real ones and the empty margin.
    fn stored_dims(&self) -> [usize; 3] {
        [self.dims[0] + 2, self.dims[1] + 2, self.dims[2] + 1]
    }

    fn geometry(&self) -> Geometry {
        let [px, py, _] = self.stored_dims();
        Geometry { origin: self.origin, inv_cell: self.inv_cell, dims: self.dims, px, py }
    }

    /// Calls `visit(id, j, d²)` for each particle `j` closer than `sqrt(r2)` to particle `a`
    /// (`sorted[a]` = `id`) in its five ranges (`a + 1..next_end`, then `rows`), in order,
    /// [`L::N`](SearchLanes::N) candidates at a time: the same calls in the same order
    /// whatever the width.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn visit_ranges<L: SearchLanes>(
        &self,
        lanes: L,
        id: u32,
        a: usize,
        next_end: usize,
        rows: &[(usize, usize); 4],
        r2: f32,
        visit: &mut impl FnMut(u32, u32, f32),
    ) {
        let at = (
            lanes.splat(self.sorted_x[a]),
            lanes.splat(self.sorted_y[a]),
            lanes.splat(self.sorted_z[a]),
        );
        let r2 = lanes.splat(r2);
        // Not a closure: one would stay out of line, compiled without the version's
        // instruction set, and call every intrinsic. Unrolled: as a loop over `rows` its range
        // checks cost 10 % more instructions (AVX2, callgrind).
        self.visit_range(lanes, id, at, r2, (a + 1, next_end), visit);
        self.visit_range(lanes, id, at, r2, rows[0], visit);
        self.visit_range(lanes, id, at, r2, rows[1], visit);
        self.visit_range(lanes, id, at, r2, rows[2], visit);
        self.visit_range(lanes, id, at, r2, rows[3], visit);
    }

    /// [`visit_ranges`](Self::visit_ranges) for the particles `sorted[lo..hi]`, `at` being
    /// particle `id`'s coordinates in every lane. The squared distance is `dx² + dy² + dz²` of
    /// `a − b` in that order: the bits of the scalar sum.
    #[inline(always)]
    fn visit_range<L: SearchLanes>(
        &self,
        lanes: L,
        id: u32,
        (ax, ay, az): (L::V, L::V, L::V),
        r2: L::V,
        (lo, hi): (usize, usize),
        visit: &mut impl FnMut(u32, u32, f32),
    ) {
        if lo >= hi {
            return;
        }
        // One bounds check per range; the loads stay inside these slices (the padding covers
        // what whole-vector loads read past `hi`).
        let end = hi + L::OVERREAD;
        let (xs, ys, zs) =
            (&self.sorted_x[lo..end], &self.sorted_y[lo..end], &self.sorted_z[lo..end]);
        let ids = &self.sorted[lo..hi];
        let len = hi - lo;
        let mut b = 0;
        while b < len {
            let rest = len - b;
            // SAFETY: b < len, and each slice holds len + OVERREAD floats, so the
            // min(N, rest + OVERREAD) floats from b are inside it.
            let (cx, cy, cz) = unsafe {
                (
                    lanes.load(xs.as_ptr().add(b), rest),
                    lanes.load(ys.as_ptr().add(b), rest),
                    lanes.load(zs.as_ptr().add(b), rest),
                )
            };
            let (dx, dy, dz) = (ax - cx, ay - cy, az - cz);
            let d2 = dx * dx + dy * dy + dz * dz;
            let mut hits = lanes.lt_bits(d2, r2, rest);
            if hits != 0 {
                let d2s = lanes.floats(d2);
                let d2s = d2s.as_ref();
                while hits != 0 {
                    let l = hits.trailing_zeros() as usize;
                    visit(id, ids[b + l], d2s[l]);
                    hits &= hits - 1;
                }
            }
            b += L::N;
        }
    }

    /// Calls `visit(i, j, d²)` once for every unordered pair of particles closer than
    /// `sqrt(r2)` that lie in the same or adjacent cells (the cell and its 13 "forward"
    /// neighbours), in a deterministic order. Complete when `r2` ≤ (cell size)².
    pub(crate) fn for_each_pair_within(&self, r2: f32, visit: impl FnMut(u32, u32, f32)) {
        pairs_within(self, r2, visit);
    }

    /// [`for_each_pair_within`](Self::for_each_pair_within)'s body, `L::N` candidates at a
    /// time: 4 (SSE), 8 (AVX2) or 16 (AVX-512), each in the version for its set.
    #[inline(always)]
    fn pairs_within_body<L: SearchLanes>(&self, r2: f32, mut visit: impl FnMut(u32, u32, f32)) {
        let Some(lanes) = L::here() else {
            // Only if another thread forced a lower set since `pairs_within` chose this
            // version: it chooses again (an instance inlined here would double the code).
            return pairs_within(self, r2, visit);
        };
        let [px, py, _] = self.stored_dims();
        let (px, py) = (px as isize, py as isize);
        // The 13 neighbours that come later in (z, y, x) order are the +x cell, which follows
        // the own cell in `sorted`, and four rows of three cells (y+1 at z; y−1, y and y+1 at
        // z+1), each contiguous in `sorted`. So each particle tests five ranges: its cell's later
        // particles with the +x cell, and the four rows. The order is particle-major.
        let rows = [(1isize, 0isize), (-1, 1), (0, 1), (1, 1)].map(|(y, z)| (z * py + y) * px);
        let [nx, ny, nz] = self.dims;
        for cz in 0..nz {
            for cy in 0..ny {
                let row = ((cz as isize * py + cy as isize + 1) * px + 1) as usize;
                for c in row..row + nx {
                    let (s0, s1) = (self.cell_start[c] as usize, self.cell_start[c + 1] as usize);
                    if s0 == s1 {
                        continue;
                    }
                    let next_end = self.cell_start[c + 2] as usize;
                    let range = |off: isize| {
                        let m = (c as isize + off) as usize;
                        (self.cell_start[m - 1] as usize, self.cell_start[m + 2] as usize)
                    };
                    // Not `rows.map(range)`: `map` stayed out of line, compiled for the baseline.
                    let ranges = [range(rows[0]), range(rows[1]), range(rows[2]), range(rows[3])];
                    for a in s0..s1 {
                        let id = self.sorted[a];
                        self.visit_ranges(lanes, id, a, next_end, &ranges, r2, &mut visit);
                    }
                }
            }
        }
    }
}

// Out of line, each compiled once per instruction set (the solver's `dispatched!` functions
// call them).
dispatched!(
    /// [`CellGrid::build`].
    fn build_grid(grid: &mut CellGrid, positions: impl Fn(usize) -> [f32; 3], n: usize, cell: f32)
        => CellGrid::build_body
);

dispatched!(
    /// [`CellGrid::for_each_pair_within`], as wide as the instruction set (the wide lanes
    /// exist on x86-64 only, as do the versions that use them).
    fn pairs_within(grid: &CellGrid, r2: f32, visit: impl FnMut(u32, u32, f32))
        => CellGrid::pairs_within_body::<Lanes4 | Lanes8 | Lanes16>
);

/// The smallest distance between two particles that are not rest-pose grid neighbours (the 8
/// around each particle, which include all mesh edges), with the pair; `None` when no such pair
/// lies within `search_radius` metres. A cheap interpenetration check: a towel whose layers
/// passed through each other has pairs far closer than the collision distance (0.005 m).
pub fn min_distance_between_non_neighbours(
    mesh: &ClothMesh,
    positions: &[Point3<f32>],
    search_radius: f32,
) -> Option<(f32, usize, usize)> {
    let n = positions.len().min(mesh.len());
    if n == 0 || !search_radius.is_finite() || search_radius <= 0.0 {
        return None;
    }
    let mut grid = CellGrid::default();
    grid.build(|i| [positions[i].x, positions[i].y, positions[i].z], n, search_radius);
    let cols = mesh.cols as u32;
    let mut best: Option<(f32, usize, usize)> = None;
    let r2 = search_radius * search_radius;
    grid.for_each_pair_within(r2, |i, j, d2| {
        if are_grid_neighbours(i, j, cols) {
            return;
        }
        if best.is_none_or(|b| d2 < b.0 * b.0) {
            let (a, b) = if i < j { (i, j) } else { (j, i) };
            best = Some((d2.sqrt(), a as usize, b as usize));
        }
    });
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClothState;

    #[test]
    fn grid_pairs_match_brute_force() {
        let mesh = ClothMesh::grid(6, 7, 0.01).unwrap();
        let mut state = ClothState::flat(&mesh, 0.0);
        // Fold the second half onto the first, 4 mm up.
        for i in 0..mesh.rows {
            for j in 4..mesh.cols {
                let k = mesh.index(i, j);
                let m = mesh.index(i, 6 - j);
                state.positions[k] = state.positions[m] + nalgebra::Vector3::new(0.001, 0.0, 0.004);
            }
        }
        let got = min_distance_between_non_neighbours(&mesh, &state.positions, 0.02).unwrap();
        let mut want = f32::INFINITY;
        for a in 0..mesh.len() {
            for b in a + 1..mesh.len() {
                if !are_grid_neighbours(a as u32, b as u32, mesh.cols as u32) {
                    want = want.min((state.positions[a] - state.positions[b]).norm());
                }
            }
        }
        assert!((got.0 - want).abs() < 1e-7, "{got:?} vs {want}");
        assert!((got.0 - (0.001f32.powi(2) + 0.004f32.powi(2)).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn flat_towel_has_no_close_pairs() {
        let mesh = ClothMesh::grid(10, 10, 0.00625).unwrap();
        let state = ClothState::flat(&mesh, 0.0);
        // (i, j) and (i, j+2) are 12.5 mm apart; nothing closer is a non-neighbour.
        let (d, _, _) =
            min_distance_between_non_neighbours(&mesh, &state.positions, 0.013).unwrap();
        assert!((d - 0.0125).abs() < 1e-6, "{d}");
        assert!(min_distance_between_non_neighbours(&mesh, &state.positions, 0.01).is_none());
    }
}
