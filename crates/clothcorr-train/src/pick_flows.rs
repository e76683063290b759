//! The pick nets' input flows estimated by a trained 3DFlowNet (FFAN's pipeline), and their
//! cache.

use std::path::Path;

use clothcorr_tasks::FoldData;

use crate::tensors::points;
use crate::{TrainError, write_err};

/// Sets every sample's [`FoldSample::pick_flow`] to the flow FFAN's pipeline estimates with
/// the 3DFlowNet weights at `flow_net` (K = 1 pass, RANSAC alignment of the goal, a second
/// pass), so that the pick nets can be trained on the flow they are given at run time.
///
/// [`FoldSample::pick_flow`]: clothcorr_tasks::FoldSample::pick_flow
pub fn estimate_pick_flows(
    data: &mut FoldData,
    flow_net: &Path,
    on_sample: &mut dyn FnMut(usize),
) -> Result<(), TrainError> {
    use clothcorr_policies::ffan::net::NetFlow;
    use clothcorr_policies::ffan::{Ffan, FfanParams, FlowPickSelector};
    let estimator =
        NetFlow::load(flow_net).map_err(|e| TrainError::Config(format!("--flow-net: {e}")))?;
    let mut ffan = Ffan::new(
        "ffan",
        Box::new(estimator),
        Box::new(FlowPickSelector::default()),
        FfanParams::default(),
    );
    let mesh = data.mesh.clone();
    for (i, s) in data.samples.iter_mut().enumerate() {
        let (obs, goal) = (points(&s.obs), points(&s.goal));
        let plan = ffan
            .plan(&obs, &goal, &mesh)
            .map_err(|e| TrainError::Config(format!("--flow-net on sample {i}: {e}")))?;
        s.pick_flow = Some(plan.flow.iter().flat_map(|f| [f.x, f.y, f.z]).collect());
        on_sample(i);
    }
    Ok(())
}

/// What a cache of estimated flows was made from: the flow net's file (its length and CRC-32),
/// the samples (the CRC-32 of their observed and goal positions) and their shape.
fn pick_flow_key(data: &FoldData, flow_net: &Path) -> Result<[u64; 5], TrainError> {
    let bytes = std::fs::read(flow_net)
        .map_err(|e| TrainError::Config(format!("--flow-net {}: {e}", flow_net.display())))?;
    let mut samples = crc32fast::Hasher::new();
    for s in &data.samples {
        for v in s.obs.iter().chain(&s.goal) {
            samples.update(&v.to_le_bytes());
        }
    }
    Ok([
        u64::from(crc32fast::hash(&bytes)),
        bytes.len() as u64,
        u64::from(samples.finalize()),
        data.samples.len() as u64,
        data.mesh.len() as u64,
    ])
}

/// [`estimate_pick_flows`], kept in `cache` (an `.npz`: `flow`, `[samples, particles, 3]` f32,
/// metres; `key`, what it was made from) so that a resumed or repeated run skips the estimates
/// (about 11 minutes for 8192 samples on 2 cores). A cache made from another flow net or other
/// samples is recomputed and overwritten. Returns whether the flows came from the cache.
pub fn estimate_pick_flows_cached(
    data: &mut FoldData,
    flow_net: &Path,
    cache: &Path,
    on_sample: &mut dyn FnMut(usize),
) -> Result<bool, TrainError> {
    use ndarray::{Array1, Array3};
    let key = pick_flow_key(data, flow_net)?;
    let (count, n) = (data.samples.len(), data.mesh.len());
    let cached = (|| -> Option<Array3<f32>> {
        let mut npz = clothcorr_io::open_npz(cache).ok()?;
        let k: Array1<u64> = npz.by_name("key").ok()?;
        let flow: Array3<f32> = npz.by_name("flow").ok()?;
        (k.as_slice()? == key && flow.dim() == (count, n, 3)).then_some(flow)
    })();
    if let Some(flow) = cached {
        for (s, f) in data.samples.iter_mut().zip(flow.outer_iter()) {
            s.pick_flow = Some(f.iter().copied().collect());
        }
        tracing::info!(cache = %cache.display(), "pick nets' input flows read from the cache");
        return Ok(true);
    }
    estimate_pick_flows(data, flow_net, on_sample)?;
    let flat = data.samples.iter().flat_map(|s| s.pick_flow.iter().flatten().copied()).collect();
    let flow = Array3::from_shape_vec((count, n, 3), flat)
        .map_err(|e| TrainError::Config(format!("estimated flows: {e}")))?;
    clothcorr_io::write_npz_atomic(cache, |npz| {
        npz.add("key", &Array1::from_vec(key.to_vec()))?;
        npz.add("flow", &flow)
    })
    .map_err(write_err(cache))?;
    Ok(false)
}
