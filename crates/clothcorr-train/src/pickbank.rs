//! The pick bank `ffan:picks=bank` consults, built from a dataset.

use clothcorr_tasks::FoldData;

use crate::TrainError;
use crate::tensors::points;

/// The examples of `data` as a [`PickBank`] with descriptors on about `grid × grid` particles:
/// each sample's observation, its goal as the policy will see it (observation +
/// [`FoldSample::pick_flow`] when the flows were estimated, else the true goal) and its picked
/// particles.
///
/// [`PickBank`]: clothcorr_policies::ffan::bank::PickBank
/// [`FoldSample::pick_flow`]: clothcorr_tasks::FoldSample::pick_flow
pub fn build_pick_bank(
    data: &FoldData,
    grid: usize,
) -> Result<clothcorr_policies::ffan::bank::PickBank, TrainError> {
    let mut bank = clothcorr_policies::ffan::bank::PickBank::new(&data.mesh, grid);
    for (i, s) in data.samples.iter().enumerate() {
        let obs = points(&s.obs);
        let goal = match &s.pick_flow {
            Some(f) => obs
                .iter()
                .zip(f.chunks_exact(3))
                .map(|(p, f)| p + nalgebra::Vector3::new(f[0], f[1], f[2]))
                .collect(),
            None => points(&s.goal),
        };
        bank.push(&obs, &goal, &s.picks, &s.places).map_err(|e| TrainError::Data {
            path: data.dir.clone(),
            problem: format!("sample {i}: {e}"),
        })?;
    }
    Ok(bank)
}
