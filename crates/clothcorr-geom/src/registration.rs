//! Rigid iterative closest points for several parts at once: each part of a source cloud moves by
//! its own rigid transform onto one shared, unordered target cloud. FFAN uses it to sharpen an
//! estimated flow against the goal cloud it was estimated for (a folded flap lands rigidly).
//!
//! Written by hand: no maintained Rust crate does multi-part ICP; this needs only kiddo and
//! [`fit_rigid`].

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZero;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::error::{GeomError, check_len, check_points};
use crate::rigid::fit_rigid;

/// One part's matches of a round: source points, their target points, weights.
type Matches = (Vec<Point3<f32>>, Vec<Point3<f32>>, Vec<f32>);

/// Settings of [`icp_rigid_parts`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpConfig {
    /// Most rounds of (match, refit); it stops earlier once no transform moves a point by more
    /// than 1e-5 m.
    pub iterations: usize,
    /// Matches farther than this are ignored, m.
    pub max_match_distance: f32,
    /// Weight of the target → source matches (every target point pulls the part point nearest to
    /// it) beside the source → target ones (every part point pulls to its nearest target point),
    /// ≥ 0. The first alone lets a part slide to any patch of the target it fits; the second
    /// makes the parts cover the target.
    pub coverage_weight: f32,
    /// Width σ of the soft matches, m: a point is matched to the Gaussian-weighted mean of its
    /// [`IcpConfig::neighbours`] nearest points instead of the nearest one. On a regularly
    /// sampled sheet the nearest point pins a part to whichever grid node it starts near (the
    /// interior resists any slide by a fraction of the spacing); soft matches inside a sheet pull
    /// nowhere along it, so the edges, which are matched one-sidedly, slide the part into place.
    /// About the sample spacing; it is annealed to a tenth of this over the rounds.
    pub softness: f32,
    /// Points each soft match averages, ≥ 1 (1: classic ICP).
    pub neighbours: usize,
}

impl Default for IcpConfig {
    /// 100 rounds, 3 cm match radius, both directions weighted equally, 5 mm soft matches over
    /// 8 neighbours.
    fn default() -> Self {
        Self {
            iterations: 100,
            max_match_distance: 0.03,
            coverage_weight: 1.0,
            softness: 0.005,
            neighbours: 8,
        }
    }
}

/// What [`icp_rigid_parts`] found for one part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartFit {
    /// `target_from_part`.
    pub transform: Isometry3<f32>,
    /// Mean distance from the part's moved points to their nearest target points, m.
    pub residual: f32,
}

/// Fits one rigid transform per part so that the moved parts lie on `target` and cover it,
/// starting from `initial` (one per part).
///
/// Each round matches every moved part point to its nearest target point and (weighted by
/// [`IcpConfig::coverage_weight`]) every target point to its nearest moved part point, of
/// whichever part; each part's transform is then refitted by weighted Kabsch to its matches. A
/// part with fewer than 3 matches, or whose matches are degenerate, keeps its transform. The
/// target points a part should cover are shared out by nearness, so two flaps of one towel do not
/// pull onto each other's landing places.
///
/// Errors: no parts, an empty part or target, non-finite points, `initial` of a different
/// length than `parts`, or settings out of range.
pub fn icp_rigid_parts(
    parts: &[&[Point3<f32>]],
    initial: &[Isometry3<f32>],
    target: &[Point3<f32>],
    config: &IcpConfig,
) -> Result<Vec<PartFit>, GeomError> {
    if parts.is_empty() {
        return Err(GeomError::Empty { what: "parts" });
    }
    for part in parts {
        check_points(part, "parts[_]")?;
    }
    check_points(target, "target")?;
    check_len("initial", initial.len(), "parts", parts.len())?;
    check_config(config)?;
    let coords = |pts: &[Point3<f32>]| pts.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
    let target_tree = ImmutableKdTree::<f32, 3>::new_from_slice(&coords(target));
    let radius2 = config.max_match_distance * config.max_match_distance;
    // Every part's points in one list, with their part, for the target → source matches.
    let owner: Vec<(usize, usize)> =
        parts.iter().enumerate().flat_map(|(k, p)| (0..p.len()).map(move |i| (k, i))).collect();
    let mut transforms = initial.to_vec();
    let mut moved: Vec<Point3<f32>> = Vec::with_capacity(owner.len());
    let k_target = config.neighbours.min(target.len());
    for round in 0..config.iterations {
        // Annealed to a tenth: soft matches slide the parts, near-hard ones snap them onto the
        // samples (soft ones are biased inwards at a sheet's edges, its matches being one-sided).
        let sigma =
            config.softness * 0.1f32.powf(round as f32 / (config.iterations.max(2) - 1) as f32);
        moved.clear();
        moved.extend(owner.iter().map(|&(k, i)| transforms[k] * parts[k][i]));
        let mut pairs: Vec<Matches> = vec![Default::default(); parts.len()];
        for (&(k, i), m) in owner.iter().zip(&moved) {
            let mut mean = Vector3::zeros();
            let mut total = 0.0f32;
            for (j, w) in soft(&target_tree, m, k_target, radius2, sigma) {
                mean += target[j].coords * w;
                total += w;
            }
            if total > 0.0 {
                pairs[k].0.push(parts[k][i]);
                pairs[k].1.push(Point3::from(mean / total));
                pairs[k].2.push(1.0);
            }
        }
        if config.coverage_weight > 0.0 {
            let moved_tree = ImmutableKdTree::<f32, 3>::new_from_slice(&coords(&moved));
            let k_moved = config.neighbours.min(moved.len());
            for t in target {
                let matches = soft(&moved_tree, t, k_moved, radius2, sigma);
                let total: f32 = matches.iter().map(|m| m.1).sum();
                for (j, w) in matches {
                    let (k, i) = owner[j];
                    pairs[k].0.push(parts[k][i]);
                    pairs[k].1.push(*t);
                    pairs[k].2.push(config.coverage_weight * w / total);
                }
            }
        }
        let mut largest_step = 0.0f32;
        for (k, (src, dst, w)) in pairs.iter().enumerate() {
            if src.len() < 3 {
                continue;
            }
            if let Ok(t) = fit_rigid(src, dst, Some(w)) {
                let step = parts[k]
                    .iter()
                    .map(|p| (t * p - transforms[k] * p).norm())
                    .fold(0.0f32, f32::max);
                largest_step = largest_step.max(step);
                transforms[k] = t;
            }
        }
        if largest_step < 1e-5 {
            break;
        }
    }
    Ok(parts
        .iter()
        .zip(&transforms)
        .map(|(part, &transform)| {
            let residual = part
                .iter()
                .map(|p| {
                    let m = transform * p;
                    target_tree.nearest_one::<SquaredEuclidean>(&[m.x, m.y, m.z]).distance.sqrt()
                })
                .sum::<f32>()
                / part.len() as f32;
            PartFit { transform, residual }
        })
        .collect())
}

/// The `k` points of `tree` nearest `q` within `radius2` (squared, m²), with weights
/// `exp(−d² / 2σ²)` relative to the nearest (so a far match still counts).
fn soft(
    tree: &ImmutableKdTree<f32, 3>,
    q: &Point3<f32>,
    k: usize,
    radius2: f32,
    sigma: f32,
) -> Vec<(usize, f32)> {
    let Some(k) = NonZero::new(k) else { return Vec::new() };
    let found = tree.nearest_n::<SquaredEuclidean>(&[q.x, q.y, q.z], k);
    let Some(d0) = found.first().map(|n| n.distance) else { return Vec::new() };
    found
        .into_iter()
        .filter(|n| n.distance <= radius2)
        .map(|n| (n.item as usize, (-(n.distance - d0) / (2.0 * sigma * sigma)).exp()))
        .collect()
}

fn check_config(c: &IcpConfig) -> Result<(), GeomError> {
    let bad = |name, value: f32, requirement| {
        Err(GeomError::InvalidParameter { name, value: f64::from(value), requirement })
    };
    if !(c.coverage_weight >= 0.0 && c.coverage_weight.is_finite()) {
        return bad("coverage_weight", c.coverage_weight, "must be finite and ≥ 0");
    }
    if !(c.softness > 0.0 && c.softness.is_finite()) {
        return bad("softness", c.softness, "must be finite and > 0 (metres)");
    }
    if c.neighbours == 0 {
        return bad("neighbours", 0.0, "must be at least 1");
    }
    if !(c.max_match_distance > 0.0 && c.max_match_distance.is_finite()) {
        return bad("max_match_distance", c.max_match_distance, "must be finite and > 0 (metres)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w × h` patch of spacing 5 mm with its corner at `origin`.
    fn patch(w: usize, h: usize, origin: Vector3<f32>) -> Vec<Point3<f32>> {
        (0..w * h)
            .map(|k| Point3::new((k % w) as f32 * 0.005, (k / w) as f32 * 0.005, 0.0) + origin)
            .collect()
    }

    #[test]
    fn two_flaps_land_where_they_went() {
        // Two flaps folded over (a flip about a line: a rigid turn by 180°) and moved.
        let a = patch(8, 5, Vector3::zeros());
        let b = patch(6, 6, Vector3::new(0.2, 0.0, 0.0));
        let ta =
            Isometry3::new(Vector3::new(0.05, 0.06, 0.005), Vector3::x() * std::f32::consts::PI);
        let tb = Isometry3::new(Vector3::new(0.0, 0.07, 0.005), Vector3::z() * 0.4);
        let target: Vec<Point3<f32>> =
            a.iter().map(|p| ta * p).chain(b.iter().map(|p| tb * p)).collect();
        // Start 1 cm and a few degrees off, as an estimated flow would put them.
        let off = Isometry3::new(Vector3::new(0.008, -0.006, 0.0), Vector3::z() * 0.06);
        let init = [ta * off, off * tb];
        let parts: [&[Point3<f32>]; 2] = [&a, &b];
        let fits = icp_rigid_parts(&parts, &init, &target, &IcpConfig::default()).unwrap();
        eprintln!("{fits:?}");
        for (fit, (truth, part)) in fits.iter().zip([(ta, &a), (tb, &b)]) {
            let err =
                part.iter().map(|p| (fit.transform * p - truth * p).norm()).fold(0.0, f32::max);
            assert!(err < 1e-3, "a part is {err} m off");
            assert!(fit.residual < 1e-4, "residual {}", fit.residual);
        }
        // Same input, same bits; one part alone works too.
        assert_eq!(fits, icp_rigid_parts(&parts, &init, &target, &IcpConfig::default()).unwrap());
        assert!(icp_rigid_parts(&parts[..1], &init[..1], &target, &IcpConfig::default()).is_ok());
    }

    #[test]
    fn bad_input_is_an_error() {
        let a = patch(3, 3, Vector3::zeros());
        let c = IcpConfig::default();
        let id = [Isometry3::identity()];
        assert!(icp_rigid_parts(&[], &[], &a, &c).is_err());
        assert!(icp_rigid_parts(&[&a], &[], &a, &c).is_err());
        assert!(icp_rigid_parts(&[&a], &id, &[], &c).is_err());
        assert!(icp_rigid_parts(&[&a[..0]], &id, &a, &c).is_err());
        let mut nan = a.clone();
        nan[1].z = f32::NAN;
        assert!(icp_rigid_parts(&[&a], &id, &nan, &c).is_err());
        let bad = IcpConfig { max_match_distance: -1.0, ..c };
        assert!(icp_rigid_parts(&[&a], &id, &a, &bad).is_err());
    }
}
