#!/usr/bin/env python3
"""PyTorch / PyG timings of the same layers and sizes as clothcorr-nets' `layers` bench, on CPU,
median of 9 runs after 2 warm-ups. Run: /work/pyref/bin/python scripts/reference/bench_torch.py"""

import time

import torch

from make_fixtures import DcpBlock, DcpDgcnn, knn_index

torch.manual_seed(0)


def median_ms(f, runs=9):
    f()
    f()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return sorted(times)[runs // 2]


def report(name, fwd, bwd):
    print(f"{name:<48} forward {fwd:8.2f} ms   forward+backward {bwd:8.2f} ms")


def grid_edges(rows, cols):
    e = []
    for i in range(rows):
        for j in range(cols):
            p = i * cols + j
            if j + 1 < cols:
                e.append((p, p + 1))
            if i + 1 < rows:
                e.append((p, p + cols))
                if j + 1 < cols:
                    e.append((p, p + cols + 1))
    e = torch.tensor(e).t()
    return torch.cat([e, e.flip(0)], 1)


def main():
    from torch_geometric.nn import GATConv

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    n = 48 * 48
    edges = grid_edges(48, 48)
    for cin in (6, 128):
        conv = GATConv(cin, 32, heads=4)
        x = torch.randn(n, cin)
        with torch.no_grad():
            fwd = median_ms(lambda: conv(x, edges))
        xg = x.clone().requires_grad_(True)
        bwd = median_ms(lambda: conv(xg, edges).sum().backward())
        report(f"GatConv 48x48 mesh {cin}->4x32", fwd, bwd)
    for n, d in ((400, 128), (2000, 128), (400, 512)):
        block = DcpBlock(d, 4, 2 * d)
        a, b = torch.randn(1, n, d), torch.randn(1, n, d)
        with torch.no_grad():
            fwd = median_ms(lambda: block(a, b))
        ag, bg = a.clone().requires_grad_(True), b.clone().requires_grad_(True)

        def step():
            e, w = block(ag, bg)
            (e.sum() + w.sum()).backward()
        report(f"CrossAttentionBlock N=M={n} d={d}", fwd, median_ms(step))
    for n in (400, 2000):
        net = DcpDgcnn([64, 64, 128, 256], 512)
        pts = torch.rand(1, n, 3)
        idx = knn_index(pts, 20)
        net.eval()
        with torch.no_grad():
            fwd = median_ms(lambda: net(pts, idx))
        net.train()
        pg = pts.clone().requires_grad_(True)
        bwd = median_ms(lambda: net(pg, idx).sum().backward())
        report(f"Dgcnn N={n} k=20 emb=512", fwd, bwd)


if __name__ == "__main__":
    main()
