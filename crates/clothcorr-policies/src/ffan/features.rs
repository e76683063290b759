//! The pick nets' per-particle inputs, shared by inference ([`super::net::NetPicks`]) and
//! training (`clothcorr-train`): `[xyz, flow]`, the goal-layer channels and PickNet2's Gaussian
//! around the first pick.

use clothcorr_nets::models::PickNet3d;

/// σ of PickNet2's Gaussian channel around the first pick and of the soft pick labels, m
/// (FabricFlowNet's 5 px at 0.65 m with a 45° view ≈ 1.3 cm).
pub const PICK_SIGMA_M: f32 = 0.013;

/// PickNet2's input channel: the Gaussian of σ = [`PICK_SIGMA_M`] around particle `first`.
pub fn first_pick_channel(pts: &[nalgebra::Point3<f32>], first: usize) -> Vec<f32> {
    clothcorr_geom::gaussian_heatmap(pts, &pts[first], PICK_SIGMA_M)
        .unwrap_or_else(|_| vec![0.0; pts.len()])
}

/// Two channels per observed particle read off the goal cloud alone, with no flow: how many goal
/// points lie within 1.5 mesh spacings of it (divided by 7; one flat layer on the grid gives 9) and
/// the highest of them, cm (0 where none). Why: they map the goal's layers onto the observation
/// (a fold's flap doubles the layer count, its fold line is where it changes), exactly where the
/// estimated flow is least accurate, at the flap (`train picknet --goal-layers`).
pub fn goal_layer_channels(
    obs: &[nalgebra::Point3<f32>],
    goal: &[nalgebra::Point3<f32>],
    spacing: f32,
) -> Vec<[f32; 2]> {
    let Ok(q) = clothcorr_geom::ball_query(goal, obs, 1.5 * spacing, 32) else {
        return vec![[0.0, 0.0]; obs.len()];
    };
    (0..obs.len())
        .map(|i| {
            let count = q.counts[i];
            let top =
                q.neighbours.row(i)[..count].iter().map(|&j| goal[j].z).fold(0.0f32, f32::max);
            [count as f32 / 7.0, top * 100.0]
        })
        .collect()
}

/// Whether PickNet1 `net` was trained with the goal-layer channels (`[xyz, flow, layers]`: 8
/// inputs, against 6 without).
pub fn takes_goal_layers(net: &PickNet3d) -> bool {
    net.in_channels() == 8
}

/// Node features `[xyz, flow]` (then the goal-layer channels and the Gaussian channel, when
/// given), flattened `N × C`.
pub fn pick_features(
    obs: &[f32],
    flow: &[f32],
    layers: Option<&[[f32; 2]]>,
    gaussian: Option<&[f32]>,
) -> Vec<f32> {
    let n = obs.len() / 3;
    let mut f = Vec::with_capacity(n * 9);
    for p in 0..n {
        f.extend_from_slice(&obs[3 * p..3 * p + 3]);
        f.extend_from_slice(&flow[3 * p..3 * p + 3]);
        if let Some(l) = layers {
            f.extend_from_slice(&l[p]);
        }
        if let Some(g) = gaussian {
            f.push(g[p]);
        }
    }
    f
}
