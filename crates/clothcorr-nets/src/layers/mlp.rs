//! The per-point shared MLP used by every model (PyG's `MLP`, a stack of 1×1 convolutions).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::Tensor;
use burn::tensor::activation::relu;

use super::LayerError;

/// Normalisation after each linear layer of an [`Mlp`].
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum MlpNorm {
    /// No normalisation.
    None,
    /// Batch norm over all rows (points × neighbours × batch), as PyTorch's `BatchNorm1d/2d` after
    /// a 1×1 convolution: batch statistics while training (on an autodiff device), running
    /// statistics otherwise.
    Batch,
}

/// Configuration of an [`Mlp`].
#[derive(Config, Debug)]
pub struct MlpConfig {
    /// Channel widths `[in, hidden…, out]`; at least two entries.
    pub channels: Vec<usize>,
    /// Normalisation after each hidden linear layer.
    #[config(default = "MlpNorm::Batch")]
    pub norm: MlpNorm,
    /// If true (PyG's default) the last layer is a plain linear map: no norm, no ReLU.
    #[config(default = true)]
    pub plain_last: bool,
    /// Whether the linear layers have a bias (DGCNN's convolutions have none).
    #[config(default = true)]
    pub bias: bool,
}

/// Per-point shared MLP: for each layer `l`, `x ← ReLU(norm_l(x W_l + b_l))`, except that the
/// last layer is `x W_L + b_L` alone when `plain_last` (PyG's `MLP` with `norm="batch_norm"`,
/// `act="relu"`, no dropout).
///
/// Input `[..., in]`, output `[..., out]`: all leading dimensions are flattened into rows, so
/// batch norm sees every point (and neighbour) of the batch, as a 1×1 convolution does.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Linear layers, weights `[in, out]` (PyG: `lins.{l}`).
    pub lins: Vec<Linear>,
    /// One norm per normalised layer (PyG: `norms.{l}`); empty without normalisation.
    pub norms: Vec<BatchNorm>,
    plain_last: bool,
}

impl MlpConfig {
    /// Builds the MLP with burn's default (Kaiming-uniform) initialisation.
    pub fn init(&self, device: &burn::tensor::Device) -> Result<Mlp, LayerError> {
        if self.channels.len() < 2 || self.channels.contains(&0) {
            return Err(LayerError::Config(format!(
                "an MLP needs at least two non-zero channel widths, got {:?}",
                self.channels
            )));
        }
        let lins: Vec<Linear> = self
            .channels
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).with_bias(self.bias).init(device))
            .collect();
        let layers = lins.len();
        let normalised = if self.plain_last { layers - 1 } else { layers };
        let norms = match self.norm {
            MlpNorm::None => Vec::new(),
            MlpNorm::Batch => self.channels[1..=normalised]
                .iter()
                .map(|&c| BatchNormConfig::new(c).init(device))
                .collect(),
        };
        Ok(Mlp { lins, norms, plain_last: self.plain_last })
    }
}

impl Mlp {
    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.lins[0].weight.dims()[0]
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.lins[self.lins.len() - 1].weight.dims()[1]
    }

    /// Applies the MLP to the last dimension of `x` (`[..., in]` → `[..., out]`).
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Result<Tensor<D>, LayerError> {
        let dims = x.dims();
        let in_channels = self.in_channels();
        if D == 0 || dims[D - 1] != in_channels {
            return Err(LayerError::Shape {
                what: "MLP input",
                expected: format!("[..., {in_channels}]"),
                got: dims.to_vec(),
                fix: "the last dimension must be the MLP's input channels",
            });
        }
        let rows: usize = dims[..D - 1].iter().product();
        let mut h: Tensor<2> = x.reshape([rows, in_channels]);
        let layers = self.lins.len();
        for (l, lin) in self.lins.iter().enumerate() {
            h = lin.forward(h);
            let last = l + 1 == layers;
            if last && self.plain_last {
                break;
            }
            if let Some(norm) = self.norms.get(l) {
                h = norm.forward(h);
            }
            h = relu(h);
        }
        let mut out_dims = dims;
        out_dims[D - 1] = self.out_channels();
        Ok(h.reshape(out_dims))
    }
}
