//! Softmax attention `O = softmax(Q Kᵀ) V` as one op with a hand-written backward, a query row
//! at a time, so that the `N × M` score matrix is never materialised.
//!
//! Why: on burn flex the dense attention was > 95 % of FlowNet3d's time. Written with tensor ops
//! under autodiff it stores the full `[B, H, N, M]` scores and probabilities (41 MB each at
//! 4 × 1600²) and its backward makes several more passes over them through memory; gemm with an
//! inner dimension of 16 spends as much time packing as multiplying. Here each row of scores
//! (`M` floats) is computed, used and dropped in L1 by the kernels of `simd.rs`, and the backward
//! recomputes it instead of storing it (FlashAttention's trade):
//!
//! ```text
//! forward, per query row i:  p = softmax(q_i Kᵀ);  o_i = Σ_j p_j v_j
//! backward, with D_i = dO_i · o_i:
//!   p = softmax(q_i Kᵀ);  ds = p ⊙ (dO_i Vᵀ − D_i);
//!   dq_i = Σ_j ds_j k_j;  dk_j += ds_j q_i;  dv_j += p_j dO_i
//! ```
//!
//! No scale is applied: callers pre-scale `Q` (by `1/√d_k`), and autodiff handles that product.
//! Heads (batch × attention heads) run in parallel on rayon's pool: each head reads only its own
//! slices and writes only its own outputs, and its arithmetic does not depend on the thread it
//! runs on, so the same inputs give the same bits on any number of threads.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ActivationOps, FloatTensorOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    Autodiff, Backend, DType, Dispatch, Flex, Shape, TensorMetadata, backend_extension,
};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

use super::{LayerError, simd};

/// Backends that run [`softmax_attention`]: flex directly, autodiff over it with the backward
/// above.
#[backend_extension(Flex, Autodiff)]
pub trait SoftmaxAttentionBackend: Backend {
    /// `softmax(q kᵀ) v` over the last two dimensions: `q` `[.., N, d_k]`, `k` `[.., M, d_k]`,
    /// `v` `[.., M, d_v]` (same leading dimensions) → `[.., N, d_v]`.
    fn softmax_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

impl SoftmaxAttentionBackend for Flex {
    fn softmax_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        forward_rows(q, k, v)
    }
}

impl<C: CheckpointStrategy> SoftmaxAttentionBackend for Autodiff<Flex, C> {
    fn softmax_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct SoftmaxAttention;

        impl Backward<Flex, 3> for SoftmaxAttention {
            /// `q`, `k`, `v` and the output `O` (all small: no `N × M` tensor is kept).
            type State = (FlexTensor, FlexTensor, FlexTensor, FlexTensor);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [node_q, node_k, node_v] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (q, k, v, output) = ops.state;
                let [dq, dk, dv] = backward_rows(q, k, v, output, grad);
                for (node, grad) in [(node_q, dq), (node_k, dk), (node_v, dv)] {
                    if let Some(node) = node {
                        grads.register::<Flex>(node.id, grad);
                    }
                }
            }
        }

        match SoftmaxAttention
            .prepare::<C>([q.node(), k.node(), v.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (q, k, v) = (q.into_primitive(), k.into_primitive(), v.into_primitive());
                let output = forward_rows(q.clone(), k.clone(), v.clone());
                prep.finish((q, k, v, output.clone()), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward_rows(
                q.into_primitive(),
                k.into_primitive(),
                v.into_primitive(),
            )),
        }
    }
}

/// `softmax(q kᵀ) v` over the last two dimensions of `q` `[.., N, d_k]`, `k` `[.., M, d_k]`,
/// `v` `[.., M, d_v]` (the same leading dimensions), on flex with or without autodiff (the
/// backward is exact, see the module docs). No scale is applied. Other shapes are an error.
pub fn softmax_attention<const D: usize>(
    q: Tensor<D>,
    k: Tensor<D>,
    v: Tensor<D>,
) -> Result<Tensor<D>, LayerError> {
    let (qd, kd, vd) = (q.dims(), k.dims(), v.dims());
    let lead = D.saturating_sub(2);
    if D < 2
        || qd[..lead] != kd[..lead]
        || kd[..lead] != vd[..lead]
        || qd[D - 1] != kd[D - 1]
        || kd[D - 2] != vd[D - 2]
    {
        return Err(LayerError::Shape {
            what: "softmax_attention q, k, v",
            expected: "[.., N, d_k], [.., M, d_k], [.., M, d_v] with the same leading dimensions"
                .into(),
            got: [qd, kd, vd].concat(),
            fix: "q and k need the same width, k and v the same number of rows",
        });
    }
    Ok(Tensor::from_dispatch(<Dispatch as SoftmaxAttentionBackend>::softmax_attention(
        q.into_dispatch(),
        k.into_dispatch(),
        v.into_dispatch(),
    )))
}

/// `[heads, n, d]`: the leading dimensions of `x` merged, and its last two.
fn head_dims(x: &FlexTensor) -> [usize; 3] {
    let shape = x.shape();
    let rank = shape.num_dims();
    let heads = shape.iter().take(rank.saturating_sub(2)).product();
    [heads, shape[rank - 2], shape[rank - 1]]
}

/// `x` as one contiguous buffer (a copy only if it is strided).
fn contiguous(x: &FlexTensor) -> FlexTensor {
    x.to_contiguous()
}

/// Widest head (`d_k`, `d_v`) the row kernels take. They win where gemm does not: FlowNet3d
/// (`d_k` = 16) took 28 / 99 ms per forward / train step at 40 × 40 with them and 72 / 196 ms
/// with whole-matrix gemm; at CorrNet's `d_k` = 128 gemm's AVX-512 micro-kernels win (N = 2000:
/// 1.17 / 3.39 s against 1.34 / 4.28 s with the row kernels). Measured with `cargo bench
/// --bench models`, load average ≈ 3.
const ROW_KERNEL_MAX_WIDTH: usize = 32;

/// Whether the row kernels take these tensors: all f32 (other float types, f64 in the
/// finite-difference tests, take [`dense_forward`] / [`dense_backward`]) and heads at most
/// [`ROW_KERNEL_MAX_WIDTH`] wide.
fn row_kernels_fit(tensors: &[&FlexTensor]) -> bool {
    tensors.iter().all(|t| t.dtype() == DType::F32 && head_dims(t)[2] <= ROW_KERNEL_MAX_WIDTH)
}

/// The same attention with whole `N × M` matrices from flex's own ops, for any float type.
fn dense_forward(q: FlexTensor, k: FlexTensor, v: FlexTensor) -> FlexTensor {
    let rank = q.shape().num_dims();
    let scores = Flex::float_matmul(q, Flex::float_swap_dims(k, rank - 2, rank - 1));
    Flex::float_matmul(Flex::softmax(scores, rank - 1), v)
}

/// The module docs' backward with whole matrices: `P = softmax(Q Kᵀ)`, `D = rowsum(dO ⊙ O)`,
/// `dS = P ⊙ (dO Vᵀ − D)`, `dQ = dS K`, `dK = dSᵀ Q`, `dV = Pᵀ dO`.
fn dense_backward(
    q: FlexTensor,
    k: FlexTensor,
    v: FlexTensor,
    output: FlexTensor,
    grad: FlexTensor,
) -> [FlexTensor; 3] {
    let rank = q.shape().num_dims();
    let t = |x: FlexTensor| Flex::float_swap_dims(x, rank - 2, rank - 1);
    let p = Flex::softmax(Flex::float_matmul(q.clone(), t(k.clone())), rank - 1);
    let row_term = Flex::float_sum_dim(Flex::float_mul(grad.clone(), output), rank - 1);
    let dp = Flex::float_sub(Flex::float_matmul(grad.clone(), t(v)), row_term);
    let ds = Flex::float_mul(p.clone(), dp);
    [
        Flex::float_matmul(ds.clone(), k),
        Flex::float_matmul(t(ds), q),
        Flex::float_matmul(t(p), grad),
    ]
}

/// The per-head transpose `[heads, a, b]` → `[heads, b, a]` of `x`.
fn transposed(x: &[f32], [heads, a, b]: [usize; 3]) -> Vec<f32> {
    let mut t = vec![0f32; x.len()];
    for (xh, th) in
        x.chunks_exact((a * b).max(1)).zip(t.chunks_exact_mut((a * b).max(1))).take(heads)
    {
        for (r, row) in xh.chunks_exact(b.max(1)).enumerate() {
            for (c, &value) in row.iter().enumerate() {
                th[c * a + r] = value;
            }
        }
    }
    t
}

/// A tensor of `shape` holding `values`.
fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The shape of `like` with the last dimension `last`.
fn with_last(like: &FlexTensor, last: usize) -> Shape {
    let mut shape = like.shape();
    let rank = shape.num_dims();
    shape[rank - 1] = last;
    shape
}

fn forward_rows(q: FlexTensor, k: FlexTensor, v: FlexTensor) -> FlexTensor {
    if !row_kernels_fit(&[&q, &k, &v]) {
        return dense_forward(q, k, v);
    }
    let ([heads, n, d], [_, m, _], [_, _, d_v]) = (head_dims(&q), head_dims(&k), head_dims(&v));
    let (q32, k32, v32) = (contiguous(&q), contiguous(&k), contiguous(&v));
    let k_t = transposed(k32.storage::<f32>(), [heads, m, d]);
    let (qs, vs) = (q32.storage::<f32>(), v32.storage::<f32>());
    let mut out = vec![0f32; heads * n * d_v];
    out.par_chunks_mut((n * d_v).max(1)).enumerate().take(heads).for_each_init(
        || vec![0f32; simd::BLOCK_ROWS * m],
        |p, (h, out)| {
            simd::attention_forward(
                &qs[h * n * d..(h + 1) * n * d],
                &k_t[h * d * m..(h + 1) * d * m],
                &vs[h * m * d_v..(h + 1) * m * d_v],
                out,
                p,
            );
        },
    );
    tensor(out, with_last(&q, d_v))
}

/// Gradients `[dq, dk, dv]` of the attention given its inputs, its output and `grad` = dO.
fn backward_rows(
    q: FlexTensor,
    k: FlexTensor,
    v: FlexTensor,
    output: FlexTensor,
    grad: FlexTensor,
) -> [FlexTensor; 3] {
    if !row_kernels_fit(&[&q, &k, &v, &output, &grad]) {
        return dense_backward(q, k, v, output, grad);
    }
    let ([heads, n, d], [_, m, _], [_, _, d_v]) = (head_dims(&q), head_dims(&k), head_dims(&v));
    let [q32, k32, v32, o32, g32] = [&q, &k, &v, &output, &grad].map(contiguous);
    let (qs, ks, gs) = (q32.storage::<f32>(), k32.storage::<f32>(), g32.storage::<f32>());
    let k_t = transposed(ks, [heads, m, d]);
    let v_t = transposed(v32.storage::<f32>(), [heads, m, d_v]);
    // D_i = dO_i · O_i, the softmax backward's per-row term.
    let row_terms: Vec<f32> = gs
        .chunks_exact(d_v.max(1))
        .zip(o32.storage::<f32>().chunks_exact(d_v.max(1)))
        .map(|(g, o)| g.iter().zip(o).fold(0.0, |sum, (g, o)| sum + g * o))
        .collect();
    let (mut dq, mut dk_t, mut dv_t) =
        (vec![0f32; heads * n * d], vec![0f32; heads * d * m], vec![0f32; heads * d_v * m]);
    let scratch = simd::BLOCK_ROWS * m;
    dq.par_chunks_mut((n * d).max(1))
        .zip(dk_t.par_chunks_mut((d * m).max(1)))
        .zip(dv_t.par_chunks_mut((d_v * m).max(1)))
        .enumerate()
        .take(heads)
        .for_each_init(
            || (vec![0f32; scratch], vec![0f32; scratch]),
            |(p, ds), (h, ((dq, dk_t), dv_t))| {
                let head = simd::HeadBackward {
                    q: &qs[h * n * d..(h + 1) * n * d],
                    k: &ks[h * m * d..(h + 1) * m * d],
                    k_t: &k_t[h * d * m..(h + 1) * d * m],
                    v_t: &v_t[h * d_v * m..(h + 1) * d_v * m],
                    grad: &gs[h * n * d_v..(h + 1) * n * d_v],
                    row_term: &row_terms[h * n..(h + 1) * n],
                };
                simd::attention_backward(&head, dq, dk_t, dv_t, p, ds);
            },
        );
    let dk = transposed(&dk_t, [heads, d, m]);
    let dv = transposed(&dv_t, [heads, d_v, m]);
    [tensor(dq, q.shape()), tensor(dk, k.shape()), tensor(dv, v.shape())]
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor, TensorData};

    use super::softmax_attention;

    /// Forward output and the gradients of q, k, v, computed on a rayon pool of `threads`.
    fn run_on(threads: usize) -> [Vec<f32>; 4] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let device = Device::default().autodiff();
            // 3 batch × heads slices, 9 queries (two blocks of four and a remainder), 37 keys.
            let values = |len: usize, salt: f32| -> Vec<f32> {
                (0..len).map(|i| (i as f32 * 0.731 + salt).sin()).collect()
            };
            let tensor = |dims: [usize; 3], salt: f32| {
                let data = TensorData::new(values(dims.iter().product(), salt), dims);
                Tensor::<3>::from_data(data, &device).require_grad()
            };
            let (q, k, v) =
                (tensor([3, 9, 16], 0.1), tensor([3, 37, 16], 0.2), tensor([3, 37, 16], 0.3));
            let out = softmax_attention(q.clone(), k.clone(), v.clone()).unwrap();
            let weights = Tensor::<3>::from_data(
                TensorData::new(values(3 * 9 * 16, 0.4), [3, 9, 16]),
                &device,
            );
            let grads = (out.clone() * weights).sum().backward();
            let read = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
            [
                read(out),
                read(q.grad(&grads).unwrap()),
                read(k.grad(&grads).unwrap()),
                read(v.grad(&grads).unwrap()),
            ]
        })
    }

    #[test]
    fn any_number_of_threads_gives_the_same_bits() {
        let serial = run_on(1);
        assert!(serial.iter().all(|v| v.iter().all(|x| x.is_finite())));
        assert!(serial[1].iter().any(|&x| x != 0.0), "q's gradient should not vanish");
        assert_eq!(serial, run_on(2));
        assert_eq!(serial, run_on(3));
    }
}
