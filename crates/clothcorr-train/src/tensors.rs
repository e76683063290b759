//! Host vectors to tensors and back.

use burn::tensor::{Device, Tensor, TensorData};

use crate::TrainError;

pub(crate) fn tensor3(values: Vec<f32>, dims: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values, dims), device)
}

pub(crate) fn tensor2(values: Vec<f32>, dims: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, dims), device)
}

/// The values of `t`, row-major.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, TrainError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| TrainError::Tensor(e.to_string()))
}

pub(crate) fn points(flat: &[f32]) -> Vec<nalgebra::Point3<f32>> {
    flat.chunks_exact(3).map(|c| nalgebra::Point3::new(c[0], c[1], c[2])).collect()
}
