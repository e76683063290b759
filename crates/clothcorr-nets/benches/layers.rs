//! Per-layer forward and forward+backward timings on burn flex (CPU), median of repeated runs.
//! `cargo bench -p clothcorr-nets --bench layers` prints one line per layer and size.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use clothcorr_nets::layers::*;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    f();
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    times[runs / 2]
}

fn report(name: &str, fwd: f64, fwd_bwd: f64) {
    println!("{name:<48} forward {fwd:8.2} ms   forward+backward {fwd_bwd:8.2} ms");
}

fn random<const D: usize>(shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::random(shape, Distribution::Uniform(-1.0, 1.0), device)
}

fn grid_edges(rows: usize, cols: usize) -> Vec<[usize; 2]> {
    let mut edges = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            let p = i * cols + j;
            if j + 1 < cols {
                edges.push([p, p + 1]);
            }
            if i + 1 < rows {
                edges.push([p, p + cols]);
                if j + 1 < cols {
                    edges.push([p, p + cols + 1]);
                }
            }
        }
    }
    edges
}

/// kNN by brute force (bench setup only).
fn knn(points: &[f32], n: usize, k: usize) -> Vec<usize> {
    let mut flat = Vec::with_capacity(n * k);
    for i in 0..n {
        let mut d: Vec<(f32, usize)> = (0..n)
            .map(|j| ((0..3).map(|c| (points[i * 3 + c] - points[j * 3 + c]).powi(2)).sum(), j))
            .collect();
        d.select_nth_unstable_by(k - 1, |a, b| a.partial_cmp(b).unwrap());
        flat.extend(d[..k].iter().map(|&(_, j)| j));
    }
    flat
}

fn points_of(t: &Tensor<2>) -> Vec<f32> {
    t.to_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn main() {
    let runs = 9;
    let plain = Device::flex();
    let train = Device::flex().autodiff();

    // GATConv on the 48 × 48 towel mesh, 6 → 4 heads × 32, then 128 → 4 × 32.
    {
        let n = 48 * 48;
        let edges = grid_edges(48, 48);
        for (name, cin) in
            [("GatConv 48x48 mesh 6->4x32", 6), ("GatConv 48x48 mesh 128->4x32", 128)]
        {
            let conv = GatConvConfig::new(cin, 32).with_heads(4).init(&train).unwrap();
            let g = GraphEdges::undirected_with_self_loops(n, &edges, &train).unwrap();
            let gp = g.to_device(&plain);
            let conv_plain = conv.valid();
            let x = random([n, cin], &plain);
            let fwd = median_ms(runs, || {
                let _ = conv_plain.forward(x.clone(), &gp).unwrap().into_data();
            });
            let xt = random([n, cin], &train);
            let bwd = median_ms(runs, || {
                let y = conv.forward(xt.clone(), &g).unwrap();
                let _ = y.sum().backward();
            });
            report(&format!("{name} ({} edges)", g.num_edges()), fwd, bwd);
        }
    }

    // Cross-attention block (4 heads, d_ff = 2d), both clouds of N points.
    for (n, d) in [(400, 128), (2000, 128), (400, 512)] {
        let block = CrossAttentionBlockConfig::new(d).init(&train).unwrap();
        let block_plain = block.valid();
        let a = random([1, n, d], &plain);
        let b = random([1, n, d], &plain);
        let fwd = median_ms(runs, || {
            let _ = block_plain.forward(a.clone(), b.clone()).unwrap().embedding.into_data();
        });
        let at = random([1, n, d], &train);
        let bt = random([1, n, d], &train);
        let bwd = median_ms(runs, || {
            let out = block.forward(at.clone(), bt.clone()).unwrap();
            let _ = (out.embedding.sum() + out.attention.sum()).backward();
        });
        report(&format!("CrossAttentionBlock N=M={n} d={d}"), fwd, bwd);
    }

    // DGCNN (k = 20, 64-64-128-256 -> 512).
    for n in [400, 2000] {
        let net = DgcnnConfig::new().init(&train).unwrap();
        let net_plain = net.valid();
        let pts = random([n, 3], &plain);
        let idx = knn(&points_of(&pts), n, 20);
        let knn_plain = NeighbourIndex::new(&idx, 20, n, &plain).unwrap();
        let knn_train = knn_plain.to_device(&train);
        let x = pts.clone().reshape([1, n, 3]);
        let fwd = median_ms(runs, || {
            let _ = net_plain.forward(x.clone(), &knn_plain).unwrap().into_data();
        });
        let xt: Tensor<3> = Tensor::from_data(x.to_data(), &train);
        let bwd = median_ms(runs, || {
            let _ = net.forward(xt.clone(), &knn_train).unwrap().sum().backward();
        });
        report(&format!("Dgcnn N={n} k=20 emb=512"), fwd, bwd);
    }

    // PointNet++ levels of HAC-Cloth on 400 points with 6 input channels [xyz, flow]:
    // SA(0.2, 64 nbrs, [6+3,64,64,128]) -> SA(0.25, 64, [128+3,128,128,256]) -> global
    // [256+3,256,512,1024] -> FP k=1 [1024+256,256,256] -> FP 3 [256+128,256,128]
    // -> FP 3 [128+6,128,128,128].
    {
        let n = 400;
        let (s1, s2, k) = (80, 20, 64);
        let sa = |c: Vec<usize>, d: &Device| SetAbstractionConfig::new(c).init(d).unwrap();
        let fp = |c: Vec<usize>, d: &Device| FeaturePropagationConfig::new(c).init(d).unwrap();
        let sa1 = sa(vec![6 + 3, 64, 64, 128], &train);
        let sa2 = sa(vec![128 + 3, 128, 128, 256], &train);
        let sa3 = sa(vec![256 + 3, 256, 512, 1024], &train);
        let fp3 = fp(vec![1024 + 256, 256, 256], &train);
        let fp2 = fp(vec![256 + 128, 256, 128], &train);
        let fp1 = fp(vec![128 + 6, 128, 128, 128], &train);
        // Centroids: every 5th / 4th point; groups: k nearest (the indices only set the shapes).
        let pts = random([n, 3], &plain);
        let p = points_of(&pts);
        let all = knn(&p, n, k);
        let c1: Vec<usize> = (0..s1).map(|i| i * 5).collect();
        let g1: Vec<usize> = c1.iter().flat_map(|&c| all[c * k..(c + 1) * k].to_vec()).collect();
        let c2: Vec<usize> = (0..s2).collect();
        let g2: Vec<usize> = (0..s2 * k).map(|i| (i * 7) % s1).collect();
        let f3: Vec<usize> = (0..s1 * 3).map(|i| (i * 5) % s2).collect();
        let f1: Vec<usize> = (0..n * 3).map(|i| (i * 11) % s1).collect();
        let run = |d: &Device,
                   x: Tensor<2>,
                   pos: Tensor<2>,
                   sa1: &SetAbstraction,
                   sa2: &SetAbstraction,
                   sa3: &SetAbstraction,
                   fp3: &FeaturePropagation,
                   fp2: &FeaturePropagation,
                   fp1: &FeaturePropagation| {
            let i1 = SetAbstractionIndex::new(&c1, NeighbourIndex::new(&g1, k, n, d).unwrap(), d)
                .unwrap();
            let i2 = SetAbstractionIndex::new(&c2, NeighbourIndex::new(&g2, k, s1, d).unwrap(), d)
                .unwrap();
            let i3 = SetAbstractionIndex::global(1, s2, d).unwrap();
            let b3 = InterpolationIndex::broadcast(1, s2, d).unwrap();
            let w = vec![1.0 / 3.0; s1 * 3];
            let ip2 = InterpolationIndex::new(NeighbourIndex::new(&f3, 3, s2, d).unwrap(), &w, d)
                .unwrap();
            let w = vec![1.0 / 3.0; n * 3];
            let ip1 = InterpolationIndex::new(NeighbourIndex::new(&f1, 3, s1, d).unwrap(), &w, d)
                .unwrap();
            let (x1, p1) = sa1.forward(Some(x.clone()), pos, &i1).unwrap();
            let (x2, p2) = sa2.forward(Some(x1.clone()), p1, &i2).unwrap();
            let (x3, _) = sa3.forward(Some(x2.clone()), p2, &i3).unwrap();
            let y2 = fp3.forward(x3, Some(x2), &b3).unwrap();
            let y1 = fp2.forward(y2, Some(x1), &ip2).unwrap();
            fp1.forward(y1, Some(x), &ip1).unwrap()
        };
        let (v1, v2, v3, v4, v5, v6) =
            (sa1.valid(), sa2.valid(), sa3.valid(), fp3.valid(), fp2.valid(), fp1.valid());
        let x = random([n, 6], &plain);
        let fwd = median_ms(runs, || {
            let _ = run(&plain, x.clone(), pts.clone(), &v1, &v2, &v3, &v4, &v5, &v6).into_data();
        });
        let xt = random([n, 6], &train);
        let pt: Tensor<2> = Tensor::from_data(pts.to_data(), &train);
        let bwd = median_ms(runs, || {
            let y = run(&train, xt.clone(), pt.clone(), &sa1, &sa2, &sa3, &fp3, &fp2, &fp1);
            let _ = y.sum().backward();
        });
        report("PointNet++ seg backbone N=400 (3 SA + 3 FP)", fwd, bwd);
    }
}
