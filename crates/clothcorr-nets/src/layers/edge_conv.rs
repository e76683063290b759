//! EdgeConv and the DGCNN encoder of DCP / TAX-Pose, on a kNN graph built once on xyz.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::edge_ops::{batch_norm_relu, max_over_groups};
use super::{LayerError, Mlp, MlpConfig, MlpNorm, NeighbourIndex, expect_channels};

/// DCP's `get_graph_feature` on a given kNN index: for row `i` with neighbours `j_1..j_k`, the
/// `k` rows `cat(x_j, x_i)`. Input `[R, C]`, output `[R·k, 2C]` (row `i·k + n` is neighbour `n`
/// of `i`). Note DCP / TAX-Pose use `x_j`, not the original DGCNN's `x_j − x_i`.
pub fn edge_features(x: Tensor<2>, knn: &NeighbourIndex) -> Result<Tensor<2>, LayerError> {
    let [rows, channels] = x.dims();
    expect_channels("edge feature input", x.dims(), Some(knn.num_sources()), channels)?;
    if knn.num_queries() != rows {
        return Err(LayerError::Shape {
            what: "kNN index",
            expected: format!("{rows} query rows"),
            got: vec![knn.num_queries()],
            fix: "build the kNN index on the same (batched) cloud",
        });
    }
    let k = knn.k();
    let neighbours = x.clone().select(0, knn.flat().clone());
    let centres: Tensor<2> =
        x.unsqueeze_dim::<3>(1).expand([rows, k, channels]).reshape([rows * k, channels]);
    Ok(Tensor::cat(vec![neighbours, centres], 1))
}

fn max_over_neighbours(edges: Tensor<2>, k: usize) -> Tensor<2> {
    max_over_groups(edges, k)
}

/// Configuration of an [`EdgeConv`].
#[derive(Config, Debug)]
pub struct EdgeConvConfig {
    /// Input channels per point `C` (the MLP sees `2C`).
    pub in_channels: usize,
    /// Widths of the shared MLP after the `2C` input, e.g. `[64, 64]`.
    pub channels: Vec<usize>,
}

/// EdgeConv on a static kNN graph: `y_i = max_{j ∈ kNN(i)} h(cat(x_j, x_i))` with `h` a shared
/// [`Mlp`] (Linear without bias + BatchNorm + ReLU per layer, as DGCNN's 1×1 convolutions).
/// Input `[R, C]`, output `[R, channels.last]`.
#[derive(Module, Debug)]
pub struct EdgeConv {
    /// The shared edge MLP.
    pub mlp: Mlp,
}

impl EdgeConvConfig {
    /// Builds the layer.
    pub fn init(&self, device: &Device) -> Result<EdgeConv, LayerError> {
        let mut channels = vec![2 * self.in_channels];
        channels.extend(&self.channels);
        let mlp = MlpConfig::new(channels)
            .with_norm(MlpNorm::Batch)
            .with_plain_last(false)
            .with_bias(false)
            .init(device)?;
        Ok(EdgeConv { mlp })
    }
}

impl EdgeConv {
    /// Applies the layer to `x` `[R, C]` on the kNN index of its rows.
    pub fn forward(&self, x: Tensor<2>, knn: &NeighbourIndex) -> Result<Tensor<2>, LayerError> {
        let edges = edge_features(x, knn)?;
        Ok(max_over_neighbours(self.mlp.forward(edges)?, knn.k()))
    }
}

/// Configuration of a [`Dgcnn`] (DCP / TAX-Pose defaults).
#[derive(Config, Debug, PartialEq)]
pub struct DgcnnConfig {
    /// Input channels per point (3 for xyz).
    #[config(default = 3)]
    pub in_channels: usize,
    /// Widths of the edge convolutions.
    #[config(default = "vec![64, 64, 128, 256]")]
    pub channels: Vec<usize>,
    /// Output embedding width.
    #[config(default = 512)]
    pub emb_dims: usize,
    /// Subtract each cloud's mean from its points first (TAX-Pose's `center_feature`).
    #[config(default = true)]
    pub centre_input: bool,
}

/// DCP's DGCNN encoder (as used by TAX-Pose), on a kNN graph (k = 20) built once on xyz:
///
/// ```text
/// x ← x − mean(x)                              (per cloud, if centre_input)
/// h_0 = cat(x_j, x_i) per kNN edge             [B·N·k, 2·in]
/// h_l = ReLU(BN(h_{l−1} W_l))   x_l = max_j h_l      l = 1..4 (64, 64, 128, 256; no bias)
/// y   = ReLU(BN(cat(x_1..x_4) W_5))            [B·N, emb_dims]
/// ```
///
/// The convolutions act on the edge features of the previous layer (the graph is not rebuilt
/// from features, unlike the original dynamic DGCNN). Batch norm sees all `B·N·k` edges (as
/// `BatchNorm2d`), or all `B·N` points for the last layer.
#[derive(Module, Debug)]
pub struct Dgcnn {
    /// Edge convolutions `W_l` (DCP: `conv1..conv4`, `[in, out]`, no bias).
    pub convs: Vec<Linear>,
    /// Their norms (DCP: `bn1..bn4`).
    pub norms: Vec<BatchNorm>,
    /// The embedding convolution `W_5` (DCP: `conv5`).
    pub embedding: Linear,
    /// Its norm (DCP: `bn5`).
    pub embedding_norm: BatchNorm,
    in_channels: usize,
    centre_input: bool,
}

impl DgcnnConfig {
    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> Result<Dgcnn, LayerError> {
        if self.in_channels == 0 || self.emb_dims == 0 || self.channels.contains(&0) {
            return Err(LayerError::Config(format!("zero width in {self:?}")));
        }
        let mut widths = vec![2 * self.in_channels];
        widths.extend(&self.channels);
        let linear = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        let convs = widths.windows(2).map(|w| linear(w[0], w[1])).collect();
        let norms = self.channels.iter().map(|&c| BatchNormConfig::new(c).init(device)).collect();
        let concat: usize = self.channels.iter().sum();
        Ok(Dgcnn {
            convs,
            norms,
            embedding: linear(concat, self.emb_dims),
            embedding_norm: BatchNormConfig::new(self.emb_dims).init(device),
            in_channels: self.in_channels,
            centre_input: self.centre_input,
        })
    }
}

impl Dgcnn {
    /// Output embedding width.
    pub fn emb_dims(&self) -> usize {
        self.embedding.weight.dims()[1]
    }

    /// Encodes `points` `[B, N, in]` with `knn` indexing the `B·N` rows (cloud `b`'s rows are
    /// `b·N..(b+1)·N`, see [`NeighbourIndex::stack`]); returns `[B, N, emb_dims]`.
    pub fn forward(
        &self,
        points: Tensor<3>,
        knn: &NeighbourIndex,
    ) -> Result<Tensor<3>, LayerError> {
        let [b, n, c] = points.dims();
        if c != self.in_channels || b * n == 0 {
            return Err(LayerError::Shape {
                what: "DGCNN points",
                expected: format!("[B, N, {}] with B, N > 0", self.in_channels),
                got: vec![b, n, c],
                fix: "give a non-empty batch of clouds",
            });
        }
        let points = if self.centre_input { points.clone() - points.mean_dim(1) } else { points };
        let k = knn.k();
        let mut h = edge_features(points.reshape([b * n, c]), knn)?;
        let mut pooled = Vec::with_capacity(self.convs.len());
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            h = batch_norm_relu(norm, conv.forward(h));
            pooled.push(max_over_neighbours(h.clone(), k));
        }
        let y =
            batch_norm_relu(&self.embedding_norm, self.embedding.forward(Tensor::cat(pooled, 1)));
        Ok(y.reshape([b, n, self.emb_dims()]))
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::tensor::activation::relu;
    use burn::tensor::{Device, Tensor, TensorData};

    use super::{DgcnnConfig, NeighbourIndex, edge_features};

    /// The encoder written with burn's own ops (its batch norm, ReLU and `max_dim`), as it was
    /// before the fused ops of `edge_ops.rs`.
    fn unfused(net: &super::Dgcnn, points: Tensor<3>, knn: &NeighbourIndex) -> Tensor<3> {
        let [b, n, c] = points.dims();
        let points = points.clone() - points.mean_dim(1);
        let k = knn.k();
        let max = |h: Tensor<2>| {
            let [rows, channels] = h.dims();
            h.reshape([rows / k, k, channels]).max_dim(1).reshape([rows / k, channels])
        };
        let mut h = edge_features(points.reshape([b * n, c]), knn).unwrap();
        let mut pooled = Vec::new();
        for (conv, norm) in net.convs.iter().zip(&net.norms) {
            h = relu(norm.forward(conv.forward(h)));
            pooled.push(max(h.clone()));
        }
        let y = relu(net.embedding_norm.forward(net.embedding.forward(Tensor::cat(pooled, 1))));
        y.reshape([b, n, net.emb_dims()])
    }

    #[test]
    fn dgcnn_with_fused_ops_matches_burns_ops_in_value_and_gradient() {
        let device = Device::flex().autodiff();
        let (b, n, k) = (2, 30, 5);
        let net = crate::models::init_seeded(&device, 3, |d| {
            Ok(DgcnnConfig::new().with_channels(vec![8, 8, 16, 32]).with_emb_dims(24).init(d)?)
        })
        .unwrap();
        let values: Vec<f32> = (0..b * n * 3).map(|i| (i as f32 * 0.377).sin()).collect();
        let points = Tensor::<3>::from_data(TensorData::new(values, [b, n, 3]), &device);
        // Each point's neighbours: itself and the next k − 1 points of its cloud (cyclically).
        let flat: Vec<usize> =
            (0..b * n).flat_map(|r| (0..k).map(move |j| r / n * n + (r % n + j) % n)).collect();
        let knn = NeighbourIndex::new(&flat, k, b * n, &device).unwrap();
        let weights: Vec<f32> = (0..b * n * 24).map(|i| (i as f32 * 0.911).cos()).collect();
        let r = Tensor::<3>::from_data(TensorData::new(weights, [b, n, 24]), &device);
        let run = |fused: bool| {
            let x = points.clone().require_grad();
            let y = if fused {
                net.forward(x.clone(), &knn).unwrap()
            } else {
                unfused(&net, x.clone(), &knn)
            };
            let grads = (y.clone() * r.clone()).sum().backward();
            let flat = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
            let mut out = vec![
                y.into_data().try_to_vec::<f32>().unwrap(),
                x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap(),
            ];
            for conv in net.convs.iter().chain([&net.embedding]) {
                out.push(flat(conv.weight.grad(&grads).unwrap()));
            }
            out
        };
        let (mut fused, mut plain) = (run(true), run(false));
        // At inference (running statistics, plain device) too.
        let (valid, plain_device) = (net.valid(), Device::flex());
        let knn = NeighbourIndex::new(&flat, k, b * n, &plain_device).unwrap();
        let points = points.without_autodiff();
        let read = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        fused.push(read(valid.forward(points.clone(), &knn).unwrap()));
        plain.push(read(unfused(&valid, points, &knn)));
        for (i, (a, b)) in fused.iter().zip(&plain).enumerate() {
            let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
            let error = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(scale > 0.0, "tensor {i} is all zero");
            assert!(error <= 1e-5 * scale, "tensor {i}: error {error:e} at scale {scale:e}");
        }
    }
}
