//! A cheaper softmax over the last dimension for training, where the dense attention's softmax
//! is the measured hot spot (ARCHITECTURE.md §5): under autodiff burn splits softmax into
//! max/sub/exp/sum/div, records each, and the backward of `exp` recomputes it (flex's `exp` is
//! scalar libm, several times a memory-bound op).
//!
//! Here the value comes from the fused kernel on the tensor without autodiff, and the exact
//! softmax Jacobian is attached by a term that is zero in value, built from cheap
//! element-wise ops only:
//!
//! ```text
//! y = s + s ⊙ δ − s ⊙ Σ_j s_j δ_j,    δ = x − stop_gradient(x) (= 0),  s = softmax(x) (constant)
//! ∂y_i/∂x_k = s_i (1[i = k] − s_k)    (exactly the softmax Jacobian)
//! ```

use burn::tensor::Tensor;
use burn::tensor::activation::softmax;

/// Softmax over the last dimension: the same values as burn's `softmax(x, D − 1)` and the same
/// gradient, with a cheaper backward on an autodiff device.
pub fn softmax_last_dim<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !x.is_tracked() {
        return softmax(x, D - 1);
    }
    let s = softmax(x.clone().detach().without_autodiff(), D - 1).autodiff();
    let delta = x.clone() - x.detach();
    let weighted = s.clone() * delta;
    let row_sum = weighted.clone().sum_dim(D - 1);
    s.clone() + weighted - s * row_sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Distribution};

    #[test]
    fn matches_burn_softmax_in_value_and_gradient() {
        let device = Device::flex().autodiff();
        let x = Tensor::<3>::random([2, 5, 33], Distribution::Uniform(-20.0, 20.0), &device)
            .require_grad();
        let r = Tensor::<3>::random([2, 5, 33], Distribution::Uniform(-1.0, 1.0), &device);
        let fast = softmax_last_dim(x.clone());
        let reference = softmax(x.clone(), 2);
        let error = (fast.clone() - reference.clone()).abs().max().into_scalar::<f32>();
        assert!(error < 1e-6, "value error {error:e}");
        let g_fast = x.grad(&(fast * r.clone()).sum().backward()).unwrap();
        let g_ref = x.grad(&(reference * r).sum().backward()).unwrap();
        let error = (g_fast - g_ref.clone()).abs().max().into_scalar::<f32>();
        let scale = g_ref.abs().max().into_scalar::<f32>();
        assert!(scale > 0.0);
        assert!(error < 1e-5 * scale, "gradient error {error:e} at scale {scale:e}");
    }
}
