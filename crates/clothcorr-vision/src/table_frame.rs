//! From a real camera's cloud to what a policy reads: the cloth's points in the table frame
//! (table at z = 0, z up, metres). The table is found by RANSAC, the cloth kept above it, inside
//! an optional crop box, and apart from clutter (the largest cluster); the report says what was
//! done, so that a user can check it.

use clothcorr_geom::{Aabb, PlaneRansacConfig, euclidean_clusters, ransac_plane};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::VisionError;

/// Where the table is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TableMode {
    /// Find it: the largest plane of the cloud (RANSAC), its normal turned towards the side
    /// most other points lie on.
    Detect,
    /// The cloud is already in the table frame (clothcorr's own files, or a depth image with
    /// `world_from_camera`).
    Given,
}

/// How [`to_table_frame`] prepares a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableFrameOptions {
    /// Where the table is.
    pub table: TableMode,
    /// The table plane's RANSAC ([`TableMode::Detect`]).
    pub ransac: PlaneRansacConfig,
    /// Points at most this high above the table are the table, m ([`TableMode::Detect`]: the
    /// cloth's underside touches it, so this must stay below the cloth's thickness).
    pub min_height_m: f32,
    /// Keep only points inside this box, table frame.
    pub crop: Option<Aabb>,
    /// Keep only the largest cluster of points connected within this radius (the cloth among
    /// the clutter), m; `None`: keep every cluster.
    pub cluster_radius_m: Option<f32>,
}

impl TableFrameOptions {
    /// The settings for `table`: for [`TableMode::Detect`] a 1 mm plane threshold, points over
    /// 1.5 mm kept (the simulated towel lies 2.5 mm above its table) and the largest 2 cm
    /// cluster; for [`TableMode::Given`] every point kept.
    pub fn for_mode(table: TableMode) -> Self {
        match table {
            TableMode::Detect => Self {
                table,
                ransac: PlaneRansacConfig { inlier_threshold: 0.001, ..Default::default() },
                min_height_m: 0.0015,
                crop: None,
                cluster_radius_m: Some(0.02),
            },
            TableMode::Given => Self {
                table,
                ransac: PlaneRansacConfig::default(),
                min_height_m: f32::NEG_INFINITY,
                crop: None,
                cluster_radius_m: None,
            },
        }
    }
}

/// The table a detection found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TableFit {
    /// Its unit normal in the input frame (pointing up, towards the cloth).
    pub normal: [f32; 3],
    /// `normal · p` on the table, input frame, m.
    pub offset_m: f32,
    /// Points within the RANSAC threshold of it.
    pub inliers: usize,
    /// Their RMS distance from it, mm.
    pub rms_mm: f32,
}

/// What [`to_table_frame`] did (the `plan --json` contract's `obs`/`goal` entries).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableFrameReport {
    /// How the table was found.
    pub table: TableMode,
    /// The plane found ([`TableMode::Detect`]).
    pub table_fit: Option<TableFit>,
    /// `table_from_input`, row-major 4 × 4: a point `p` of the file is `T · p` in the table
    /// frame.
    pub table_from_input: [[f32; 4]; 4],
    /// Points read.
    pub points_in: usize,
    /// Dropped as the table or below it.
    pub removed_table: usize,
    /// Dropped outside the crop box.
    pub removed_outside_crop: usize,
    /// Dropped as clutter (not in the largest cluster).
    pub removed_clutter: usize,
    /// Clusters found among the points above the table (0: clustering off).
    pub clusters: usize,
    /// Points kept: the cloth.
    pub points_kept: usize,
}

/// A cloud in the table frame and how it got there.
#[derive(Debug, Clone, PartialEq)]
pub struct TableFrameCloud {
    /// The cloth's points, table frame, metres.
    pub points: Vec<Point3<f32>>,
    /// The transform from the file's frame to the table frame.
    pub table_from_input: Isometry3<f32>,
    /// What was done.
    pub report: TableFrameReport,
}

/// Puts `points` (in the file's frame) into the table frame and keeps the cloth (see
/// [`TableFrameOptions`]). The frame's axes are the input's turned by the least rotation that
/// makes the table's normal +z, so a cloud already in a z-up frame keeps its x and y.
///
/// Errors: no points, non-finite points, no table plane, or nothing left of the cloth.
pub fn to_table_frame(
    points: &[Point3<f32>],
    options: &TableFrameOptions,
) -> Result<TableFrameCloud, VisionError> {
    if points.is_empty() {
        return Err(VisionError::EmptyCloud);
    }
    if let Some(k) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(VisionError::NotFinite { what: format!("point {k} of the cloud") });
    }
    let (table_from_input, table_fit) = match options.table {
        TableMode::Given => (Isometry3::identity(), None),
        TableMode::Detect => {
            let fit = ransac_plane(points, &options.ransac)?;
            let mut plane = fit.plane;
            let eps = options.ransac.inlier_threshold;
            let (above, below) = points.iter().fold((0usize, 0usize), |(a, b), p| {
                let d = plane.signed_distance(p);
                (a + usize::from(d > eps), b + usize::from(d < -eps))
            });
            if below > above {
                plane = plane.flipped();
            }
            if above.max(below) == 0 {
                return Err(VisionError::NoCloth(
                    "every point lies on one plane: the table, or a flat cloth with no table \
                     around it; if the cloud is already in the table frame, pass --table given"
                        .into(),
                ));
            }
            let rotation = UnitQuaternion::rotation_between(&plane.normal, &Vector3::z())
                .unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)
                });
            let t = Isometry3::from_parts(Translation3::new(0.0, 0.0, -plane.offset), rotation);
            let n = plane.normal;
            (
                t,
                Some(TableFit {
                    normal: [n.x, n.y, n.z],
                    offset_m: plane.offset,
                    inliers: fit.inlier_count,
                    rms_mm: fit.rms * 1e3,
                }),
            )
        }
    };
    let moved: Vec<Point3<f32>> = points.iter().map(|p| table_from_input * p).collect();
    let above: Vec<Point3<f32>> =
        moved.iter().copied().filter(|p| p.z > options.min_height_m).collect();
    let removed_table = moved.len() - above.len();
    let cropped: Vec<Point3<f32>> = match &options.crop {
        Some(b) => above.iter().copied().filter(|p| b.contains(p)).collect(),
        None => above.clone(),
    };
    let removed_outside_crop = above.len() - cropped.len();
    if cropped.is_empty() {
        return Err(VisionError::NoCloth(format!(
            "no point is left above the table{} ({removed_table} on or below it, \
             {removed_outside_crop} outside the crop box); check --crop and --min-height",
            if options.crop.is_some() { " inside the crop box" } else { "" }
        )));
    }
    let (kept, clusters) = match options.cluster_radius_m {
        Some(r) => {
            let labels = euclidean_clusters(&cropped, r)?;
            let clusters = labels.iter().max().map_or(0, |m| m + 1);
            let kept: Vec<Point3<f32>> =
                cropped.iter().zip(&labels).filter(|(_, l)| **l == 0).map(|(p, _)| *p).collect();
            (kept, clusters)
        }
        None => (cropped.clone(), 0),
    };
    let m = table_from_input.to_homogeneous();
    let report = TableFrameReport {
        table: options.table,
        table_fit,
        table_from_input: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
        points_in: points.len(),
        removed_table,
        removed_outside_crop,
        removed_clutter: cropped.len() - kept.len(),
        clusters,
        points_kept: kept.len(),
    };
    Ok(TableFrameCloud { points: kept, table_from_input, report })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1 m table at z = 0 (5 mm grid), a 20 cm cloth 6 mm above it, a box of clutter.
    fn scene() -> (Vec<Point3<f32>>, usize) {
        let mut points: Vec<Point3<f32>> = (0..200 * 200)
            .map(|k| {
                Point3::new((k % 200) as f32 * 0.005 - 0.5, (k / 200) as f32 * 0.005 - 0.5, 0.0)
            })
            .collect();
        let cloth: Vec<Point3<f32>> = (0..40 * 40)
            .map(|k| {
                Point3::new((k % 40) as f32 * 0.005 - 0.1, (k / 40) as f32 * 0.005 - 0.1, 0.006)
            })
            .collect();
        points.extend(&cloth);
        points.extend((0..100).map(|k| {
            Point3::new(0.35 + (k % 10) as f32 * 0.005, 0.3, 0.05 + (k / 10) as f32 * 0.005)
        }));
        (points, cloth.len())
    }

    #[test]
    fn a_tilted_table_is_levelled_and_the_clutter_dropped() {
        let (points, cloth) = scene();
        let input_from_table =
            Isometry3::new(Vector3::new(0.1, -0.2, 0.7), Vector3::new(0.3, -0.2, 0.5));
        let input: Vec<Point3<f32>> = points.iter().map(|p| input_from_table * p).collect();
        let out = to_table_frame(&input, &TableFrameOptions::for_mode(TableMode::Detect)).unwrap();
        assert_eq!(out.points.len(), cloth);
        assert!(out.points.iter().all(|p| (p.z - 0.006).abs() < 1e-4), "cloth at 6 mm");
        assert_eq!((out.report.clusters, out.report.removed_clutter), (2, 100));
        assert_eq!(out.report.removed_table, 200 * 200);
        // The recovered frame differs from the true one by a turn about z and a shift in xy only.
        let diff = out.table_from_input * input_from_table;
        assert!(diff.translation.vector.z.abs() < 1e-4);
        assert!((diff.rotation * Vector3::z() - Vector3::z()).norm() < 1e-4);
    }

    #[test]
    fn a_level_cloud_keeps_its_frame() {
        let (points, _) = scene();
        let out = to_table_frame(&points, &TableFrameOptions::for_mode(TableMode::Detect)).unwrap();
        assert!(
            (out.table_from_input.to_homogeneous() - nalgebra::Matrix4::identity()).abs().max()
                < 1e-4
        );
        let given =
            to_table_frame(&points, &TableFrameOptions::for_mode(TableMode::Given)).unwrap();
        assert_eq!(given.points, points);
    }

    #[test]
    fn the_crop_box_and_empty_results_are_reported() {
        let (points, _) = scene();
        let crop = Aabb { min: Point3::new(-0.05, -0.05, 0.0), max: Point3::new(0.05, 0.05, 0.1) };
        let options = TableFrameOptions {
            crop: Some(crop),
            ..TableFrameOptions::for_mode(TableMode::Detect)
        };
        let out = to_table_frame(&points, &options).unwrap();
        assert!(out.points.iter().all(|p| p.x.abs() <= 0.05 && p.y.abs() <= 0.05));
        assert!(out.report.removed_outside_crop > 0);
        let nowhere = Aabb { min: Point3::new(2.0, 2.0, 0.0), max: Point3::new(3.0, 3.0, 1.0) };
        let options = TableFrameOptions { crop: Some(nowhere), ..options };
        assert!(to_table_frame(&points, &options).unwrap_err().to_string().contains("crop"));
        let table_only: Vec<Point3<f32>> = points[..200 * 200].to_vec();
        let e = to_table_frame(&table_only, &TableFrameOptions::for_mode(TableMode::Detect))
            .unwrap_err();
        assert!(e.to_string().contains("--table given"), "{e}");
        assert!(to_table_frame(&[], &TableFrameOptions::for_mode(TableMode::Detect)).is_err());
    }
}
