//! Softmax attention `O = softmax(Q Kᵀ) V` as one op with a hand-written backward, computed in
//! blocks of query rows so that the `N × M` score matrix is never materialised.
//!
//! Why: on burn flex the dense attention was > 95 % of FlowNet3d's time. Written with tensor ops
//! under autodiff it stores the full `[B, H, N, M]` scores and probabilities (41 MB each at
//! 4 × 1600²) and its backward makes several more passes over them through memory. Here each
//! block of rows (a few hundred KiB of scores) is computed, used and dropped while it is in
//! cache; the backward recomputes the block's probabilities instead of storing them
//! (FlashAttention's trade: one more `Q Kᵀ` product for no `N × M` memory traffic).
//!
//! ```text
//! forward, per block of rows:  P = softmax(Q_r Kᵀ);  O_r = P V
//! backward, with D_i = Σ_c dO_ic O_ic (one number per query row):
//!   P = softmax(Q_r Kᵀ);  dS = P ⊙ (dO_r Vᵀ − D_r);
//!   dQ_r = dS K;  dK += dSᵀ Q_r;  dV += Pᵀ dO_r
//! ```
//!
//! `dO Vᵀ − D` is one product of the augmented `[dO, −D]` and `[V, 1]`, which saves a broadcast
//! pass over the block. No scale is applied: callers pre-scale `Q` (by `1/√d_k`), and autodiff
//! handles that multiplication.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ActivationOps, FloatTensorOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    Autodiff, Backend, DType, Dispatch, Flex, Slice, TensorMetadata, backend_extension,
};
use burn::tensor::Tensor;

/// Score entries per block of query rows (all batches and heads together): 64 Ki f32 = 256 KiB,
/// which stays in L2 together with the block's other operands.
const BLOCK_SCORES: usize = 1 << 16;
/// Fewest query rows per block, so that each matrix product still fills gemm's micro-kernels.
const MIN_BLOCK_ROWS: usize = 16;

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
        forward_blocks(q, k, v)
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
                let [dq, dk, dv] = backward_blocks(q, k, v, output, grad);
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
                let output = forward_blocks(q.clone(), k.clone(), v.clone());
                prep.finish((q, k, v, output.clone()), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward_blocks(
                q.into_primitive(),
                k.into_primitive(),
                v.into_primitive(),
            )),
        }
    }
}

/// `softmax(q kᵀ) v` over the last two dimensions of `q` `[.., N, d_k]`, `k` `[.., M, d_k]`,
/// `v` `[.., M, d_v]`, on flex with or without autodiff (the backward is exact, see the module
/// docs). No scale is applied.
pub fn softmax_attention<const D: usize>(q: Tensor<D>, k: Tensor<D>, v: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as SoftmaxAttentionBackend>::softmax_attention(
        q.into_dispatch(),
        k.into_dispatch(),
        v.into_dispatch(),
    ))
}

/// Query-row blocks `[start, end)` covering `0..n`, each about [`BLOCK_SCORES`] scores over the
/// `batch` leading matrices and `m` keys.
fn row_blocks(batch: usize, n: usize, m: usize) -> Vec<(usize, usize)> {
    if n == 0 {
        return vec![(0, 0)];
    }
    let rows = (BLOCK_SCORES / (batch * m).max(1)).max(MIN_BLOCK_ROWS).min(n);
    (0..n).step_by(rows).map(|start| (start, (start + rows).min(n))).collect()
}

/// Rows `start..end` of the second-to-last dimension (a strided view on flex, no copy).
fn rows_of(x: &FlexTensor, (start, end): (usize, usize)) -> FlexTensor {
    let rank = x.shape().num_dims();
    let mut slices = vec![Slice::full(); rank];
    slices[rank - 2] = Slice::new(start as isize, Some(end as isize), 1);
    Flex::float_slice(x.clone(), &slices)
}

/// Leading (batch × heads) size, query rows and key rows.
fn sizes(q: &FlexTensor, k: &FlexTensor) -> (usize, usize, usize) {
    let q_shape = q.shape();
    let rank = q_shape.num_dims();
    let batch = q_shape.iter().take(rank - 2).product();
    (batch, q_shape[rank - 2], k.shape()[rank - 2])
}

/// Runs `block` on each row block and concatenates the results along the rows.
fn per_block(
    blocks: &[(usize, usize)],
    rank: usize,
    mut block: impl FnMut((usize, usize)) -> FlexTensor,
) -> FlexTensor {
    let mut parts: Vec<_> = blocks.iter().map(|&rows| block(rows)).collect();
    if parts.len() == 1 { parts.remove(0) } else { Flex::float_cat(parts, rank - 2) }
}

fn forward_blocks(q: FlexTensor, k: FlexTensor, v: FlexTensor) -> FlexTensor {
    let rank = q.shape().num_dims();
    let (batch, n, m) = sizes(&q, &k);
    let k_t = Flex::float_swap_dims(k, rank - 2, rank - 1);
    let blocks = row_blocks(batch, n, m);
    per_block(&blocks, rank, |r| {
        let p = softmax_rows(Flex::float_matmul(rows_of(&q, r), k_t.clone()));
        Flex::float_matmul(p, v.clone())
    })
}

/// Gradients `[dq, dk, dv]` of the attention given its inputs, its output and `grad` = dO.
fn backward_blocks(
    q: FlexTensor,
    k: FlexTensor,
    v: FlexTensor,
    output: FlexTensor,
    grad: FlexTensor,
) -> [FlexTensor; 3] {
    let rank = q.shape().num_dims();
    let last = rank - 1;
    let (batch, n, m) = sizes(&q, &k);
    let d_v = v.shape()[last];
    // D_i = Σ_c dO_ic O_ic, the softmax backward's per-row term, folded into one product.
    let row_term = Flex::float_sum_dim(Flex::float_mul(grad.clone(), output), last);
    let grad_aug = Flex::float_cat(vec![grad, Flex::float_neg(row_term)], last); // [.., N, d_v + 1]
    let mut ones_shape = v.shape();
    ones_shape[last] = 1;
    let ones = Flex::float_ones(ones_shape, &v.device(), v.dtype().into());
    let v_aug_t = Flex::float_swap_dims(Flex::float_cat(vec![v, ones], last), rank - 2, last);
    let k_t = Flex::float_swap_dims(k.clone(), rank - 2, last);
    let mut dk: Option<FlexTensor> = None;
    let mut dv_aug: Option<FlexTensor> = None;
    let accumulate = |sum: &mut Option<FlexTensor>, term: FlexTensor| {
        *sum = Some(match sum.take() {
            Some(sum) => Flex::float_add(sum, term),
            None => term,
        });
    };
    let blocks = row_blocks(batch, n, m);
    let dq = per_block(&blocks, rank, |r| {
        let q_r = rows_of(&q, r);
        let grad_r = rows_of(&grad_aug, r);
        let p = softmax_rows(Flex::float_matmul(q_r.clone(), k_t.clone()));
        let ds = mul_in_place(Flex::float_matmul(grad_r.clone(), v_aug_t.clone()), &p);
        let t = |x: FlexTensor| Flex::float_swap_dims(x, rank - 2, last);
        accumulate(&mut dv_aug, Flex::float_matmul(t(p), grad_r));
        accumulate(&mut dk, Flex::float_matmul(t(ds.clone()), q_r));
        Flex::float_matmul(ds, k.clone())
    });
    let (Some(dk), Some(dv_aug)) = (dk, dv_aug) else {
        unreachable!("row_blocks yields at least one block");
    };
    let mut keep = vec![Slice::full(); rank];
    keep[last] = Slice::new(0, Some(d_v as isize), 1);
    [dq, dk, Flex::float_slice(dv_aug, &keep)]
}

/// Softmax over the last dimension of `x`, in place when `x` is an unshared f32 buffer (a fresh
/// product is), with a vectorised `exp`: flex's own softmax calls scalar libm `expf`, which was
/// a quarter of FlowNet3d's time.
fn softmax_rows(x: FlexTensor) -> FlexTensor {
    let rank = x.shape().num_dims();
    if x.dtype() != DType::F32 {
        return Flex::softmax(x, rank - 1);
    }
    let row_len = x.shape()[rank - 1];
    let mut x =
        if x.is_contiguous() && x.layout().start_offset() == 0 { x } else { x.to_contiguous() };
    if row_len > 0 {
        let len = x.shape().num_elements();
        super::simd::softmax_rows_in_place(&mut x.storage_mut::<f32>()[..len], row_len);
    }
    x
}

/// `a ⊙ b` written into `a` (a fresh product); both f32 and of one shape.
fn mul_in_place(a: FlexTensor, b: &FlexTensor) -> FlexTensor {
    let contiguous = |t: &FlexTensor| t.is_contiguous() && t.layout().start_offset() == 0;
    if a.dtype() != DType::F32 || b.dtype() != DType::F32 || !contiguous(&a) || !contiguous(b) {
        return Flex::float_mul(a, b.clone());
    }
    let len = a.shape().num_elements();
    let mut a = a;
    super::simd::mul_in_place(&mut a.storage_mut::<f32>()[..len], &b.storage::<f32>()[..len]);
    a
}
