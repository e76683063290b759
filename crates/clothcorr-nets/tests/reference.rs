//! The layers against the real thing: PyTorch / PyG outputs and gradients written by
//! `scripts/reference/make_fixtures.py` (weights, inputs, outputs, and the gradients of the
//! scalar loss `L = Σ_k sum(out_k ⊙ R_k)` with fixed random `R_k`) must be matched to 1e-4
//! relative (max |rust − torch| / max |torch| per tensor).

use std::collections::HashMap;
use std::path::PathBuf;

use burn::module::{Module, Param};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Gradients;
use burn::tensor::{Device, Int, Tensor, TensorData};
use clothcorr_nets::layers::*;
use safetensors::{Dtype, SafeTensors};

const RELATIVE_TOLERANCE: f32 = 1e-4;

fn fixture_path(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("fixtures").join(file)
}

/// One case's `<name>.data.safetensors`: floats and int64 indices by name.
struct Fixture {
    name: String,
    floats: HashMap<String, (Vec<usize>, Vec<f32>)>,
    ints: HashMap<String, (Vec<usize>, Vec<i64>)>,
}

impl Fixture {
    fn load(name: &str) -> Self {
        let bytes = std::fs::read(fixture_path(&format!("{name}.data.safetensors")))
            .unwrap_or_else(|e| {
                panic!("fixture {name}: {e}; run scripts/reference/make_fixtures.py")
            });
        let tensors = SafeTensors::deserialize(&bytes).unwrap();
        let mut floats = HashMap::new();
        let mut ints = HashMap::new();
        for (key, view) in tensors.tensors() {
            let shape = view.shape().to_vec();
            match view.dtype() {
                Dtype::F32 => {
                    let values = view
                        .data()
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                        .collect();
                    floats.insert(key, (shape, values));
                }
                Dtype::I64 => {
                    let values = view
                        .data()
                        .chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                        .collect();
                    ints.insert(key, (shape, values));
                }
                other => panic!("{name}/{key}: unexpected dtype {other:?}"),
            }
        }
        Self { name: name.to_string(), floats, ints }
    }

    fn tensor<const D: usize>(&self, key: &str, device: &Device) -> Tensor<D> {
        let (shape, values) =
            self.floats.get(key).unwrap_or_else(|| panic!("{}: no tensor {key}", self.name));
        Tensor::from_data(TensorData::new(values.clone(), shape.clone()), device)
    }

    fn indices(&self, key: &str) -> (Vec<usize>, Vec<usize>) {
        let (shape, values) =
            self.ints.get(key).unwrap_or_else(|| panic!("{}: no index array {key}", self.name));
        (shape.clone(), values.iter().map(|&v| v as usize).collect())
    }

    fn pairs(&self, key: &str) -> Vec<[usize; 2]> {
        let (_, flat) = self.indices(key);
        flat.chunks_exact(2).map(|p| [p[0], p[1]]).collect()
    }

    /// Asserts `actual` equals the fixture's `key` to the relative tolerance.
    fn assert_close<const D: usize>(&self, key: &str, actual: Tensor<D>) {
        let (shape, expected) =
            self.floats.get(key).unwrap_or_else(|| panic!("{}: no tensor {key}", self.name));
        assert_eq!(&actual.dims().to_vec(), shape, "{}: shape of {key}", self.name);
        let actual: Vec<f32> = actual.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let error = actual.iter().zip(expected).fold(0.0f32, |m, (a, e)| m.max((a - e).abs()));
        assert!(scale > 0.0, "{}: {key} is all zeros, a useless check", self.name);
        assert!(
            error <= RELATIVE_TOLERANCE * scale,
            "{}: {key} differs by {error:e} (scale {scale:e}, relative {:e})",
            self.name,
            error / scale
        );
    }

    /// The scalar loss Σ sum(out ⊙ R) over the named outputs (flattened, any rank).
    fn loss(&self, outputs: Vec<(&str, Tensor<1>)>, device: &Device) -> Tensor<1> {
        outputs
            .into_iter()
            .map(|(key, out)| {
                let (_, values) = &self.floats[&format!("loss_weights.{key}")];
                let weights: Tensor<1> =
                    Tensor::from_data(TensorData::new(values.clone(), [values.len()]), device);
                (out * weights).sum()
            })
            .reduce(|a, b| a + b)
            .expect("at least one output")
    }

    fn assert_grad<const D: usize>(&self, key: &str, param: &Param<Tensor<D>>, grads: &Gradients) {
        let grad = param
            .val()
            .grad(grads)
            .unwrap_or_else(|| panic!("{}: no gradient for {key}", self.name));
        self.assert_close(&format!("grad.{key}"), grad);
    }
}

fn load_weights<M: ModuleSnapshot>(module: &mut M, name: &str) {
    let mut store =
        SafetensorsStore::from_file(fixture_path(&format!("{name}.weights.safetensors")));
    let result = module.load_from(&mut store).expect("weights load");
    assert!(
        result.errors.is_empty() && result.missing.is_empty() && result.unused.is_empty(),
        "{name}: weights did not map one to one: {result:?}"
    );
}

fn training_device() -> Device {
    Device::flex().autodiff()
}

#[test]
fn mlp_matches_pyg_mlp_in_training_and_eval() {
    let device = training_device();
    let fx = Fixture::load("mlp");
    let mut mlp = MlpConfig::new(vec![5, 16, 16, 8]).init(&device).unwrap();
    load_weights(&mut mlp, "mlp");

    // Eval first: the saved running statistics are those after torch's one training pass.
    let eval = mlp.valid();
    let x_eval: Tensor<2> = fx.tensor("input.x", &Device::flex());
    fx.assert_close("output.eval", eval.forward(x_eval).unwrap());

    let x: Tensor<2> = fx.tensor::<2>("input.x", &device).require_grad();
    let y = mlp.forward(x.clone()).unwrap();
    fx.assert_close("output.train", y.clone());
    let grads = fx.loss(vec![("train", flat(y))], &device).backward();
    fx.assert_close("grad_input.x", x.grad(&grads).unwrap());
    for l in 0..3 {
        fx.assert_grad(&format!("lins.{l}.weight"), &mlp.lins[l].weight, &grads);
    }
    // A bias followed by batch norm has an exactly zero gradient (the norm removes the mean):
    // both sides hold rounding noise there, so check it is noise and compare the last one.
    for l in 0..2 {
        assert_negligible_grad(mlp.lins[l].bias.as_ref().unwrap(), &mlp.lins[l].weight, &grads);
    }
    fx.assert_grad("lins.2.bias", mlp.lins[2].bias.as_ref().unwrap(), &grads);
    for l in 0..2 {
        fx.assert_grad(&format!("norms.{l}.gamma"), &mlp.norms[l].gamma, &grads);
        fx.assert_grad(&format!("norms.{l}.beta"), &mlp.norms[l].beta, &grads);
    }
}

fn check_gat(name: &str) {
    let device = training_device();
    let fx = Fixture::load(name);
    let (_, sizes) = fx.indices("config.sizes");
    let [n_a, n_b, in_channels, heads, out_channels, concat] = sizes[..] else {
        panic!("config.sizes")
    };
    let mut conv = GatConvConfig::new(in_channels, out_channels)
        .with_heads(heads)
        .with_concat(concat == 1)
        .init(&device)
        .unwrap();
    load_weights(&mut conv, name);
    let a = GraphEdges::with_self_loops(n_a, &fx.pairs("input.edges_a"), &device).unwrap();
    let b = GraphEdges::with_self_loops(n_b, &fx.pairs("input.edges_b"), &device).unwrap();
    let batch = GraphEdges::disjoint_union(&[&a, &b], &device).unwrap();

    let x: Tensor<2> = fx.tensor::<2>("input.x", &device).require_grad();
    let y = conv.forward(x.clone(), &batch).unwrap();
    fx.assert_close("output.y", y.clone());
    let grads = fx.loss(vec![("y", flat(y))], &device).backward();
    fx.assert_close("grad_input.x", x.grad(&grads).unwrap());
    fx.assert_grad("lin.weight", &conv.lin.weight, &grads);
    fx.assert_grad("att_src", &conv.att_src, &grads);
    fx.assert_grad("att_dst", &conv.att_dst, &grads);
    fx.assert_grad("bias", conv.bias.as_ref().unwrap(), &grads);
}

#[test]
fn gat_conv_matches_pyg_with_concatenated_heads_on_a_batch() {
    check_gat("gat_concat");
}

#[test]
fn gat_conv_matches_pyg_with_averaged_heads_on_a_batch() {
    check_gat("gat_mean");
}

/// Asserts that `param`'s gradient is rounding noise next to `reference`'s (a gradient that is
/// zero in exact arithmetic, where comparing two noises relatively would be meaningless).
fn assert_negligible_grad(
    param: &Param<Tensor<1>>,
    reference: &Param<Tensor<2>>,
    grads: &Gradients,
) {
    let grad = param.val().grad(grads).unwrap();
    let scale = reference.val().grad(grads).unwrap();
    let ratio = grad.abs().max().into_scalar::<f32>() / scale.abs().max().into_scalar::<f32>();
    assert!(ratio < 1e-4, "a gradient that must vanish is {ratio:e} of its layer's weights'");
}

fn flat<const D: usize>(t: Tensor<D>) -> Tensor<1> {
    let len: usize = t.dims().iter().product();
    t.reshape([len])
}

fn check_attention_grads(fx: &Fixture, prefix: &str, a: &MultiHeadAttention, grads: &Gradients) {
    for (name, lin) in
        [("query", &a.query), ("key", &a.key), ("value", &a.value), ("output", &a.output)]
    {
        fx.assert_grad(&format!("{prefix}.{name}.weight"), &lin.weight, grads);
        if name == "key" {
            // Softmax over keys ignores a shift shared by all keys, and q·b_k is one: the key
            // bias has an exactly zero gradient, so both sides hold only rounding noise.
            assert_negligible_grad(lin.bias.as_ref().unwrap(), &lin.weight, grads);
        } else {
            fx.assert_grad(&format!("{prefix}.{name}.bias"), lin.bias.as_ref().unwrap(), grads);
        }
    }
}

fn check_feed_forward_grads(fx: &Fixture, prefix: &str, f: &FeedForward, grads: &Gradients) {
    for (name, lin) in [("w_1", &f.w_1), ("w_2", &f.w_2)] {
        fx.assert_grad(&format!("{prefix}.{name}.weight"), &lin.weight, grads);
        fx.assert_grad(&format!("{prefix}.{name}.bias"), lin.bias.as_ref().unwrap(), grads);
    }
}

fn check_norm_grads(fx: &Fixture, prefix: &str, n: &DcpLayerNorm, grads: &Gradients) {
    fx.assert_grad(&format!("{prefix}.gamma"), &n.gamma, grads);
    fx.assert_grad(&format!("{prefix}.beta"), &n.beta, grads);
}

#[test]
fn cross_attention_block_matches_dcp_transformer() {
    let device = training_device();
    let fx = Fixture::load("attention");
    let mut block = CrossAttentionBlockConfig::new(16).init(&device).unwrap();
    load_weights(&mut block, "attention");
    let own: Tensor<3> = fx.tensor::<3>("input.own", &device).require_grad();
    let other: Tensor<3> = fx.tensor::<3>("input.other", &device).require_grad();
    let out = block.forward(own.clone(), other.clone()).unwrap();
    fx.assert_close("output.embedding", out.embedding.clone());
    fx.assert_close("output.attention", out.attention.clone());
    let loss = fx.loss(
        vec![("embedding", flat(out.embedding)), ("attention", flat(out.attention))],
        &device,
    );
    let grads = loss.backward();
    fx.assert_close("grad_input.own", own.grad(&grads).unwrap());
    fx.assert_close("grad_input.other", other.grad(&grads).unwrap());
    let present = "a full block has every sublayer";
    let encoder_self_attn = block.encoder_self_attn.as_ref().expect(present);
    check_attention_grads(&fx, "encoder_self_attn", encoder_self_attn, &grads);
    let decoder_self_attn = block.decoder_self_attn.as_ref().expect(present);
    check_attention_grads(&fx, "decoder_self_attn", decoder_self_attn, &grads);
    check_attention_grads(&fx, "decoder_cross_attn", &block.decoder_cross_attn, &grads);
    let encoder_feed_forward = block.encoder_feed_forward.as_ref().expect(present);
    check_feed_forward_grads(&fx, "encoder_feed_forward", encoder_feed_forward, &grads);
    check_feed_forward_grads(&fx, "decoder_feed_forward", &block.decoder_feed_forward, &grads);
    for (name, norm) in [
        ("encoder_norm_self", block.encoder_norm_self.as_ref().expect(present)),
        ("encoder_norm_feed_forward", block.encoder_norm_feed_forward.as_ref().expect(present)),
        ("encoder_norm", &block.encoder_norm),
        ("decoder_norm_self", block.decoder_norm_self.as_ref().expect(present)),
        ("decoder_norm_cross", &block.decoder_norm_cross),
        ("decoder_norm_feed_forward", &block.decoder_norm_feed_forward),
        ("decoder_norm", &block.decoder_norm),
    ] {
        check_norm_grads(&fx, name, norm, &grads);
    }
}

#[test]
fn dgcnn_matches_dcp_dgcnn_on_a_batch() {
    let device = training_device();
    let fx = Fixture::load("dgcnn");
    let (_, sizes) = fx.indices("config.sizes");
    let (b, n, k, emb) = (sizes[0], sizes[1], sizes[2], sizes[3]);
    let mut net = DgcnnConfig::new()
        .with_channels(sizes[4..].to_vec())
        .with_emb_dims(emb)
        .init(&device)
        .unwrap();
    load_weights(&mut net, "dgcnn");
    let (_, knn) = fx.indices("input.knn");
    let clouds: Vec<NeighbourIndex> = knn
        .chunks_exact(n * k)
        .map(|cloud| NeighbourIndex::new(cloud, k, n, &device).unwrap())
        .collect();
    let knn = NeighbourIndex::stack(&clouds.iter().collect::<Vec<_>>(), &device).unwrap();
    let points: Tensor<3> = fx.tensor::<3>("input.points", &device).require_grad();
    let y = net.forward(points.clone(), &knn).unwrap();
    let y: Tensor<2> = y.reshape([b * n, emb]);
    fx.assert_close("output.y", y.clone());
    let grads = fx.loss(vec![("y", flat(y))], &device).backward();
    fx.assert_close("grad_input.points", points.grad(&grads).unwrap());
    for (i, (conv, norm)) in net.convs.iter().zip(&net.norms).enumerate() {
        fx.assert_grad(&format!("convs.{i}.weight"), &conv.weight, &grads);
        fx.assert_grad(&format!("norms.{i}.gamma"), &norm.gamma, &grads);
        fx.assert_grad(&format!("norms.{i}.beta"), &norm.beta, &grads);
    }
    fx.assert_grad("embedding.weight", &net.embedding.weight, &grads);
    fx.assert_grad("embedding_norm.gamma", &net.embedding_norm.gamma, &grads);
    fx.assert_grad("embedding_norm.beta", &net.embedding_norm.beta, &grads);
}

/// Compares every parameter gradient of an [`Mlp`] stored under `prefix` (PyG `MLP` names).
/// `last_bias_vanishes`: the MLP's output only feeds a batch-normalised linear layer through
/// weights that sum to one, so a constant shift of it (its last bias) has no effect.
fn check_mlp_grads(
    fx: &Fixture,
    prefix: &str,
    mlp: &Mlp,
    last_bias_vanishes: bool,
    grads: &Gradients,
) {
    for (l, lin) in mlp.lins.iter().enumerate() {
        fx.assert_grad(&format!("{prefix}lins.{l}.weight"), &lin.weight, grads);
        let bias = lin.bias.as_ref().unwrap();
        if l < mlp.norms.len() || last_bias_vanishes {
            assert_negligible_grad(bias, &lin.weight, grads);
        } else {
            fx.assert_grad(&format!("{prefix}lins.{l}.bias"), bias, grads);
        }
    }
    for (l, norm) in mlp.norms.iter().enumerate() {
        fx.assert_grad(&format!("{prefix}norms.{l}.gamma"), &norm.gamma, grads);
        fx.assert_grad(&format!("{prefix}norms.{l}.beta"), &norm.beta, grads);
    }
}

/// The mini segmentation backbone of the fixture: SA → global SA → FP (k = 1) → FP (k = 3).
#[derive(Module, Debug)]
struct PointNet2Case {
    sa: SetAbstraction,
    global: SetAbstraction,
    fp_global: FeaturePropagation,
    fp_dense: FeaturePropagation,
}

#[test]
fn set_abstraction_and_feature_propagation_match_pyg_pointnet2() {
    let device = training_device();
    let fx = Fixture::load("pointnet2");
    let (_, sizes) = fx.indices("config.sizes");
    let [b, n, s, k, c_in] = sizes[..] else { panic!("config.sizes") };
    let sa = |channels: Vec<usize>| SetAbstractionConfig::new(channels).init(&device).unwrap();
    let fp = |channels: Vec<usize>| FeaturePropagationConfig::new(channels).init(&device).unwrap();
    let mut net = PointNet2Case {
        sa: sa(vec![c_in + 3, 8, 8, 16]),
        global: sa(vec![16 + 3, 16, 32]),
        fp_global: fp(vec![32 + 16, 16]),
        fp_dense: fp(vec![16 + c_in, 16, 16]),
    };
    load_weights(&mut net, "pointnet2");

    let (_, centroids) = fx.indices("input.centroids");
    let (_, groups) = fx.indices("input.groups");
    let groups = NeighbourIndex::new(&groups, k, b * n, &device).unwrap();
    let sa_index = SetAbstractionIndex::new(&centroids, groups, &device).unwrap();
    let global_index = SetAbstractionIndex::global(b, s, &device).unwrap();
    let broadcast = InterpolationIndex::broadcast(b, s, &device).unwrap();
    let (_, near) = fx.indices("input.dense_near");
    let near = NeighbourIndex::new(&near, 3, b * s, &device).unwrap();
    let (_, sq) = &fx.floats["input.dense_sq_dist"];
    let dense = InterpolationIndex::inverse_square_distance(near, sq, &device).unwrap();

    let x: Tensor<2> = fx.tensor::<2>("input.x", &device).require_grad();
    let pos: Tensor<2> = fx.tensor("input.pos", &device);
    let (x_sa, pos_s) = net.sa.forward(Some(x.clone()), pos, &sa_index).unwrap();
    fx.assert_close("output.sa", x_sa.clone());
    let (x_global, _) = net.global.forward(Some(x_sa.clone()), pos_s, &global_index).unwrap();
    fx.assert_close("output.global", x_global.clone());
    let x_fp = net.fp_global.forward(x_global.clone(), Some(x_sa.clone()), &broadcast).unwrap();
    let y = net.fp_dense.forward(x_fp, Some(x.clone()), &dense).unwrap();
    fx.assert_close("output.y", y.clone());

    let loss =
        fx.loss(vec![("sa", flat(x_sa)), ("global", flat(x_global)), ("y", flat(y))], &device);
    let grads = loss.backward();
    fx.assert_close("grad_input.x", x.grad(&grads).unwrap());
    check_mlp_grads(&fx, "sa.mlp.", &net.sa.mlp, false, &grads);
    check_mlp_grads(&fx, "global.mlp.", &net.global.mlp, false, &grads);
    check_mlp_grads(&fx, "fp_global.mlp.", &net.fp_global.mlp, true, &grads);
    check_mlp_grads(&fx, "fp_dense.mlp.", &net.fp_dense.mlp, false, &grads);
}

#[allow(dead_code)]
fn int_tensor(values: &[usize], device: &Device) -> Tensor<1, Int> {
    let values: Vec<i64> = values.iter().map(|&v| v as i64).collect();
    let len = values.len();
    Tensor::from_data(TensorData::new(values, [len]), device)
}
