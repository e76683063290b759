//! Covered area, normalized coverage and normalized improvement, computed the way SoftGym's
//! `ClothFlattenEnv._get_current_covered_area` does.
//!
//! SoftGym's recipe, reproduced step for step (in f64, as numpy computes it):
//! 1. the grid spans the particles' xy bounding box exactly, **unpadded**: `span = (max − min) / 100`
//!    per axis, 100 × 100 cells;
//! 2. particle offset `o = p − min`; its cell range per axis is
//!    `low = max(round((o − r) / span), 0)`, `high = min(round((o + r) / span), 100)`, with numpy's
//!    round-half-to-even; the cells `low .. high − 1` are marked, and when `low == high` the one
//!    cell `low` (that is what SoftGym's `vectorized_range` yields);
//! 3. the flat index `x · 100 + y` is clipped to `0 ..= 9999`;
//! 4. area = marked cells × `span_x · span_y`.
//!
//! Because the box is not padded, a flat towel's area is its particle-centre extent
//! (`(cols − 1) · spacing × (rows − 1) · spacing`), not `cols · spacing × rows · spacing`: for the
//! 48 × 48 towel at 6.25 mm, 0.29375² = 0.0863 m², 4.1 % under 0.30². SoftGym's own
//! `flatten_area` reference spreads its 48 particles over `48 · r` instead (`np.linspace(0, 48 r,
//! 48)`), which gives 0.30²; [`softgym_flatten_area`] reproduces that number.

use nalgebra::Point3;

use crate::VisionError;

/// Cells per side of SoftGym's coverage grid.
pub const COVERAGE_GRID: usize = 100;

/// The covered area (m²) of particles of radius `particle_radius` (metres), as SoftGym computes it.
pub fn covered_area(positions: &[Point3<f32>], particle_radius: f32) -> Result<f32, VisionError> {
    if positions.is_empty() {
        return Err(VisionError::EmptyCloud);
    }
    if !(particle_radius.is_finite() && particle_radius >= 0.0) {
        return Err(VisionError::InvalidRadius(particle_radius));
    }
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for (k, p) in positions.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(VisionError::NotFinite { what: format!("position of particle {k}") });
        }
        for (axis, c) in [p.x as f64, p.y as f64].into_iter().enumerate() {
            min[axis] = min[axis].min(c);
            max[axis] = max[axis].max(c);
        }
    }
    let n = COVERAGE_GRID as f64;
    let span = [(max[0] - min[0]) / n, (max[1] - min[1]) / n];
    if span[0] <= 0.0 || span[1] <= 0.0 {
        // SoftGym divides by zero here and returns NaN.
        return Err(VisionError::DegenerateFootprint {
            width: (max[0] - min[0]) as f32,
            depth: (max[1] - min[1]) as f32,
        });
    }
    let r = particle_radius as f64;
    let range = |o: f64, span: f64| -> (i64, i64) {
        let low = (((o - r) / span).round_ties_even() as i64).max(0);
        let high = (((o + r) / span).round_ties_even() as i64).min(COVERAGE_GRID as i64);
        // `vectorized_range` yields `low` alone when the range is empty.
        (low, high.max(low + 1))
    };
    let cells = COVERAGE_GRID * COVERAGE_GRID;
    let mut grid = vec![false; cells];
    for p in positions {
        let (x0, x1) = range(p.x as f64 - min[0], span[0]);
        let (y0, y1) = range(p.y as f64 - min[1], span[1]);
        for x in x0..x1 {
            for y in y0..y1 {
                let idx = (x * COVERAGE_GRID as i64 + y).clamp(0, cells as i64 - 1);
                grid[idx as usize] = true;
            }
        }
    }
    let marked = grid.iter().filter(|&&m| m).count();
    Ok((marked as f64 * span[0] * span[1]) as f32)
}

/// The area SoftGym records as `flatten_area` for a `rows × cols` towel of particle radius
/// `particle_radius`: the covered area of `cols` particles spread evenly over `cols · r` in x and
/// `rows` over `rows · r` in y (its `_set_to_flatten`).
pub fn softgym_flatten_area(
    rows: usize,
    cols: usize,
    particle_radius: f32,
) -> Result<f32, VisionError> {
    if rows < 2 || cols < 2 {
        return Err(VisionError::EmptyCloud);
    }
    let r = particle_radius as f64;
    let lin = |n: usize, k: usize| (k as f64 * n as f64 * r / (n - 1) as f64) as f32;
    let positions: Vec<Point3<f32>> = (0..rows)
        .flat_map(|i| (0..cols).map(move |j| Point3::new(lin(cols, j), lin(rows, i), 0.0)))
        .collect();
    covered_area(&positions, particle_radius)
}

/// Normalized coverage `A / A_max`, clamped to ≤ 1 (`A_max`: the flat goal's covered area).
pub fn normalized_coverage(area: f32, max_area: f32) -> f32 {
    (area / max_area).min(1.0)
}

/// Normalized improvement `(A − A₀) / (A_max − A₀)`, clamped to ≤ 1: `A` achieved, `A₀` at the
/// start, `A_max` the flat goal's. When the start already covers the goal (`A₀ ≥ A_max`), there
/// is nothing to improve and the result is 1 if `A ≥ A_max`, else `(A − A₀) / A₀` (the relative
/// loss, negative).
pub fn normalized_improvement(area: f32, start_area: f32, max_area: f32) -> f32 {
    if max_area - start_area > 0.0 {
        ((area - start_area) / (max_area - start_area)).min(1.0)
    } else if area >= max_area {
        1.0
    } else {
        (area - start_area) / start_area
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_sim::{ClothMesh, ClothState};

    /// SoftGym's algorithm, transcribed literally (vectorized_range with its floor formula).
    fn softgym_literal(pos: &[Point3<f32>], r: f64) -> f64 {
        let xs: Vec<f64> = pos.iter().map(|p| p.x as f64).collect();
        let ys: Vec<f64> = pos.iter().map(|p| p.y as f64).collect();
        let minx = xs.iter().cloned().fold(f64::INFINITY, f64::min);
        let miny = ys.iter().cloned().fold(f64::INFINITY, f64::min);
        let maxx = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let maxy = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = [(maxx - minx) / 100.0, (maxy - miny) / 100.0];
        let lo_hi = |o: f64, s: f64| {
            (
                (((o - r) / s).round_ties_even() as i64).max(0),
                (((o + r) / s).round_ties_even() as i64).min(100),
            )
        };
        let xr: Vec<_> = xs.iter().map(|x| lo_hi(x - minx, span[0])).collect();
        let yr: Vec<_> = ys.iter().map(|y| lo_hi(y - miny, span[1])).collect();
        let vrange = |rs: &[(i64, i64)]| -> Vec<Vec<i64>> {
            let n = rs.iter().map(|(a, b)| b - a).max().unwrap() + 1;
            rs.iter()
                .map(|(a, b)| {
                    (0..n)
                        .map(|k| ((k * (b - a)) as f64 / n as f64 + *a as f64).floor() as i64)
                        .collect()
                })
                .collect()
        };
        let (lx, ly) = (vrange(&xr), vrange(&yr));
        let mut grid = vec![false; 10000];
        for (ax, ay) in lx.iter().zip(&ly) {
            for x in ax {
                for y in ay {
                    grid[(x * 100 + y).clamp(0, 9999) as usize] = true;
                }
            }
        }
        grid.iter().filter(|&&g| g).count() as f64 * span[0] * span[1]
    }

    #[test]
    fn matches_the_literal_transcription() {
        let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
        let flat = ClothState::flat(&mesh, 0.00625);
        // A wavy, sheared towel and a sparse random cloud exercise partial rows and clipping.
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((rng >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        let sheared: Vec<_> = flat
            .positions
            .iter()
            .map(|p| Point3::new(p.x + 0.4 * p.y, p.y * (1.0 + 3.0 * p.x), 0.0))
            .collect();
        let cloud: Vec<_> =
            (0..300).map(|_| Point3::new(0.4 * next(), 0.2 * next(), 0.0)).collect();
        for (pos, r) in
            [(&flat.positions, 0.00625), (&sheared, 0.00625), (&cloud, 0.004), (&cloud, 0.0)]
        {
            let ours = covered_area(pos, r).unwrap() as f64;
            let literal = softgym_literal(pos, r as f64);
            assert!((ours - literal).abs() <= 1e-6 * literal, "{ours} vs {literal}");
        }
    }

    #[test]
    fn flat_towel_covers_its_extent_and_softgym_reference_is_030_squared() {
        let mesh = ClothMesh::grid(48, 48, 0.00625).unwrap();
        let flat = ClothState::flat(&mesh, 0.00625);
        let a = covered_area(&flat.positions, 0.00625).unwrap();
        let extent = 47.0 * 0.00625f32;
        assert!((a - extent * extent).abs() / (extent * extent) < 1e-4, "{a}");
        let reference = softgym_flatten_area(48, 48, 0.00625).unwrap();
        assert!((reference - 0.09).abs() / 0.09 < 0.02, "{reference}");
    }

    #[test]
    fn normalized_scores() {
        assert_eq!(normalized_improvement(0.09, 0.03, 0.09), 1.0);
        assert_eq!(normalized_improvement(0.10, 0.03, 0.09), 1.0);
        assert!((normalized_improvement(0.06, 0.03, 0.09) - 0.5).abs() < 1e-6);
        assert_eq!(normalized_improvement(0.09, 0.09, 0.09), 1.0);
        assert!(normalized_improvement(0.045, 0.09, 0.09) < 0.0);
        assert_eq!(normalized_coverage(0.2, 0.09), 1.0);
        assert!((normalized_coverage(0.045, 0.09) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(covered_area(&[], 0.01), Err(VisionError::EmptyCloud)));
        let line = [Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        assert!(matches!(covered_area(&line, 0.01), Err(VisionError::DegenerateFootprint { .. })));
        let nan = [Point3::new(f32::NAN, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0)];
        assert!(matches!(covered_area(&nan, 0.01), Err(VisionError::NotFinite { .. })));
        assert!(matches!(covered_area(&line, -1.0), Err(VisionError::InvalidRadius(_))));
    }
}
