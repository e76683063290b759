//! Small per-cloud utilities: centroid, mean-centring, bounding box, Gaussian heatmap.

use nalgebra::{Point3, Vector3};

use crate::error::{GeomError, check_finite_points, check_points};

/// Mean of the points (summed in `f64`).
///
/// Errors: empty or non-finite `points`.
pub fn centroid(points: &[Point3<f32>]) -> Result<Point3<f32>, GeomError> {
    check_points(points, "points")?;
    let sum = points.iter().fold(Vector3::<f64>::zeros(), |acc, p| {
        acc + Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
    });
    Ok(Point3::from((sum / points.len() as f64).cast::<f32>()))
}

/// The points moved so that their mean is the origin, and the mean that was subtracted
/// (add it back to return to the original frame). DGCNN encoders centre each cloud this way.
///
/// Errors: empty or non-finite `points`.
pub fn mean_centred(points: &[Point3<f32>]) -> Result<(Vec<Point3<f32>>, Point3<f32>), GeomError> {
    let c = centroid(points)?;
    Ok((points.iter().map(|p| Point3::from(p - c)).collect(), c))
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// The corner with the smallest coordinates.
    pub min: Point3<f32>,
    /// The corner with the largest coordinates.
    pub max: Point3<f32>,
}

impl Aabb {
    /// Side lengths along x, y, z.
    pub fn extents(&self) -> Vector3<f32> {
        self.max - self.min
    }

    /// The middle of the box.
    pub fn centre(&self) -> Point3<f32> {
        nalgebra::center(&self.min, &self.max)
    }

    /// True when `p` lies inside or on the box.
    pub fn contains(&self, p: &Point3<f32>) -> bool {
        (0..3).all(|a| self.min[a] <= p[a] && p[a] <= self.max[a])
    }
}

/// The smallest axis-aligned box holding every point.
///
/// Errors: empty or non-finite `points`.
pub fn bounding_box(points: &[Point3<f32>]) -> Result<Aabb, GeomError> {
    check_points(points, "points")?;
    let first = points[0];
    Ok(points.iter().fold(Aabb { min: first, max: first }, |b, p| Aabb {
        min: b.min.inf(p),
        max: b.max.sup(p),
    }))
}

/// Gaussian heatmap over points: `exp(−‖p − centre‖² / (2σ²))` per point, 1 at the centre.
///
/// PickNet2 takes this around the first pick as an extra input channel (FabricFlowNet uses
/// σ = 5 px on its 200 px image, about 1.3 cm on the table seen from 0.65 m with a 45° field of
/// view).
/// An empty cloud gives an empty heatmap.
///
/// Errors: non-finite `points` or `centre`, `sigma` not finite and positive.
pub fn gaussian_heatmap(
    points: &[Point3<f32>],
    centre: &Point3<f32>,
    sigma: f32,
) -> Result<Vec<f32>, GeomError> {
    check_finite_points(points, "points")?;
    check_finite_points(std::slice::from_ref(centre), "centre")?;
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "sigma",
            value: f64::from(sigma),
            requirement: "must be finite and positive (metres)",
        });
    }
    let scale = -1.0 / (2.0 * sigma * sigma);
    Ok(points.iter().map(|p| ((p - centre).norm_squared() * scale).exp()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroid_box_and_centring() {
        let pts = vec![
            Point3::new(1.0, 2.0, 0.0),
            Point3::new(3.0, -2.0, 0.5),
            Point3::new(2.0, 0.0, 1.0),
        ];
        assert_eq!(centroid(&pts).unwrap(), Point3::new(2.0, 0.0, 0.5));
        let (centred, c) = mean_centred(&pts).unwrap();
        assert_eq!(c, Point3::new(2.0, 0.0, 0.5));
        assert!(centroid(&centred).unwrap().coords.norm() < 1e-7);
        let b = bounding_box(&pts).unwrap();
        assert_eq!(b.min, Point3::new(1.0, -2.0, 0.0));
        assert_eq!(b.max, Point3::new(3.0, 2.0, 1.0));
        assert_eq!(b.extents(), Vector3::new(2.0, 4.0, 1.0));
        assert_eq!(b.centre(), Point3::new(2.0, 0.0, 0.5));
        assert!(pts.iter().all(|p| b.contains(p)));
        assert!(!b.contains(&Point3::new(0.0, 0.0, 0.0)));
        assert!(matches!(centroid(&[]), Err(GeomError::Empty { .. })));
        assert!(matches!(
            bounding_box(&[Point3::new(f32::NAN, 0.0, 0.0)]),
            Err(GeomError::NonFinite { .. })
        ));
    }

    #[test]
    fn centroid_of_a_far_cloud_keeps_its_precision() {
        // 1 km away, millimetre offsets: an f32 running sum would lose them.
        let pts: Vec<_> =
            (0..1000).map(|i| Point3::new(1000.0 + 0.001 * (i % 2) as f32, 0.0, 0.0)).collect();
        let c = centroid(&pts).unwrap();
        assert!((c.x - 1000.0005).abs() < 1e-4, "{}", c.x);
    }

    #[test]
    fn heatmap_values() {
        let pts = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.01, 0.0, 0.0),
            Point3::new(0.0, 0.02, 0.0),
        ];
        let h = gaussian_heatmap(&pts, &Point3::origin(), 0.01).unwrap();
        assert_eq!(h[0], 1.0);
        assert!((h[1] - (-0.5f32).exp()).abs() < 1e-6);
        assert!((h[2] - (-2.0f32).exp()).abs() < 1e-6);
        assert!(gaussian_heatmap(&[], &Point3::origin(), 0.01).unwrap().is_empty());
        for s in [0.0, -1.0, f32::NAN] {
            assert!(gaussian_heatmap(&pts, &Point3::origin(), s).is_err());
        }
        let nan_centre = Point3::new(f32::NAN, 0.0, 0.0);
        assert!(gaussian_heatmap(&pts, &nan_centre, 0.01).is_err());
    }
}
