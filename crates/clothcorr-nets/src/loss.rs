//! Training losses and the Gaussian heatmap input channel, as differentiable tensor ops.

use burn::tensor::Tensor;

use crate::layers::LayerError;

/// Smallest weight total: an all-zero weight vector gives a zero loss instead of `0 / 0`.
const MIN_WEIGHT_TOTAL: f64 = 1e-12;

fn same_shape<const D: usize>(
    what: &'static str,
    a: &Tensor<D>,
    b: &Tensor<D>,
) -> Result<(), LayerError> {
    if a.dims() != b.dims() || a.dims().contains(&0) {
        return Err(LayerError::Shape {
            what,
            expected: format!("the non-empty prediction shape {:?}", a.dims()),
            got: b.dims().to_vec(),
            fix: "prediction and target need the same shape",
        });
    }
    Ok(())
}

fn row_weights(rows: usize, weights: &Tensor<1>) -> Result<(), LayerError> {
    if weights.dims()[0] != rows {
        return Err(LayerError::Shape {
            what: "loss weights",
            expected: format!("[{rows}] (one per row)"),
            got: weights.dims().to_vec(),
            fix: "give one weight per point",
        });
    }
    Ok(())
}

/// Weighted mean squared error over rows (points):
/// `L = Σ_i w_i Σ_c (p_ic − t_ic)² / (C · Σ_i w_i)`, which is the plain MSE when every
/// `w_i = 1`. `prediction`, `target`: `[R, C]`; `weights`: `[R]`, non-negative (e.g. larger on
/// the ground-truth pick points, as the thesis' 3DFlowNet loss).
pub fn weighted_mse(
    prediction: Tensor<2>,
    target: Tensor<2>,
    weights: Tensor<1>,
) -> Result<Tensor<1>, LayerError> {
    same_shape("weighted MSE target", &prediction, &target)?;
    let [rows, channels] = prediction.dims();
    row_weights(rows, &weights)?;
    let per_row = (prediction - target).square().sum_dim(1).reshape([rows]);
    let total = weights.clone().sum().clamp_min(MIN_WEIGHT_TOTAL) * channels as f64;
    Ok((per_row * weights).sum() / total)
}

/// Weighted binary cross-entropy on logits `z` with targets `y ∈ [0, 1]`, in the numerically
/// stable form `ℓ = max(z, 0) − z y + ln(1 + e^{−|z|})` (no overflow for any finite `z`),
/// averaged as `Σ_i w_i ℓ_i / Σ_i w_i`. All three are `[R]`.
pub fn weighted_bce_with_logits(
    logits: Tensor<1>,
    targets: Tensor<1>,
    weights: Tensor<1>,
) -> Result<Tensor<1>, LayerError> {
    same_shape("weighted BCE targets", &logits, &targets)?;
    row_weights(logits.dims()[0], &weights)?;
    let per_row =
        logits.clone().clamp_min(0.0) - logits.clone() * targets + logits.abs().neg().exp().log1p();
    let total = weights.clone().sum().clamp_min(MIN_WEIGHT_TOTAL);
    Ok((per_row * weights).sum() / total)
}

/// The Gaussian heatmap channel of a pick point, per point:
/// `g_bi = exp(−‖p_bi − c_b‖² / (2σ²))` for clouds `points` `[B, N, 3]` and one centre per cloud
/// `centres` `[B, 3]`; returns `[B, N, 1]` (3DPickNet2's 7th input channel). `sigma` in metres.
pub fn gaussian_heatmap(
    points: Tensor<3>,
    centres: Tensor<2>,
    sigma: f64,
) -> Result<Tensor<3>, LayerError> {
    let [b, n, c] = points.dims();
    if centres.dims() != [b, c] || n == 0 {
        return Err(LayerError::Shape {
            what: "heatmap centres",
            expected: format!("[{b}, {c}] for non-empty points [{b}, {n}, {c}]"),
            got: centres.dims().to_vec(),
            fix: "give one centre per cloud",
        });
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(LayerError::Config(format!(
            "heatmap sigma must be finite and positive, got {sigma}"
        )));
    }
    let squared = (points - centres.unsqueeze_dim::<3>(1)).square().sum_dim(2);
    Ok((squared / (-2.0 * sigma * sigma)).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar::<f32>()
    }

    #[test]
    fn weighted_mse_is_plain_mse_with_unit_weights_and_follows_the_weights() {
        let device = Device::flex();
        let p = Tensor::<2>::from_floats([[1.0, 2.0], [3.0, 5.0]], &device);
        let t = Tensor::<2>::from_floats([[1.0, 0.0], [0.0, 1.0]], &device);
        let ones = Tensor::<1>::from_floats([1.0, 1.0], &device);
        // (0 + 4 + 9 + 16) / 4
        assert!((scalar(weighted_mse(p.clone(), t.clone(), ones).unwrap()) - 7.25).abs() < 1e-6);
        let w = Tensor::<1>::from_floats([3.0, 1.0], &device);
        // (3·4 + 25) / (2·4)
        assert!((scalar(weighted_mse(p.clone(), t.clone(), w).unwrap()) - 4.625).abs() < 1e-6);
        let bad = Tensor::<1>::from_floats([1.0], &device);
        assert!(weighted_mse(p, t, bad).is_err());
    }

    #[test]
    fn bce_is_stable_for_huge_logits_and_matches_the_naive_form() {
        let device = Device::flex();
        let z = Tensor::<1>::from_floats([-2.0, 0.5, 3.0], &device);
        let y = Tensor::<1>::from_floats([0.0, 1.0, 1.0], &device);
        let w = Tensor::<1>::from_floats([1.0, 2.0, 1.0], &device);
        let naive = |z: f32, y: f32| {
            let s = 1.0 / (1.0 + (-z).exp());
            -(y * s.ln() + (1.0 - y) * (1.0 - s).ln())
        };
        let expected = (naive(-2.0, 0.0) + 2.0 * naive(0.5, 1.0) + naive(3.0, 1.0)) / 4.0;
        let got = scalar(weighted_bce_with_logits(z, y, w).unwrap());
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");

        let z = Tensor::<1>::from_floats([1e4, -1e4], &device);
        let y = Tensor::<1>::from_floats([0.0, 0.0], &device);
        let w = Tensor::<1>::from_floats([1.0, 1.0], &device);
        let got = scalar(weighted_bce_with_logits(z, y, w).unwrap());
        assert!((got - 5e3).abs() < 1e-2, "{got}");
    }

    #[test]
    fn heatmap_peaks_at_the_centre_and_falls_by_sigma() {
        let device = Device::flex();
        let points = Tensor::<3>::from_floats([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]], &device);
        let centre = Tensor::<2>::from_floats([[0.0, 0.0, 0.0]], &device);
        let g: Vec<f32> =
            gaussian_heatmap(points, centre, 0.1).unwrap().into_data().try_to_vec().unwrap();
        assert!((g[0] - 1.0).abs() < 1e-6);
        assert!((g[1] - (-0.5f32).exp()).abs() < 1e-6);
    }
}
