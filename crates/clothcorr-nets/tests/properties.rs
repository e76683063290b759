//! Properties of the layers that hold for any input: permuting the points permutes the
//! per-point outputs and leaves global ones unchanged, and the autodiff gradients equal central
//! finite differences. Everything here runs in f64 (burn flex's default float type is switched
//! once per test binary), so the finite differences are precise to ~1e-9.

use std::sync::Once;

use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use clothcorr_nets::layers::*;
use clothcorr_nets::loss::{gaussian_heatmap, weighted_bce_with_logits, weighted_mse};
use proptest::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

static F64: Once = Once::new();

/// The f64 device (plain or autodiff); the first call switches flex's default float to f64.
fn device(autodiff: bool) -> Device {
    F64.call_once(|| {
        let mut device = Device::flex();
        device.configure(FloatDType::F64).expect("configure f64 before any tensor exists");
    });
    if autodiff { Device::flex().autodiff() } else { Device::flex() }
}

fn tensor<const D: usize>(values: &[f64], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data().convert::<f64>().try_to_vec::<f64>().unwrap()
}

fn normal(rng: &mut ChaCha8Rng, len: usize) -> Vec<f64> {
    (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// `perm[a]` is the old index of new item `a`; `inverse[old]` its new index.
fn permutation(rng: &mut ChaCha8Rng, n: usize) -> (Vec<usize>, Vec<usize>) {
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(rng);
    let mut inverse = vec![0; n];
    for (a, &old) in perm.iter().enumerate() {
        inverse[old] = a;
    }
    (perm, inverse)
}

/// Rows of `rows × width` data in the order `perm`.
fn permute_rows(data: &[f64], width: usize, perm: &[usize]) -> Vec<f64> {
    perm.iter().flat_map(|&old| data[old * width..(old + 1) * width].iter().copied()).collect()
}

fn assert_all_close(a: &[f64], b: &[f64], tolerance: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(1e-12f64, |m, v| m.max(v.abs()));
    let error = a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(error <= tolerance * scale, "{what}: max error {error:e} at scale {scale:e}");
}

/// Checks d/dx of `loss(x)` by autodiff against central differences at every coordinate.
fn gradient_check(
    x0: &[f64],
    shape: [usize; 2],
    loss: impl Fn(Tensor<2>) -> Tensor<1>,
    what: &str,
) {
    let device = device(true);
    let x = tensor(x0, shape, &device).require_grad();
    let grads = loss(x.clone()).backward();
    let analytic = values(x.grad(&grads).expect("a gradient for the input"));
    let step = 1e-6;
    let numeric: Vec<f64> = (0..x0.len())
        .map(|i| {
            let mut plus = x0.to_vec();
            let mut minus = x0.to_vec();
            plus[i] += step;
            minus[i] -= step;
            let f = |v: &[f64]| values(loss(tensor(v, shape, &device)))[0];
            (f(&plus) - f(&minus)) / (2.0 * step)
        })
        .collect();
    assert_all_close(&analytic, &numeric, 1e-5, what);
}

/// A random sparse directed graph on `n` nodes, with some self-loops.
fn random_edges(rng: &mut ChaCha8Rng, n: usize) -> Vec<[usize; 2]> {
    (0..3 * n).map(|_| [rng.random_range(0..n), rng.random_range(0..n)]).collect()
}

fn knn_of(points: &[f64], n: usize, k: usize) -> Vec<usize> {
    let mut flat = Vec::with_capacity(n * k);
    for i in 0..n {
        let mut order: Vec<(f64, usize)> = (0..n)
            .map(|j| {
                let d: f64 = (0..3).map(|c| (points[i * 3 + c] - points[j * 3 + c]).powi(2)).sum();
                (d, j)
            })
            .collect();
        order.sort_by(|a, b| a.partial_cmp(b).unwrap());
        flat.extend(order[..k].iter().map(|&(_, j)| j));
    }
    flat
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    #[test]
    fn gat_conv_is_permutation_equivariant(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let device = device(false);
        let n = 9;
        let conv = GatConvConfig::new(4, 3).with_heads(2).init(&device).unwrap();
        let x = normal(&mut rng, n * 4);
        let mut edges = random_edges(&mut rng, n);
        let graph = GraphEdges::with_self_loops(n, &edges, &device).unwrap();
        let y = values(conv.forward(tensor(&x, [n, 4], &device), &graph).unwrap());

        let (perm, inverse) = permutation(&mut rng, n);
        edges.shuffle(&mut rng);
        let moved: Vec<[usize; 2]> = edges.iter().map(|&[s, t]| [inverse[s], inverse[t]]).collect();
        let graph = GraphEdges::with_self_loops(n, &moved, &device).unwrap();
        let x_perm = permute_rows(&x, 4, &perm);
        let y_perm = values(conv.forward(tensor(&x_perm, [n, 4], &device), &graph).unwrap());
        assert_all_close(&y_perm, &permute_rows(&y, 6, &perm), 1e-12, "GATConv");
    }

    #[test]
    fn dgcnn_is_permutation_equivariant_and_its_max_pool_invariant(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let device = device(false);
        let (n, k, emb) = (12, 4, 16);
        let net = DgcnnConfig::new().with_channels(vec![8, 8, 8, 8]).with_emb_dims(emb)
            .init(&device).unwrap();
        let points = normal(&mut rng, n * 3);
        let run = |points: &[f64]| {
            let knn = NeighbourIndex::new(&knn_of(points, n, k), k, n, &device).unwrap();
            values(net.forward(tensor(points, [1, n, 3], &device), &knn).unwrap())
        };
        let y = run(&points);
        let (perm, _) = permutation(&mut rng, n);
        let y_perm = run(&permute_rows(&points, 3, &perm));
        assert_all_close(&y_perm, &permute_rows(&y, emb, &perm), 1e-12, "DGCNN per point");
        let global = |y: &[f64]| -> Vec<f64> {
            (0..emb).map(|c| (0..n).map(|i| y[i * emb + c]).fold(f64::MIN, f64::max)).collect()
        };
        assert_all_close(&global(&y_perm), &global(&y), 1e-12, "DGCNN global max");
    }

    #[test]
    fn cross_attention_permutes_with_its_own_cloud_and_ignores_the_others_order(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let device = device(false);
        let (n, m, d) = (7, 5, 8);
        let block = CrossAttentionBlockConfig::new(d).init(&device).unwrap();
        let own = normal(&mut rng, n * d);
        let other = normal(&mut rng, m * d);
        let run = |own: &[f64], other: &[f64]| {
            let out = block
                .forward(tensor(own, [1, n, d], &device), tensor(other, [1, m, d], &device))
                .unwrap();
            (values(out.embedding), values(out.attention))
        };
        let (y, attention) = run(&own, &other);
        let (perm_own, _) = permutation(&mut rng, n);
        let (perm_other, _) = permutation(&mut rng, m);
        let (y_perm, attention_perm) =
            run(&permute_rows(&own, d, &perm_own), &permute_rows(&other, d, &perm_other));
        assert_all_close(&y_perm, &permute_rows(&y, d, &perm_own), 1e-12, "embedding");
        // attention [1, H, N, M]: rows follow the own cloud, columns the other.
        let heads = attention.len() / (n * m);
        let expected: Vec<f64> = (0..heads)
            .flat_map(|h| {
                let (perm_own, perm_other, attention) = (&perm_own, &perm_other, &attention);
                (0..n).flat_map(move |a| {
                    perm_other.iter().map(move |&j| attention[(h * n + perm_own[a]) * m + j])
                })
            })
            .collect();
        assert_all_close(&attention_perm, &expected, 1e-12, "attention");
    }

    #[test]
    fn set_abstraction_is_invariant_and_feature_propagation_equivariant(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let device = device(false);
        let (n, s, k, c) = (16, 4, 5, 2);
        let sa = SetAbstractionConfig::new(vec![c + 3, 8, 8]).init(&device).unwrap();
        let fp = FeaturePropagationConfig::new(vec![8 + c, 8, 6]).init(&device).unwrap();
        let pos: Vec<f64> = normal(&mut rng, n * 3);
        let x = normal(&mut rng, n * c);
        // The centroids are fixed points of the cloud (as FPS from a fixed start would pick),
        // whatever their rows after the permutation.
        let centroid_points = [0usize, 5, 9, 14];
        let run = |pos: &[f64], x: &[f64], rows: &dyn Fn(usize) -> usize| {
            let knn = knn_of(pos, n, n);
            let centroids: Vec<usize> = centroid_points.iter().map(|&p| rows(p)).collect();
            let groups: Vec<usize> =
                centroids.iter().flat_map(|&r| knn[r * n..r * n + k].to_vec()).collect();
            let groups = NeighbourIndex::new(&groups, k, n, &device).unwrap();
            let index = SetAbstractionIndex::new(&centroids, groups, &device).unwrap();
            let (sparse, _) = sa
                .forward(Some(tensor(x, [n, c], &device)), tensor(pos, [n, 3], &device), &index)
                .unwrap();
            // 3-NN among the centroids for each dense point.
            let mut near = Vec::new();
            let mut sq = Vec::new();
            for i in 0..n {
                let mut order: Vec<(f64, usize)> = centroids.iter().enumerate().map(|(j, &r)| {
                    ((0..3).map(|a| (pos[i * 3 + a] - pos[r * 3 + a]).powi(2)).sum(), j)
                }).collect();
                order.sort_by(|a, b| a.partial_cmp(b).unwrap());
                for &(d, j) in &order[..3] {
                    near.push(j);
                    sq.push(d as f32);
                }
            }
            let near = NeighbourIndex::new(&near, 3, s, &device).unwrap();
            let interp = InterpolationIndex::inverse_square_distance(near, &sq, &device).unwrap();
            let dense = fp
                .forward(sparse.clone(), Some(tensor(x, [n, c], &device)), &interp)
                .unwrap();
            (values(sparse), values(dense))
        };
        let (sparse, dense) = run(&pos, &x, &|p| p);
        let (perm, inverse) = permutation(&mut rng, n);
        let (sparse_perm, dense_perm) = run(
            &permute_rows(&pos, 3, &perm),
            &permute_rows(&x, c, &perm),
            &|p| inverse[p],
        );
        assert_all_close(&sparse_perm, &sparse, 1e-12, "set abstraction");
        // f32 interpolation weights: the permuted sums round differently.
        assert_all_close(&dense_perm, &permute_rows(&dense, 6, &perm), 1e-6, "propagation");
    }
}

#[test]
fn gat_conv_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let device = device(true);
    let n = 6;
    let conv = GatConvConfig::new(3, 2).with_heads(2).with_concat(false).init(&device).unwrap();
    let graph = GraphEdges::with_self_loops(n, &random_edges(&mut rng, n), &device).unwrap();
    let r = tensor(&normal(&mut rng, n * 2), [n, 2], &device);
    gradient_check(
        &normal(&mut rng, n * 3),
        [n, 3],
        |x| (conv.forward(x, &graph).unwrap() * r.clone()).sum(),
        "GATConv",
    );
}

#[test]
fn dgcnn_gradient_matches_finite_differences_in_training_mode() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let device = device(true);
    let (n, k) = (8, 3);
    let net =
        DgcnnConfig::new().with_channels(vec![4, 4, 6, 6]).with_emb_dims(8).init(&device).unwrap();
    let points = normal(&mut rng, n * 3);
    let knn = NeighbourIndex::new(&knn_of(&points, n, k), k, n, &device).unwrap();
    let r = tensor(&normal(&mut rng, n * 8), [1, n, 8], &device);
    gradient_check(
        &points,
        [n, 3],
        |x| (net.forward(x.reshape([1, n, 3]), &knn).unwrap() * r.clone()).sum(),
        "DGCNN",
    );
}

#[test]
fn edge_conv_is_equivariant_and_its_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let (n, k, c) = (10, 3, 4);
    let plain = device(false);
    let conv = EdgeConvConfig::new(c, vec![6, 5]).init(&plain).unwrap();
    let x = normal(&mut rng, n * c);
    let points = normal(&mut rng, n * 3);
    let run = |x: &[f64], points: &[f64]| {
        let knn = NeighbourIndex::new(&knn_of(points, n, k), k, n, &plain).unwrap();
        values(conv.forward(tensor(x, [n, c], &plain), &knn).unwrap())
    };
    let y = run(&x, &points);
    let (perm, _) = permutation(&mut rng, n);
    let y_perm = run(&permute_rows(&x, c, &perm), &permute_rows(&points, 3, &perm));
    assert_all_close(&y_perm, &permute_rows(&y, 5, &perm), 1e-12, "EdgeConv");

    let device = device(true);
    let conv = EdgeConvConfig::new(c, vec![6, 5]).init(&device).unwrap();
    let knn = NeighbourIndex::new(&knn_of(&points, n, k), k, n, &device).unwrap();
    let r = tensor(&normal(&mut rng, n * 5), [n, 5], &device);
    gradient_check(&x, [n, c], |x| (conv.forward(x, &knn).unwrap() * r.clone()).sum(), "EdgeConv");
}

#[test]
fn cross_attention_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let device = device(true);
    let (n, m, d) = (4, 3, 8);
    let block = CrossAttentionBlockConfig::new(d).init(&device).unwrap();
    let other = tensor(&normal(&mut rng, m * d), [1, m, d], &device);
    let r = tensor(&normal(&mut rng, n * d), [1, n, d], &device);
    let ra = tensor(&normal(&mut rng, 4 * n * m), [1, 4, n, m], &device);
    gradient_check(
        &normal(&mut rng, n * d),
        [n, d],
        |x| {
            let out = block.forward(x.reshape([1, n, d]), other.clone()).unwrap();
            (out.embedding * r.clone()).sum() + (out.attention * ra.clone()).sum()
        },
        "cross-attention (own cloud)",
    );
    let own = tensor(&normal(&mut rng, n * d), [1, n, d], &device);
    gradient_check(
        &normal(&mut rng, m * d),
        [m, d],
        |x| {
            let out = block.forward(own.clone(), x.reshape([1, m, d])).unwrap();
            (out.embedding * r.clone()).sum() + (out.attention * ra.clone()).sum()
        },
        "cross-attention (other cloud)",
    );
}

#[test]
fn pointnet2_gradients_match_finite_differences_in_training_mode() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let device = device(true);
    let (n, k, c) = (10, 4, 2);
    let sa = SetAbstractionConfig::new(vec![c + 3, 6, 6]).init(&device).unwrap();
    let fp = FeaturePropagationConfig::new(vec![6 + c, 5]).init(&device).unwrap();
    let pos = tensor(&normal(&mut rng, n * 3), [n, 3], &device);
    let groups: Vec<usize> = (0..3 * k).map(|_| rng.random_range(0..n)).collect();
    let groups = NeighbourIndex::new(&groups, k, n, &device).unwrap();
    let index = SetAbstractionIndex::new(&[1, 4, 7], groups, &device).unwrap();
    let near: Vec<usize> = (0..n * 2).map(|_| rng.random_range(0..3)).collect();
    let sq: Vec<f32> = (0..n * 2).map(|_| rng.random_range(0.01..1.0)).collect();
    let near = NeighbourIndex::new(&near, 2, 3, &device).unwrap();
    let interp = InterpolationIndex::inverse_square_distance(near, &sq, &device).unwrap();
    let r = tensor(&normal(&mut rng, n * 5), [n, 5], &device);
    gradient_check(
        &normal(&mut rng, n * c),
        [n, c],
        |x| {
            let (sparse, _) = sa.forward(Some(x.clone()), pos.clone(), &index).unwrap();
            (fp.forward(sparse, Some(x), &interp).unwrap() * r.clone()).sum()
        },
        "set abstraction + feature propagation",
    );
}

#[test]
fn loss_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let device = device(true);
    let n = 6;
    let target = tensor(&normal(&mut rng, n * 3), [n, 3], &device);
    let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..3.0)).collect();
    let w = tensor(&weights, [n], &device);
    gradient_check(
        &normal(&mut rng, n * 3),
        [n, 3],
        |x| weighted_mse(x, target.clone(), w.clone()).unwrap(),
        "weighted MSE",
    );
    let labels: Vec<f64> = (0..n).map(|i| (i % 2) as f64).collect();
    let y = tensor(&labels, [n], &device);
    let logits: Vec<f64> = normal(&mut rng, n).iter().map(|v| 4.0 * v).collect();
    gradient_check(
        &logits,
        [n, 1],
        |x| weighted_bce_with_logits(x.reshape([n]), y.clone(), w.clone()).unwrap(),
        "weighted BCE",
    );
    let centre = tensor(&[0.1, -0.2, 0.05], [1, 3], &device);
    let r = tensor(&normal(&mut rng, n), [1, n, 1], &device);
    gradient_check(
        &normal(&mut rng, n * 3),
        [n, 3],
        |x| {
            (gaussian_heatmap(x.reshape([1, n, 3]), centre.clone(), 0.3).unwrap() * r.clone()).sum()
        },
        "Gaussian heatmap",
    );
}

#[test]
fn wrong_shapes_are_errors_not_panics() {
    let device = device(false);
    let zeros = |shape: [usize; 2]| Tensor::<2>::zeros(shape, &device);
    let mlp = MlpConfig::new(vec![4, 8]).init(&device).unwrap();
    assert!(mlp.forward(zeros([5, 3])).is_err());
    assert!(MlpConfig::new(vec![4]).init(&device).is_err());

    let conv = GatConvConfig::new(4, 2).init(&device).unwrap();
    let graph = GraphEdges::with_self_loops(5, &[[0, 1]], &device).unwrap();
    assert!(conv.forward(zeros([5, 3]), &graph).is_err());
    assert!(conv.forward(zeros([6, 4]), &graph).is_err());

    let knn = NeighbourIndex::new(&[0, 1, 1, 0], 2, 2, &device).unwrap();
    let net = DgcnnConfig::new().with_channels(vec![4, 4, 4, 4]).with_emb_dims(8);
    let net = net.init(&device).unwrap();
    assert!(net.forward(Tensor::zeros([1, 2, 2], &device), &knn).is_err());
    assert!(net.forward(Tensor::zeros([1, 3, 3], &device), &knn).is_err());
    assert!(
        EdgeConvConfig::new(3, vec![4])
            .init(&device)
            .unwrap()
            .forward(zeros([3, 3]), &knn)
            .is_err()
    );

    let block = CrossAttentionBlockConfig::new(8).init(&device).unwrap();
    let cloud = |b: usize, d: usize| Tensor::<3>::zeros([b, 3, d], &device);
    assert!(block.forward(cloud(1, 8), cloud(1, 4)).is_err());
    assert!(block.forward(cloud(1, 8), cloud(2, 8)).is_err());
    assert!(block.decoder_cross_attn.forward(cloud(1, 8), cloud(2, 8)).is_err());
    assert!(CrossAttentionBlockConfig::new(6).init(&device).is_err());
    let t3 = |shape: [usize; 3]| Tensor::<3>::zeros(shape, &device);
    assert!(softmax_attention(t3([2, 5, 4]), t3([2, 6, 4]), t3([2, 6, 3])).is_ok());
    assert!(softmax_attention(t3([2, 5, 4]), t3([2, 6, 3]), t3([2, 6, 3])).is_err());
    assert!(softmax_attention(t3([2, 5, 4]), t3([2, 6, 4]), t3([2, 7, 3])).is_err());
    assert!(softmax_attention(t3([2, 5, 4]), t3([1, 6, 4]), t3([1, 6, 3])).is_err());

    let sa = SetAbstractionConfig::new(vec![2 + 3, 4]).init(&device).unwrap();
    let groups = NeighbourIndex::new(&[0, 1], 2, 2, &device).unwrap();
    let index = SetAbstractionIndex::new(&[0], groups.clone(), &device).unwrap();
    assert!(sa.forward(Some(zeros([2, 3])), zeros([2, 3]), &index).is_err());
    assert!(sa.forward(None, zeros([2, 3]), &index).is_err());
    assert!(sa.forward(Some(zeros([2, 2])), zeros([3, 3]), &index).is_err());
    assert!(SetAbstractionIndex::new(&[0, 1], groups.clone(), &device).is_err());
    assert!(SetAbstractionIndex::new(&[5], groups, &device).is_err());

    let fp = FeaturePropagationConfig::new(vec![4 + 2, 4]).init(&device).unwrap();
    let near = NeighbourIndex::new(&[0, 1, 1, 0], 2, 2, &device).unwrap();
    let interp = InterpolationIndex::inverse_square_distance(near.clone(), &[1.0; 4], &device);
    let interp = interp.unwrap();
    assert!(fp.forward(zeros([3, 4]), Some(zeros([2, 2])), &interp).is_err());
    assert!(fp.forward(zeros([2, 4]), Some(zeros([2, 3])), &interp).is_err());
    assert!(InterpolationIndex::inverse_square_distance(near.clone(), &[1.0; 3], &device).is_err());
    assert!(InterpolationIndex::inverse_square_distance(near, &[f32::NAN; 4], &device).is_err());

    let w = Tensor::<1>::ones([3], &device);
    assert!(weighted_mse(zeros([3, 2]), zeros([3, 3]), w.clone()).is_err());
    assert!(weighted_mse(zeros([2, 2]), zeros([2, 2]), w.clone()).is_err());
    let v = Tensor::<1>::zeros([2], &device);
    assert!(weighted_bce_with_logits(v.clone(), v.clone(), w).is_err());
    let points = Tensor::<3>::zeros([1, 3, 3], &device);
    assert!(gaussian_heatmap(points.clone(), zeros([2, 3]), 0.1).is_err());
    assert!(gaussian_heatmap(points, zeros([1, 3]), 0.0).is_err());
}
