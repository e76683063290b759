//! DGCNN's per-edge batch norm + ReLU and its max over the neighbours, each one op with a
//! hand-written backward.
//!
//! Why: on burn flex these were over half of CorrNet's training step outside the matrix
//! products. burn 0.22's `batch_norm_train` (flex has no kernel of its own) transposes the
//! `[B·N·k, C]` edge tensor to `[C, B·N·k]` twice for its statistics and twice more in its
//! backward, and makes about ten further element-wise passes, each a fresh allocation of up to
//! 8 MB (at N = 400, k = 20, C = 256) that the kernel has to zero page by page; the max over the
//! neighbours scans with a scalar loop and its backward is a scatter through flex's per-element
//! ≥ 3-D path. Here, on the row-major `[R, C]` tensor, with every channel's statistics in `f64`:
//!
//! ```text
//! stats:     μ_c = Σ_r x_rc / R;   σ²_c = Σ_r (x_rc − μ_c)² / R           (two reads of x)
//! forward:   s_c = γ_c / √(σ²_c + ε);   y_rc = max(0, (x_rc − μ_c) s_c + β_c)  (one pass)
//! backward:  g = dy where y > 0 else 0;   x̂ = (x − μ) / √(σ² + ε)
//!            dβ_c = Σ_r g_rc;   dγ_c = Σ_r g_rc x̂_rc                       (one pass)
//!            dx_rc = s_c (g_rc − dβ_c / R − x̂_rc dγ_c / R)                  (one pass)
//! inference: the same forward with the running μ, σ² (no backward)
//! max:       m_gc = max_{n < k} x_(gk+n)c  (the first maximum, NaN first, as flex's argmax)
//! backward:  dx_(gk+n)c = dm_gc where n is that argmax, else 0
//! ```
//!
//! These are burn's formulas (the biased variance, its backward's two means), in another order:
//! the values and gradients agree with burn's ops to float rounding (tested below). Other float
//! types than f32 keep burn's ops (`properties.rs` runs the layers in f64).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    Autodiff, AutodiffBackend, Backend, DType, Dispatch, Flex, Shape, TensorMetadata,
    backend_extension,
};
use burn::nn::BatchNorm;
use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};

/// Backends that run [`batch_norm_relu`] and [`max_over_groups`]: flex directly, autodiff over
/// it with the backwards in the module docs.
#[backend_extension(Flex, Autodiff)]
pub trait EdgeOpsBackend: Backend {
    /// Per-column mean and biased variance of `x` `[R, C]`, as `[2, C]` (mean row, variance
    /// row); a constant (no gradient) on an autodiff backend.
    fn column_stats(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// `max(0, (x − μ) γ / √(σ² + ε) + β)` per column of `x` `[R, C]` with `stats` `[2, C]`
    /// = `[μ; σ²]`. On autodiff `stats` must be [`EdgeOpsBackend::column_stats`] of this same
    /// `x`: the backward differentiates through the statistics (training-mode batch norm),
    /// although `stats` itself gets no gradient. On flex alone (inference) any statistics do
    /// (the running ones).
    fn batch_norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;

    /// The maximum over each group of `group` consecutive rows of `x` `[G·group, C]` → `[G, C]`.
    fn max_over_groups(x: FloatTensor<Self>, group: usize) -> FloatTensor<Self>;
}

impl EdgeOpsBackend for Flex {
    fn column_stats(x: FloatTensor<Self>) -> FloatTensor<Self> {
        stats_forward(&x)
    }

    fn batch_norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        norm_forward(&x, &gamma, &beta, &stats, epsilon)
    }

    fn max_over_groups(x: FloatTensor<Self>, group: usize) -> FloatTensor<Self> {
        max_forward(&x, group).0
    }
}

impl<C: CheckpointStrategy> EdgeOpsBackend for Autodiff<Flex, C> {
    fn column_stats(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::from_inner(stats_forward(x.primitive()))
    }

    fn batch_norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct BatchNormRelu {
            epsilon: f64,
        }

        impl Backward<Flex, 3> for BatchNormRelu {
            /// `x` `[R, C]` (the one large tensor kept), `γ`, `β` and the statistics.
            type State = (FlexTensor, FlexTensor, FlexTensor, FlexTensor);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_gamma, node_beta] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (x, gamma, beta, stats) = ops.state;
                let [dx, dgamma, dbeta] =
                    norm_backward(&x, &gamma, &beta, &stats, &grad, self.epsilon);
                for (node, grad) in [(node_x, dx), (node_gamma, dgamma), (node_beta, dbeta)] {
                    if let Some(node) = node {
                        grads.register::<Flex>(node.id, grad);
                    }
                }
            }
        }

        let stats = stats.into_primitive();
        let op = BatchNormRelu { epsilon };
        match op.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, gamma, beta) =
                    (x.into_primitive(), gamma.into_primitive(), beta.into_primitive());
                let output = norm_forward(&x, &gamma, &beta, &stats, epsilon);
                prep.finish((x, gamma, beta, stats), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(norm_forward(
                &x.into_primitive(),
                &gamma.into_primitive(),
                &beta.into_primitive(),
                &stats,
                epsilon,
            )),
        }
    }

    fn max_over_groups(x: FloatTensor<Self>, group: usize) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct MaxOverGroups {
            group: usize,
        }

        impl Backward<Flex, 1> for MaxOverGroups {
            /// The input's shape and, per output value, the row of its maximum within its group.
            type State = (Shape, Vec<u32>);

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [node] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (shape, argmax) = ops.state;
                if let Some(node) = node {
                    grads
                        .register::<Flex>(node.id, max_backward(&grad, &argmax, shape, self.group));
                }
            }
        }

        let op = MaxOverGroups { group };
        match op.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let (output, argmax) = max_forward(&x, group);
                prep.finish((x.shape(), argmax), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(max_forward(&x.into_primitive(), group).0),
        }
    }
}

/// `relu(norm.forward(x))` for rows `x` `[R, C]`, by the fused op of the module docs for f32:
/// with batch statistics (and the running statistics updated as burn's `BatchNorm` does) when
/// `norm` trains on an autodiff device, with the running statistics on a plain device
/// (inference). Other float types, and a norm that does not train on an autodiff device (frozen),
/// take burn's own ops.
pub(crate) fn batch_norm_relu(norm: &BatchNorm, x: Tensor<2>) -> Tensor<2> {
    if x.dtype() != DType::F32 {
        return relu(norm.forward(x));
    }
    let fused = |x: Tensor<2>, stats: Tensor<2>| {
        Tensor::from_dispatch(<Dispatch as EdgeOpsBackend>::batch_norm_relu(
            x.into_dispatch(),
            norm.gamma.val().into_dispatch(),
            norm.beta.val().into_dispatch(),
            stats.into_dispatch(),
            norm.epsilon,
        ))
    };
    if !x.device().is_autodiff() {
        let running = [norm.running_mean.value(), norm.running_var.value()]
            .map(|s| s.to_device(&x.device()).unsqueeze_dim::<2>(0));
        return fused(x, Tensor::cat(running.to_vec(), 0));
    }
    if !norm.training.is_enabled() {
        return relu(norm.forward(x));
    }
    let stats: Tensor<2> = Tensor::from_dispatch(<Dispatch as EdgeOpsBackend>::column_stats(
        x.clone().into_dispatch(),
    ));
    let channels = stats.dims()[1];
    let [mean, variance] = [0, 1].map(|row| stats.clone().narrow(0, row, 1).reshape([channels]));
    // The running statistics exactly as `BatchNorm::forward` updates them (biased variance).
    let momentum = norm.momentum;
    let running_mean = norm.running_mean.value_sync().to_device(&x.device());
    let running_var = norm.running_var.value_sync().to_device(&x.device());
    norm.running_mean
        .update(running_mean.mul_scalar(1.0 - momentum).add(mean.mul_scalar(momentum)).detach());
    norm.running_var
        .update(running_var.mul_scalar(1.0 - momentum).add(variance.mul_scalar(momentum)).detach());
    fused(x, stats)
}

/// The maximum over each group of `group` consecutive rows of `x` `[G·group, C]` → `[G, C]`
/// (DGCNN's max over a point's `k` neighbours), by the fused op of the module docs for f32
/// and burn's `max_dim` otherwise. `group` must divide the rows (the callers' kNN index does).
pub(crate) fn max_over_groups(x: Tensor<2>, group: usize) -> Tensor<2> {
    let [rows, channels] = x.dims();
    if x.dtype() != DType::F32 || group == 0 {
        return x
            .reshape([rows / group.max(1), group, channels])
            .max_dim(1)
            .reshape([rows / group.max(1), channels]);
    }
    Tensor::from_dispatch(<Dispatch as EdgeOpsBackend>::max_over_groups(x.into_dispatch(), group))
}

/// `[R, C]` of a 2-D tensor.
fn dims2(x: &FlexTensor) -> [usize; 2] {
    let shape = x.shape();
    [shape[0], shape[1]]
}

/// A flex f32 tensor of `shape` holding `values`.
fn tensor(values: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.into()))
}

/// The values of an f32 flex tensor in row-major order (a copy only if it is strided).
fn values(x: &FlexTensor) -> FlexTensor {
    x.to_contiguous()
}

fn stats_forward(x: &FlexTensor) -> FlexTensor {
    let [rows, channels] = dims2(x);
    let x = values(x);
    let xs = x.storage::<f32>();
    let mut sum = vec![0f64; channels];
    for row in xs.chunks_exact(channels.max(1)) {
        for (s, &v) in sum.iter_mut().zip(row) {
            *s += f64::from(v);
        }
    }
    let count = rows.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / count).collect();
    let mut squares = vec![0f64; channels];
    for row in xs.chunks_exact(channels.max(1)) {
        for ((s, &v), &m) in squares.iter_mut().zip(row).zip(&mean) {
            let d = f64::from(v) - m;
            *s += d * d;
        }
    }
    let out: Vec<f32> =
        mean.iter().map(|&m| m as f32).chain(squares.iter().map(|&s| (s / count) as f32)).collect();
    tensor(out, [2, channels])
}

/// Per channel `(μ, 1 / √(σ² + ε), γ / √(σ² + ε), β)` from the `[2, C]` statistics.
fn per_channel(
    gamma: &FlexTensor,
    beta: &FlexTensor,
    stats: &FlexTensor,
    epsilon: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let (gamma, beta, stats) = (values(gamma), values(beta), values(stats));
    let (gs, bs, ss) = (gamma.storage::<f32>(), beta.storage::<f32>(), stats.storage::<f32>());
    let channels = gs.len();
    let (mean, variance) = ss.split_at(channels);
    // As burn: √ of (σ² + ε) rounded to f32, then its reciprocal.
    let inv_std: Vec<f32> = variance.iter().map(|&v| 1.0 / (v + epsilon as f32).sqrt()).collect();
    let scale: Vec<f32> = gs.iter().zip(&inv_std).map(|(g, i)| g * i).collect();
    (mean.to_vec(), inv_std, scale, bs.to_vec())
}

fn norm_forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    stats: &FlexTensor,
    epsilon: f64,
) -> FlexTensor {
    let [rows, channels] = dims2(x);
    let (mean, _, scale, shift) = per_channel(gamma, beta, stats, epsilon);
    let x = values(x);
    let mut out = Vec::with_capacity(rows * channels);
    for row in x.storage::<f32>().chunks_exact(channels.max(1)) {
        out.extend(
            row.iter()
                .zip(&mean)
                .zip(&scale)
                .zip(&shift)
                .map(|(((&v, &m), &s), &b)| ((v - m) * s + b).max(0.0)),
        );
    }
    tensor(out, [rows, channels])
}

/// `[dx, dγ, dβ]` given the forward's inputs and `grad` = dy (module docs).
fn norm_backward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    stats: &FlexTensor,
    grad: &FlexTensor,
    epsilon: f64,
) -> [FlexTensor; 3] {
    let [rows, channels] = dims2(x);
    let width = channels.max(1);
    let (mean, inv_std, scale, shift) = per_channel(gamma, beta, stats, epsilon);
    let (x, grad) = (values(x), values(grad));
    let (xs, gs) = (x.storage::<f32>(), grad.storage::<f32>());
    // g = dy where the forward's output was positive: the same expression as the forward's, so
    // the same bits decide. (Zipped slices throughout, so that the loops vectorise.)
    let mut masked = Vec::with_capacity(rows * channels);
    let (mut sum_g, mut sum_gx) = (vec![0f64; channels], vec![0f64; channels]);
    for (x_row, g_row) in xs.chunks_exact(width).zip(gs.chunks_exact(width)) {
        let start = masked.len();
        masked.extend(
            x_row
                .iter()
                .zip(g_row)
                .zip(&mean)
                .zip(&scale)
                .zip(&shift)
                .map(|((((&x, &g), &m), &s), &b)| if (x - m) * s + b > 0.0 { g } else { 0.0 }),
        );
        let sums = sum_g.iter_mut().zip(sum_gx.iter_mut());
        for (((sg, sgx), &g), (&x, (&m, &i))) in
            sums.zip(&masked[start..]).zip(x_row.iter().zip(mean.iter().zip(&inv_std)))
        {
            *sg += f64::from(g);
            *sgx += f64::from(g * ((x - m) * i));
        }
    }
    let count = rows.max(1) as f64;
    let mean_g: Vec<f32> = sum_g.iter().map(|s| (s / count) as f32).collect();
    let mean_gx: Vec<f32> = sum_gx.iter().map(|s| (s / count) as f32).collect();
    for (d_row, x_row) in masked.chunks_exact_mut(width).zip(xs.chunks_exact(width)) {
        let channel = mean.iter().zip(&inv_std).zip(&scale).zip(mean_g.iter().zip(&mean_gx));
        for ((d, &x), (((&m, &i), &s), (&mg, &mgx))) in d_row.iter_mut().zip(x_row).zip(channel) {
            *d = s * (*d - mg - (x - m) * i * mgx);
        }
    }
    let per_channel = |v: &[f64]| tensor(v.iter().map(|&s| s as f32).collect(), [channels]);
    [tensor(masked, [rows, channels]), per_channel(&sum_gx), per_channel(&sum_g)]
}

/// The group maxima `[G, C]` and, per maximum, its row within the group.
fn max_forward(x: &FlexTensor, group: usize) -> (FlexTensor, Vec<u32>) {
    let [rows, channels] = dims2(x);
    let (width, group) = (channels.max(1), group.max(1));
    let groups = rows / group;
    let x = values(x);
    let xs = x.storage::<f32>();
    let mut out = vec![0f32; groups * channels];
    let mut argmax = vec![0u32; groups * channels];
    for ((o, a), block) in out
        .chunks_exact_mut(width)
        .zip(argmax.chunks_exact_mut(width))
        .zip(xs.chunks_exact(width * group))
    {
        o.copy_from_slice(&block[..channels]);
        for (n, row) in block.chunks_exact(width).enumerate().skip(1) {
            for ((best, index), &v) in o.iter_mut().zip(a.iter_mut()).zip(row) {
                // flex's argmax: the first maximum, or the first NaN. Without branches (`|`,
                // `&`, selects), so that the loop vectorises.
                let better = (v > *best) | (v.is_nan() & !best.is_nan());
                *best = if better { v } else { *best };
                *index = if better { n as u32 } else { *index };
            }
        }
    }
    (tensor(out, [groups, channels]), argmax)
}

fn max_backward(grad: &FlexTensor, argmax: &[u32], shape: Shape, group: usize) -> FlexTensor {
    let [rows, channels] = [shape[0], shape[1]];
    let width = channels.max(1);
    let grad = values(grad);
    let mut dx = vec![0f32; rows * channels];
    for ((block, g), a) in dx
        .chunks_exact_mut(width * group.max(1))
        .zip(grad.storage::<f32>().chunks_exact(width))
        .zip(argmax.chunks_exact(width))
    {
        for (c, (&g, &n)) in g.iter().zip(a).enumerate() {
            block[n as usize * channels + c] = g;
        }
    }
    tensor(dx, shape)
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::nn::BatchNormConfig;
    use burn::tensor::{Device, Tensor, TensorData};

    use super::{batch_norm_relu, max_over_groups};

    fn fixed(rows: usize, cols: usize, salt: f32, device: &Device) -> Tensor<2> {
        let values: Vec<f32> = (0..rows * cols)
            .map(|i| (i as f32 * 0.618 + salt).sin() * 2.0 + 0.3 * (i % 7) as f32)
            .collect();
        Tensor::from_data(TensorData::new(values, [rows, cols]), device)
    }

    fn read(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn read1(t: Tensor<1>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn assert_close(what: &str, a: &[f32], b: &[f32], tolerance: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
        let error = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(scale > 0.0, "{what} is all zero");
        assert!(error <= tolerance * scale, "{what}: error {error:e} at scale {scale:e}");
    }

    #[test]
    fn fused_batch_norm_relu_matches_burns_ops_in_value_gradient_and_running_stats() {
        let device = Device::flex().autodiff();
        let (rows, channels) = (160, 12);
        let config = BatchNormConfig::new(channels);
        let fused_norm = config.init(&device);
        // γ and β away from 1 and 0, the same in both norms.
        let gamma = fixed(1, channels, 0.4, &device).reshape([channels]) * 0.5 + 1.0;
        let beta = fixed(1, channels, 0.9, &device).reshape([channels]) * 0.3;
        let mut fused_norm = fused_norm;
        fused_norm.gamma = burn::module::Param::from_tensor(gamma.clone());
        fused_norm.beta = burn::module::Param::from_tensor(beta.clone());
        let mut plain_norm = config.init(&device);
        plain_norm.gamma = burn::module::Param::from_tensor(gamma);
        plain_norm.beta = burn::module::Param::from_tensor(beta);
        let x = fixed(rows, channels, 0.1, &device).require_grad();
        let r = fixed(rows, channels, 0.7, &device);
        let run = |norm: &burn::nn::BatchNorm, fused: bool| {
            let y = if fused {
                batch_norm_relu(norm, x.clone())
            } else {
                burn::tensor::activation::relu(norm.forward(x.clone()))
            };
            let grads = (y.clone() * r.clone()).sum().backward();
            (
                read(y),
                read(x.grad(&grads).unwrap()),
                read1(norm.gamma.grad(&grads).unwrap()),
                read1(norm.beta.grad(&grads).unwrap()),
            )
        };
        let fused = run(&fused_norm, true);
        let plain = run(&plain_norm, false);
        assert!(fused.0.contains(&0.0), "ReLU should clip some outputs");
        assert_close("output", &fused.0, &plain.0, 1e-6);
        assert_close("d x", &fused.1, &plain.1, 1e-5);
        assert_close("d gamma", &fused.2, &plain.2, 1e-5);
        assert_close("d beta", &fused.3, &plain.3, 1e-5);
        let running = |n: &burn::nn::BatchNorm| {
            [read1(n.running_mean.value_sync()), read1(n.running_var.value_sync())]
        };
        let (a, b) = (running(&fused_norm), running(&plain_norm));
        assert_close("running mean", &a[0], &b[0], 1e-6);
        assert_close("running variance", &a[1], &b[1], 1e-6);
        // At inference (the valid model, a plain device) with the running statistics.
        let valid = fused_norm.valid();
        let x = x.without_autodiff();
        assert_close(
            "inference output",
            &read(batch_norm_relu(&valid, x.clone())),
            &read(burn::tensor::activation::relu(valid.forward(x))),
            1e-6,
        );
    }

    #[test]
    fn fused_max_over_groups_matches_max_dim_with_ties() {
        let device = Device::flex().autodiff();
        let (groups, k, channels) = (9, 5, 7);
        // Rounded to a coarse grid so that groups hold equal maxima (ties go to the first).
        let grid = (fixed(groups * k, channels, 0.2, &Device::flex()) * 2.0).round();
        let x = Tensor::<2>::from_data(grid.into_data(), &device).require_grad();
        let r = fixed(groups, channels, 0.5, &device);
        let run = |fused: bool| {
            let y = if fused {
                max_over_groups(x.clone(), k)
            } else {
                x.clone().reshape([groups, k, channels]).max_dim(1).reshape([groups, channels])
            };
            let grads = (y.clone() * r.clone()).sum().backward();
            (read(y), read(x.grad(&grads).unwrap()))
        };
        let (fused, plain) = (run(true), run(false));
        assert_eq!(fused, plain);
        let plain_device = max_over_groups(x.clone().without_autodiff(), k);
        assert_eq!(read(plain_device), fused.0);
    }
}
