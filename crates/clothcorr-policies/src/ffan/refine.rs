//! Sharpening an estimated flow against the goal cloud (`ffan:refine=parts`, beyond the thesis).
//!
//! 3DFlowNet's flow is smooth and blurred: particles that stay get centimetres of flow and a
//! folded corner's flow misses its landing place by about 4 cm (docs/findings.md, `flow_diag`). The goal
//! cloud itself says more than the net reads from it. A particle with a goal particle where it
//! lies has (almost surely) stayed; the rest of the towel moved, and a cloth's parts land folded
//! over, i.e. moved rigidly, which is what the pick-and-place primitive does to a flap. So the
//! particles that moved are split into the mesh's connected parts, each part's rigid motion is
//! started from the net's flow and fitted by ICP to the goal points no staying particle
//! explains, and a part whose fit lies on that cloud takes the flow of its fitted motion. A part
//! that does not fit (a crumpled or stretched one) keeps the net's flow.
//!
//! It uses what 3DFlowNet uses, the two clouds and the mesh graph (privileged: a camera does not
//! give the mesh), and no ground truth.

use clothcorr_geom::{IcpConfig, fit_rigid, icp_rigid_parts, knn};
use clothcorr_sim::ClothMesh;
use clothcorr_tasks::TaskError;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use super::{check_clouds, check_clouds_of};

/// Settings of [`refine_flow`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// A particle with a goal particle within this of it is taken to have stayed, m.
    pub stay_distance: f32,
    /// A goal point within this of a staying particle is that particle's, m; the others are
    /// where the moved parts went. Below the layer thickness (5 mm), so a flap landed on top of
    /// staying cloth is not taken for it.
    pub explained_distance: f32,
    /// Moved parts with fewer particles keep the estimated flow.
    pub min_part: usize,
    /// The rigid ICP.
    pub icp: IcpConfig,
}

impl Default for RefineParams {
    /// Staying within 6 mm, goal points within 3.5 mm of a staying particle explained by it
    /// (below the 5 mm layer thickness), parts of 4+ particles, the default ICP: the best of
    /// the settings tried with `flow_diag` (docs/findings.md).
    fn default() -> Self {
        Self {
            stay_distance: 0.006,
            explained_distance: 0.0035,
            min_part: 4,
            icp: IcpConfig::default(),
        }
    }
}

/// What [`refine_flow`] did, for logs and diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Refinement {
    /// The refined flow, one per particle, m.
    pub flow: Vec<Vector3<f32>>,
    /// Particles taken to have stayed.
    pub staying: usize,
    /// The moved parts fitted.
    pub parts: Vec<RefinedPart>,
}

/// One moved part of [`Refinement`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefinedPart {
    /// Its particles, in increasing order.
    pub particles: Vec<usize>,
    /// Mean distance from the estimated flow's end points to the goal points left to explain, m.
    pub residual_before: f32,
    /// The same for its fitted rigid motion, m.
    pub residual: f32,
    /// Whether the fitted motion replaced the estimated flow.
    pub taken: bool,
}

/// The flow `flow` (from `obs` to `goal`) sharpened against the goal cloud (module docs).
///
/// Errors: empty, non-finite or mismatched clouds or flow; a mesh of another size.
pub fn refine_flow(
    obs: &[Point3<f32>],
    goal: &[Point3<f32>],
    mesh: &ClothMesh,
    flow: &[Vector3<f32>],
    params: &RefineParams,
) -> Result<Refinement, TaskError> {
    check_clouds_of(obs, goal, mesh)?;
    let n = obs.len();
    if flow.len() != n {
        return Err(TaskError::ParticleCountMismatch {
            what: "estimated flow",
            expected: n,
            got: flow.len(),
        });
    }
    let (staying, nearest_goal) = staying_particles(obs, goal, params.stay_distance)?;
    let mut out: Vec<Vector3<f32>> = flow.to_vec();
    for (i, &g) in nearest_goal.iter().enumerate() {
        if staying[i] {
            out[i] = goal[g] - obs[i];
        }
    }
    let stay_count = staying.iter().filter(|&&s| s).count();
    let parts: Vec<Vec<usize>> =
        moved_parts(mesh, &staying).into_iter().filter(|p| p.len() >= params.min_part).collect();
    // The goal points no staying particle accounts for: where the moved parts went.
    let stayed: Vec<Point3<f32>> = (0..n).filter(|&i| staying[i]).map(|i| obs[i]).collect();
    let left: Vec<Point3<f32>> = if stayed.is_empty() {
        goal.to_vec()
    } else {
        let nearest_stayed = knn(&stayed, goal, 1)?;
        goal.iter()
            .zip(nearest_stayed.rows())
            .filter(|(g, r)| (stayed[r[0]] - *g).norm() >= params.explained_distance)
            .map(|(g, _)| *g)
            .collect()
    };
    let mut report = Vec::new();
    if !parts.is_empty() && !left.is_empty() {
        let points: Vec<Vec<Point3<f32>>> =
            parts.iter().map(|p| p.iter().map(|&i| obs[i]).collect()).collect();
        let initial: Vec<Isometry3<f32>> = parts
            .iter()
            .zip(&points)
            .map(|(p, src)| {
                let dst: Vec<Point3<f32>> = p.iter().map(|&i| obs[i] + flow[i]).collect();
                fit_rigid(src, &dst, None).unwrap_or_else(|_| {
                    let mean = p.iter().map(|&i| flow[i]).sum::<Vector3<f32>>() / p.len() as f32;
                    Isometry3::from_parts(Translation3::from(mean), Default::default())
                })
            })
            .collect();
        let slices: Vec<&[Point3<f32>]> = points.iter().map(Vec::as_slice).collect();
        let fits = icp_rigid_parts(&slices, &initial, &left, &params.icp)?;
        // How far the estimated flow's own end points lie from the cloud, per part: the fit
        // replaces the flow only where it explains the goal better.
        let ends: Vec<Point3<f32>> = parts.iter().flatten().map(|&i| obs[i] + flow[i]).collect();
        let nearest_left = knn(&left, &ends, 1)?;
        let mut end_distance =
            ends.iter().zip(nearest_left.rows()).map(|(e, r)| (left[r[0]] - e).norm());
        for ((p, src), fit) in parts.iter().zip(&points).zip(&fits) {
            let before = end_distance.by_ref().take(p.len()).sum::<f32>() / p.len() as f32;
            let take = fit.residual < before;
            if take {
                for (&i, s) in p.iter().zip(src) {
                    out[i] = fit.transform * s - s;
                }
            }
            report.push(RefinedPart {
                particles: p.clone(),
                residual_before: before,
                residual: fit.residual,
                taken: take,
            });
        }
    }
    Ok(Refinement { flow: out, staying: stay_count, parts: report })
}

/// Which particles of `obs` have a point of `goal` within `distance` (m), i.e. have (almost
/// surely) stayed where they are, and the index of each one's nearest goal point.
pub fn staying_particles(
    obs: &[Point3<f32>],
    goal: &[Point3<f32>],
    distance: f32,
) -> Result<(Vec<bool>, Vec<usize>), TaskError> {
    check_clouds(obs, goal)?;
    let nearest = knn(goal, obs, 1)?.into_flat();
    let staying = obs.iter().zip(&nearest).map(|(o, &g)| (goal[g] - o).norm() < distance).collect();
    Ok((staying, nearest))
}

/// The connected parts of the mesh's particles that did not stay (breadth-first over its edges),
/// each in increasing index order.
fn moved_parts(mesh: &ClothMesh, staying: &[bool]) -> Vec<Vec<usize>> {
    let n = staying.len();
    let mut adjacent = vec![Vec::new(); n];
    for &[a, b] in &mesh.edges {
        let (a, b) = (a as usize, b as usize);
        if a < n && b < n && !staying[a] && !staying[b] {
            adjacent[a].push(b);
            adjacent[b].push(a);
        }
    }
    let mut seen = staying.to_vec();
    let mut parts = Vec::new();
    for start in 0..n {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        let mut part = vec![start];
        let mut head = 0;
        while head < part.len() {
            for &j in &adjacent[part[head]] {
                if !seen[j] {
                    seen[j] = true;
                    part.push(j);
                }
            }
            head += 1;
        }
        part.sort_unstable();
        parts.push(part);
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// A flat 16 × 16 towel and the same towel with the corner i + j < 6 flipped over the line
    /// i + j = 6 onto the cloth, one layer (5 mm) up: a rigid motion of the flap.
    fn towel_and_corner_fold() -> (ClothMesh, Vec<Point3<f32>>, Vec<Point3<f32>>) {
        let mesh = ClothMesh::grid(16, 16, 0.01).unwrap();
        let s = mesh.spacing;
        let obs: Vec<Point3<f32>> = (0..mesh.len())
            .map(|k| Point3::new((k % 16) as f32 * s, (k / 16) as f32 * s, 0.0))
            .collect();
        let goal = (0..mesh.len())
            .map(|k| {
                let (i, j) = ((k / 16) as f32, (k % 16) as f32);
                if i + j < 6.0 { Point3::new((6.0 - i) * s, (6.0 - j) * s, 0.005) } else { obs[k] }
            })
            .collect();
        (mesh, obs, goal)
    }

    #[test]
    fn a_flap_that_missed_its_place_is_fitted_onto_it_and_the_truth_is_kept() {
        let (mesh, obs, goal) = towel_and_corner_fold();
        let truth: Vec<Vector3<f32>> = obs.iter().zip(&goal).map(|(o, g)| g - o).collect();
        // The flap's estimate: its true motion, turned by 4° and shifted by 1.5 cm, as a blurred
        // net would give it; the staying cloth gets 5 mm of spurious flow.
        let miss = Isometry3::from_parts(
            Translation3::new(0.015, -0.006, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.07),
        );
        let estimate: Vec<Vector3<f32>> = obs
            .iter()
            .zip(&goal)
            .map(|(o, g)| if g.z > 0.0 { miss * g - o } else { Vector3::new(0.005, 0.0, 0.0) })
            .collect();
        let error = |f: &[Vector3<f32>]| {
            f.iter().zip(&truth).map(|(a, b)| (a - b).norm()).fold(0.0f32, f32::max)
        };
        let r = refine_flow(&obs, &goal, &mesh, &estimate, &RefineParams::default()).unwrap();
        assert!(error(&estimate) > 0.01, "{}", error(&estimate));
        assert!(error(&r.flow) < 1e-3, "still {} m off", error(&r.flow));
        assert_eq!(r.staying, mesh.len() - 21, "the 21 flap particles moved");
        assert!(r.parts.iter().any(|p| p.particles.len() == 21 && p.taken));
        // The true flow explains the goal exactly: nothing replaces it.
        let kept = refine_flow(&obs, &goal, &mesh, &truth, &RefineParams::default()).unwrap();
        assert!(error(&kept.flow) < 1e-6);
        assert!(kept.parts.iter().all(|p| !p.taken));
        // Bad input is an error, not a panic.
        assert!(refine_flow(&obs, &goal, &mesh, &truth[1..], &RefineParams::default()).is_err());
        assert!(
            refine_flow(&obs[1..], &goal[1..], &mesh, &truth[1..], &RefineParams::default())
                .is_err()
        );
    }
}
