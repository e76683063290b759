//! GATConv's edge softmax and aggregation as one op with a hand-written backward.
//!
//! Why: written with tensor ops (gather the node terms per edge, scatter-max, `exp`,
//! scatter-add, gather, divide, gather the messages, multiply, scatter-add) one GATConv layer is
//! ~12 passes over `[E, H]` and `[E, H·C]` tensors, and the two layers were 28 % of FlowNet3d's
//! forward, more than everything else outside its attention. Here each target node's incoming
//! edges are visited once, in a compressed (CSR) index built with the graph:
//!
//! ```text
//! per target i and head h, over i's incoming edges j → i (the edge list's order kept):
//!   e_j = LeakyReLU(a_src[j] + a_dst[i]);  w_j = exp(e_j − max_j e_j);  α_j = w_j / Σ w
//!   out[i] = Σ_j α_j x'[j]
//! backward, with G = dout[i]:
//!   dα_j = G · x'[j];  dx'[j] += α_j G;  de_j = α_j (dα_j − Σ_k α_k dα_k)
//!   da_src[j] += LeakyReLU'(·) de_j;  da_dst[i] += LeakyReLU'(·) de_j
//! ```
//!
//! The forward does the tensor-op formulation's IEEE operations in its order (libm `exp`,
//! products rounded before they are summed, sums in edge order from zero), so it gives the same
//! bits (`gat` tests check it against that formulation). The max only shifts the softmax and
//! cancels exactly, so it has no gradient (as in PyG).

use std::borrow::Cow;
use std::ops::{Add, Div, Mul, Sub};
use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, DType, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

/// A graph's edges grouped by target node (CSR), each target's in the edge list's order: what
/// the fused op walks. Built once with [`super::GraphEdges`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IncomingEdges {
    /// `offsets[i]..offsets[i + 1]` are node `i`'s incoming edges in `sources`.
    offsets: Vec<usize>,
    /// Source node of each edge, grouped by target.
    sources: Vec<u32>,
}

impl IncomingEdges {
    /// Groups the edges `sources[e] → targets[e]` (indices already checked `< num_nodes`) by
    /// target with a stable counting sort.
    pub(crate) fn new(num_nodes: usize, sources: &[i64], targets: &[i64]) -> Self {
        let mut offsets = vec![0usize; num_nodes + 1];
        for &t in targets {
            offsets[t as usize + 1] += 1;
        }
        for i in 0..num_nodes {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        let mut grouped = vec![0u32; sources.len()];
        for (&s, &t) in sources.iter().zip(targets) {
            grouped[fill[t as usize]] = s as u32;
            fill[t as usize] += 1;
        }
        Self { offsets, sources: grouped }
    }

    fn num_nodes(&self) -> usize {
        self.offsets.len() - 1
    }

    fn of(&self, target: usize) -> &[u32] {
        &self.sources[self.offsets[target]..self.offsets[target + 1]]
    }

    /// Number of edges arriving at each node.
    pub(crate) fn counts(&self) -> impl Iterator<Item = usize> + '_ {
        self.offsets.windows(2).map(|w| w[1] - w[0])
    }
}

/// Backends that run [`graph_attention`]: flex directly, autodiff over it with the backward
/// above.
#[backend_extension(Flex, Autodiff)]
pub trait GraphAttentionBackend: Backend {
    /// GATConv's aggregation: `projected` `[N, H·C]`, `alpha_src`, `alpha_dst` `[N, H]` → `[N, H·C]`.
    fn graph_attention(
        projected: FloatTensor<Self>,
        alpha_src: FloatTensor<Self>,
        alpha_dst: FloatTensor<Self>,
        incoming: Arc<IncomingEdges>,
        negative_slope: f64,
    ) -> FloatTensor<Self>;
}

impl GraphAttentionBackend for Flex {
    fn graph_attention(
        projected: FloatTensor<Self>,
        alpha_src: FloatTensor<Self>,
        alpha_dst: FloatTensor<Self>,
        incoming: Arc<IncomingEdges>,
        negative_slope: f64,
    ) -> FloatTensor<Self> {
        forward(&projected, &alpha_src, &alpha_dst, &incoming, negative_slope)
    }
}

impl<C: CheckpointStrategy> GraphAttentionBackend for Autodiff<Flex, C> {
    fn graph_attention(
        projected: FloatTensor<Self>,
        alpha_src: FloatTensor<Self>,
        alpha_dst: FloatTensor<Self>,
        incoming: Arc<IncomingEdges>,
        negative_slope: f64,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct GraphAttention {
            incoming: Arc<IncomingEdges>,
            negative_slope: f64,
        }

        impl Backward<Flex, 3> for GraphAttention {
            /// The three inputs (`[N, H·C]` and two `[N, H]`: nothing per edge is kept).
            type State = (FlexTensor, FlexTensor, FlexTensor);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_src, node_dst] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (x, a_src, a_dst) = ops.state;
                let [dx, d_src, d_dst] =
                    backward(&x, &a_src, &a_dst, &grad, &self.incoming, self.negative_slope);
                for (node, grad) in [(node_x, dx), (node_src, d_src), (node_dst, d_dst)] {
                    if let Some(node) = node {
                        grads.register::<Flex>(node.id, grad);
                    }
                }
            }
        }

        let op = GraphAttention { incoming: incoming.clone(), negative_slope };
        match op
            .prepare::<C>([projected.node(), alpha_src.node(), alpha_dst.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (x, a_src, a_dst) = (
                    projected.into_primitive(),
                    alpha_src.into_primitive(),
                    alpha_dst.into_primitive(),
                );
                let output = forward(&x, &a_src, &a_dst, &incoming, negative_slope);
                prep.finish((x, a_src, a_dst), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(
                &projected.into_primitive(),
                &alpha_src.into_primitive(),
                &alpha_dst.into_primitive(),
                &incoming,
                negative_slope,
            )),
        }
    }
}

/// GATConv's aggregation `[N, H·C]` of `projected` `[N, H·C]` (`x' = W x`) with the per-node
/// attention terms `alpha_src`, `alpha_dst` `[N, H]`, over `incoming` (see the module docs).
/// Callers check the shapes.
pub(crate) fn graph_attention(
    projected: Tensor<2>,
    alpha_src: Tensor<2>,
    alpha_dst: Tensor<2>,
    incoming: &Arc<IncomingEdges>,
    negative_slope: f64,
) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as GraphAttentionBackend>::graph_attention(
        projected.into_dispatch(),
        alpha_src.into_dispatch(),
        alpha_dst.into_dispatch(),
        incoming.clone(),
        negative_slope,
    ))
}

/// The forward on flex tensors: f64 in f64, every other type in f32 (returned in its type).
fn forward(
    x: &FlexTensor,
    a_src: &FlexTensor,
    a_dst: &FlexTensor,
    incoming: &IncomingEdges,
    slope: f64,
) -> FlexTensor {
    fn run<T: Real>(
        [x, a_src, a_dst]: [&FlexTensor; 3],
        incoming: &IncomingEdges,
        slope: f64,
        dtype: DType,
    ) -> FlexTensor {
        let [xc, sc, dc] = [x, a_src, a_dst].map(FlexTensor::to_contiguous);
        let (x_values, src, dst) = (T::values(&xc), T::values(&sc), T::values(&dc));
        let op = Operands { x: &x_values, a_src: &src, a_dst: &dst, incoming, slope };
        make(T::forward(&op), x.shape(), dtype)
    }
    match x.dtype() {
        DType::F64 => run::<f64>([x, a_src, a_dst], incoming, slope, DType::F64),
        dtype => run::<f32>([x, a_src, a_dst], incoming, slope, dtype),
    }
}

/// The backward on flex tensors: `[dx, da_src, da_dst]` given `grad` = dout.
fn backward(
    x: &FlexTensor,
    a_src: &FlexTensor,
    a_dst: &FlexTensor,
    grad: &FlexTensor,
    incoming: &IncomingEdges,
    slope: f64,
) -> [FlexTensor; 3] {
    fn run<T: Real>(
        [x, a_src, a_dst, grad]: [&FlexTensor; 4],
        incoming: &IncomingEdges,
        slope: f64,
        dtype: DType,
    ) -> [FlexTensor; 3] {
        let [xc, sc, dc, gc] = [x, a_src, a_dst, grad].map(FlexTensor::to_contiguous);
        let (x_values, src, dst) = (T::values(&xc), T::values(&sc), T::values(&dc));
        let op = Operands { x: &x_values, a_src: &src, a_dst: &dst, incoming, slope };
        let [dx, d_src, d_dst] = T::backward(&op, &T::values(&gc));
        [
            make(dx, x.shape(), dtype),
            make(d_src, a_src.shape(), dtype),
            make(d_dst, a_dst.shape(), dtype),
        ]
    }
    let inputs = [x, a_src, a_dst, grad];
    match x.dtype() {
        DType::F64 => run::<f64>(inputs, incoming, slope, DType::F64),
        dtype => run::<f32>(inputs, incoming, slope, dtype),
    }
}

/// A flex tensor of `shape` and `dtype` holding `values`.
fn make<T: Real>(values: Vec<T>, shape: burn::backend::Shape, dtype: DType) -> FlexTensor {
    let data = TensorData::new(values, shape);
    let data = if data.dtype() == dtype { data } else { data.convert_dtype(dtype) };
    FlexTensor::from_data(data)
}

/// The float types the kernels run in: f32 (training and inference) and f64 (the
/// finite-difference tests).
trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + burn::tensor::Element
{
    const ZERO: Self;
    /// The scatter-max's start (`MIN` in the tensor-op formulation).
    const LOWEST: Self;
    fn exp(self) -> Self;
    fn from_f64(x: f64) -> Self;
    /// The values of the contiguous `x` in row-major order: borrowed when it holds `Self`,
    /// converted otherwise.
    fn values(x: &FlexTensor) -> Cow<'_, [Self]>;
    /// [`forward_kernel`] in this type.
    fn forward(op: &Operands<'_, Self>) -> Vec<Self>;
    /// [`backward_kernel`] in this type.
    fn backward(op: &Operands<'_, Self>, grad: &[Self]) -> [Vec<Self>; 3];
}

/// `impl Real` for a float type: its dtype and the kernels it runs (f32 takes the
/// instruction-set dispatched versions).
macro_rules! impl_real {
    ($t:ident, $dtype:ident, $forward:ident, $backward:ident) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const LOWEST: Self = $t::MIN;
            fn exp(self) -> Self {
                $t::exp(self)
            }
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            fn values(x: &FlexTensor) -> Cow<'_, [Self]> {
                if x.dtype() == DType::$dtype {
                    Cow::Borrowed(x.storage::<$t>())
                } else {
                    Cow::Owned(x.clone().into_data().iter::<$t>().collect())
                }
            }
            fn forward(op: &Operands<'_, Self>) -> Vec<Self> {
                $forward(op)
            }
            fn backward(op: &Operands<'_, Self>, grad: &[Self]) -> [Vec<Self>; 3] {
                $backward(op, grad)
            }
        }
    };
}

impl_real!(f32, F32, forward_f32, backward_f32);
impl_real!(f64, F64, forward_kernel, backward_kernel);

/// The inputs of one layer's kernels: `x` `[N, H·C]`, `a_src`, `a_dst` `[N, H]` (row-major),
/// the graph and the LeakyReLU slope.
#[derive(Clone, Copy)]
pub(crate) struct Operands<'a, T> {
    x: &'a [T],
    a_src: &'a [T],
    a_dst: &'a [T],
    incoming: &'a IncomingEdges,
    slope: f64,
}

/// Scratch of one target's edge softmax, reused across targets.
#[derive(Default)]
struct EdgeSoftmax<T> {
    /// Pre-activations `a_src[j] + a_dst[i]`, `[edges, H]`.
    pre: Vec<T>,
    /// Attention `α`, `[edges, H]`.
    alpha: Vec<T>,
    /// Per head: the max logit and the softmax denominator.
    shifts: Vec<T>,
    sums: Vec<T>,
}

impl<T: Real> EdgeSoftmax<T> {
    /// The softmax over target `i`'s incoming `edges` for every head, into `pre` and `alpha`.
    /// Each head's max and sum run over the edges in order, as the tensor-op formulation's
    /// scatters do.
    #[inline(always)]
    fn compute(&mut self, edges: &[u32], a_src: &[T], a_dst_i: &[T], slope: T) {
        let heads = a_dst_i.len();
        let len = edges.len() * heads;
        self.pre.clear();
        self.pre.resize(len, T::ZERO);
        self.alpha.clear();
        self.alpha.resize(len, T::ZERO);
        self.shifts.clear();
        self.shifts.resize(heads, T::LOWEST);
        self.sums.clear();
        self.sums.resize(heads, T::ZERO);
        let rows =
            self.pre.chunks_exact_mut(heads.max(1)).zip(self.alpha.chunks_exact_mut(heads.max(1)));
        for (&j, (pre, logits)) in edges.iter().zip(rows) {
            let src = &a_src[j as usize * heads..][..heads];
            for ((((&a, &b), shift), p), l) in
                src.iter().zip(a_dst_i).zip(&mut self.shifts).zip(pre).zip(logits)
            {
                let s = a + b;
                let e = if s >= T::ZERO { s } else { slope * s };
                *p = s;
                *l = e;
                if e > *shift {
                    *shift = e;
                }
            }
        }
        for row in self.alpha.chunks_exact_mut(heads.max(1)) {
            for ((w, &shift), sum) in row.iter_mut().zip(&self.shifts).zip(&mut self.sums) {
                *w = (*w - shift).exp();
                *sum = *sum + *w;
            }
        }
        for row in self.alpha.chunks_exact_mut(heads.max(1)) {
            for (w, &sum) in row.iter_mut().zip(&self.sums) {
                *w = *w / sum;
            }
        }
    }
}

clothcorr_io::dispatched!(
    /// [`forward_kernel`] in f32, vectorised for the CPU's widest instruction set.
    fn forward_f32(op: &Operands<'_, f32>) -> Vec<f32> => forward_kernel
);

clothcorr_io::dispatched!(
    /// [`backward_kernel`] in f32, vectorised for the CPU's widest instruction set.
    fn backward_f32(op: &Operands<'_, f32>, grad: &[f32]) -> [Vec<f32>; 3] => backward_kernel
);

/// `out` `[N, H·C]` from `x` `[N, H·C]`, `a_src`, `a_dst` `[N, H]` (`H` = `a_src.len() / N`).
#[inline(always)]
fn forward_kernel<T: Real>(op: &Operands<'_, T>) -> Vec<T> {
    let Operands { x, a_src, a_dst, incoming, slope } = *op;
    let n = incoming.num_nodes();
    let width = x.len() / n.max(1);
    let heads = (a_src.len() / n.max(1)).max(1);
    let c = (width / heads).max(1);
    let slope = T::from_f64(slope);
    let mut out = vec![T::ZERO; n * width];
    let mut softmax = EdgeSoftmax::default();
    for (i, out_i) in out.chunks_exact_mut(width.max(1)).enumerate().take(n) {
        let edges = incoming.of(i);
        softmax.compute(edges, a_src, &a_dst[i * heads..(i + 1) * heads], slope);
        for (h, out_ih) in out_i.chunks_exact_mut(c).enumerate() {
            let alpha = softmax.alpha.iter().skip(h).step_by(heads);
            let rows = edges.iter().map(|&j| &x[j as usize * width + h * c..][..c]);
            match c {
                16 => accumulate::<T, 16>(out_ih, rows, alpha),
                32 => accumulate::<T, 32>(out_ih, rows, alpha),
                _ => {
                    for (xj, &a) in rows.zip(alpha) {
                        for (o, &v) in out_ih.iter_mut().zip(xj) {
                            *o = *o + v * a;
                        }
                    }
                }
            }
        }
    }
    out
}

/// `out = Σ_k α_k x_k` (from zero, in order) over the `C`-channel `rows` of one head, summed in
/// registers (`C` fixed, so LLVM keeps the sum in vector registers and writes it once).
#[inline(always)]
fn accumulate<'a, T: Real + 'a, const C: usize>(
    out: &mut [T],
    rows: impl Iterator<Item = &'a [T]>,
    alpha: impl Iterator<Item = &'a T>,
) {
    let mut sum = [T::ZERO; C];
    for (xj, &a) in rows.zip(alpha) {
        let Ok(xj) = <&[T; C]>::try_from(xj) else { continue };
        for (s, &v) in sum.iter_mut().zip(xj) {
            *s = *s + v * a;
        }
    }
    out.copy_from_slice(&sum);
}

/// `[dx, da_src, da_dst]` of [`forward_kernel`] given `grad` = dout `[N, H·C]`.
#[inline(always)]
fn backward_kernel<T: Real>(op: &Operands<'_, T>, grad: &[T]) -> [Vec<T>; 3] {
    let Operands { x, a_src, a_dst, incoming, slope } = *op;
    let n = incoming.num_nodes();
    let width = x.len() / n.max(1);
    let heads = (a_src.len() / n.max(1)).max(1);
    let c = (width / heads).max(1);
    let slope = T::from_f64(slope);
    let mut dx = vec![T::ZERO; x.len()];
    let (mut d_src, mut d_dst) = (vec![T::ZERO; a_src.len()], vec![T::ZERO; a_dst.len()]);
    let mut softmax = EdgeSoftmax::default();
    let (mut d_alpha, mut weighted) = (Vec::new(), vec![T::ZERO; heads]);
    for i in 0..n {
        let edges = incoming.of(i);
        softmax.compute(edges, a_src, &a_dst[i * heads..(i + 1) * heads], slope);
        let g = &grad[i * width..][..width];
        d_alpha.clear();
        weighted.fill(T::ZERO);
        for (&j, alpha) in edges.iter().zip(softmax.alpha.chunks_exact(heads)) {
            let xj = &x[j as usize * width..][..width];
            let dxj = &mut dx[j as usize * width..][..width];
            let heads_of = g.chunks_exact(c).zip(xj.chunks_exact(c)).zip(dxj.chunks_exact_mut(c));
            for ((((g, xj), dxj), &a), sum) in heads_of.zip(alpha).zip(&mut weighted) {
                let da = g.iter().zip(xj).fold(T::ZERO, |sum, (&g, &v)| sum + g * v);
                d_alpha.push(da);
                *sum = *sum + a * da;
                for (d, &g) in dxj.iter_mut().zip(g) {
                    *d = *d + a * g;
                }
            }
        }
        let per_edge = edges.iter().zip(softmax.alpha.chunks_exact(heads));
        for ((&j, alpha), (da, pre)) in
            per_edge.zip(d_alpha.chunks_exact(heads).zip(softmax.pre.chunks_exact(heads)))
        {
            for h in 0..heads {
                let de = alpha[h] * (da[h] - weighted[h]);
                let ds = if pre[h] >= T::ZERO { de } else { slope * de };
                d_src[j as usize * heads + h] = d_src[j as usize * heads + h] + ds;
                d_dst[i * heads + h] = d_dst[i * heads + h] + ds;
            }
        }
    }
    [dx, d_src, d_dst]
}
