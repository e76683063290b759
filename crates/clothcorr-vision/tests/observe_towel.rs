//! The numbers issue 3 asks for, on the 48 × 48 towel (spacing = particle radius = 6.25 mm),
//! seen by FabricFlowNet's camera (straight down from 0.65 m, 45°, 200 × 200).

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_vision::{
    CloudSource, ObserveOptions, PinholeCamera, VisibilityRule, VisiblePointCloud, covered_area,
    normalized_coverage, normalized_improvement, observe, render_depth, visible_particles,
};
use nalgebra::{Point3, Vector3};

const R: f32 = 0.00625;

fn towel() -> (ClothMesh, ClothState) {
    let mesh = ClothMesh::grid(48, 48, R).unwrap();
    let state = ClothState::flat(&mesh, R);
    (mesh, state)
}

/// Half fold by hand: rows 24..48 mirrored over the middle line onto rows 23..0, `lift` higher.
fn half_folded(lift: f32) -> (ClothMesh, ClothState) {
    let (mesh, mut state) = towel();
    for i in 24..48 {
        for j in 0..48 {
            let below = state.positions[(47 - i) * 48 + j];
            state.positions[i * 48 + j] = below + Vector3::new(0.0, 0.0, lift);
        }
    }
    (mesh, state)
}

/// A crumpled-looking towel by hand: smooth bumps of a few centimetres.
fn wavy() -> (ClothMesh, ClothState) {
    let (mesh, mut state) = towel();
    for p in &mut state.positions {
        p.z = R + 0.02 * (1.0 + (p.x * 30.0).sin() * (p.y * 20.0).cos());
    }
    (mesh, state)
}

fn point_triangle_distance(p: Point3<f32>, t: [Point3<f32>; 3]) -> f32 {
    // Closest point on a triangle (Ericson, Real-Time Collision Detection §5.1.5).
    let (a, b, c) = (t[0], t[1], t[2]);
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).norm();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + ab * v)).norm();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + ac * w)).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (p - (a + ab * v + ac * w)).norm()
}

fn distance_to_mesh(p: Point3<f32>, mesh: &ClothMesh, state: &ClothState) -> f32 {
    mesh.faces
        .iter()
        .map(|f| point_triangle_distance(p, f.map(|i| state.positions[i as usize])))
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn flat_towel_is_fully_visible_at_the_table_distance() {
    let (mesh, state) = towel();
    let cam = PinholeCamera::fabricflownet();
    let depth = render_depth(&cam, &mesh, &state).unwrap();
    let mask = visible_particles(&cam, &depth, &mesh, &state, VisibilityRule::default()).unwrap();
    assert_eq!(mask.iter().filter(|&&v| v).count(), 48 * 48);
    // Table-to-camera distance 0.65 m minus the towel height (one particle radius).
    let expected = 0.65 - R;
    let cloth: Vec<f32> = depth.depth().iter().copied().filter(|&d| d > 0.0).collect();
    let worst = cloth.iter().map(|d| (d - expected).abs()).fold(0.0, f32::max);
    eprintln!("flat: worst depth error {worst:.2e} m over {} pixels", cloth.len());
    assert!(worst < 1e-3, "worst depth error {worst} m");
    // The towel (0.29375 m of particle centres) covers about (0.29375 / 0.5385 · 200)² pixels.
    let side = 0.29375 / (2.0 * 0.65 * 22.5f32.to_radians().tan()) * (0.65 / expected) * 200.0;
    let ratio = cloth.len() as f32 / (side * side);
    assert!((ratio - 1.0).abs() < 0.03, "{} pixels, expected about {}", cloth.len(), side * side);
}

#[test]
fn half_fold_hides_about_half_the_particles() {
    let (mesh, state) = half_folded(2.0 * R);
    let cam = PinholeCamera::fabricflownet();
    let depth = render_depth(&cam, &mesh, &state).unwrap();
    let mask = visible_particles(&cam, &depth, &mesh, &state, VisibilityRule::default()).unwrap();
    let visible = mask.iter().filter(|&&v| v).count() as f32 / mask.len() as f32;
    eprintln!("half fold: visible fraction {visible:.4}");
    assert!((visible - 0.5).abs() < 0.03, "visible fraction {visible}");
    // The top layer (rows 24..48) is the one seen.
    let top_seen = (24 * 48..48 * 48).filter(|&k| mask[k]).count();
    assert_eq!(top_seen, 24 * 48);
}

#[test]
fn back_projected_points_lie_on_the_cloth() {
    let cam = PinholeCamera::fabricflownet();
    for (mesh, state) in [towel(), half_folded(2.0 * R), wavy()] {
        let depth = render_depth(&cam, &mesh, &state).unwrap();
        let cloud = VisiblePointCloud::from_depth(&cam, &depth, &mesh, &state).unwrap();
        assert!(cloud.len() > 3000, "{}", cloud.len());
        // Every 7th point keeps the brute-force check quick.
        let worst = cloud
            .points
            .iter()
            .step_by(7)
            .map(|p| distance_to_mesh(*p, &mesh, &state))
            .fold(0.0, f32::max);
        eprintln!(
            "{} back-projected points, worst distance to the mesh {worst:.2e} m",
            cloud.len()
        );
        assert!(worst < 2e-3, "worst distance to the mesh {worst} m");
        // And each point's particle is a near one (within one cell diagonal).
        let far = cloud
            .points
            .iter()
            .zip(&cloud.particle)
            .map(|(p, &k)| (p - state.positions[k as usize]).norm())
            .fold(0.0, f32::max);
        assert!(far <= R * std::f32::consts::SQRT_2 + 1e-4, "{far}");
    }
}

#[test]
fn observe_resamples_to_fixed_sizes_deterministically() {
    let (mesh, state) = half_folded(2.0 * R);
    let cam = PinholeCamera::fabricflownet();
    for source in [CloudSource::Pixels, CloudSource::Particles] {
        for n in [400, 2000] {
            let opts = ObserveOptions { source, n: Some(n), seed: 5, ..Default::default() };
            let a = observe(&cam, &mesh, &state, &opts).unwrap();
            let b = observe(&cam, &mesh, &state, &opts).unwrap();
            assert_eq!(a.cloud.len(), n);
            assert_eq!(a, b);
            // Only particles of the top layer are seen.
            assert!(a.cloud.particle.iter().all(|&k| k >= 24 * 48), "{source:?} {n}");
        }
    }
}

#[test]
fn covered_area_of_flat_and_half_folded_towels() {
    let (_, flat) = towel();
    let (_, folded) = half_folded(2.0 * R);
    let a_flat = covered_area(&flat.positions, R).unwrap();
    let a_fold = covered_area(&folded.positions, R).unwrap();
    // SoftGym's grid spans the particle centres (unpadded): (47 · 6.25 mm)².
    let extent = 47.0 * R;
    assert!((a_flat / (extent * extent) - 1.0).abs() < 1e-4, "{a_flat}");
    assert!((a_flat / 0.09 - 1.0).abs() < 0.05, "{a_flat}");
    let half = a_fold / a_flat;
    eprintln!("covered area: flat {a_flat:.6} m², half fold {a_fold:.6} m², ratio {half:.4}");
    assert!((half - 0.5).abs() < 0.03, "folded / flat = {half}");
    assert_eq!(normalized_improvement(a_flat, a_fold, a_flat), 1.0);
    assert_eq!(normalized_coverage(a_flat, a_flat), 1.0);
    assert!((normalized_coverage(a_fold, a_flat) - half).abs() < 1e-6);
}
