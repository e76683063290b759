#!/usr/bin/env python3
"""PyTorch / PyG timings of the same layers and sizes as clothcorr-nets' `layers` bench and of
FlowNet3d and CorrNet (`models` bench: forward and forward + backward + Adam step), on CPU,
median of --runs (default 9) runs after 2 warm-ups.

Run: /work/pyref/bin/python scripts/reference/bench_torch.py [layers|flownet|corrnet]
         [--threads N] [--sdpa] [--runs R]
(default: all three; torch's default thread count, 2 on this machine; --sdpa: FlowNet3d's
attention, and CorrNet's two self-attentions, through torch's fused
`scaled_dot_product_attention` instead of DCP's explicit softmax(QKᵀ)V; CorrNet's
cross-attention keeps the explicit form because its weights are the soft correspondence).
`flownet` and `layers` need torch_geometric; `corrnet` needs torch alone."""

import sys
import time

import torch

from make_fixtures import DcpAttention, DcpBlock, DcpDgcnn, DcpFeedForward, DcpLayerNorm, knn_index

torch.manual_seed(0)


def median_ms(f, runs=None):
    runs = runs or RUNS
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


class SdpaAttention(DcpAttention):
    """DcpAttention through torch's fused attention kernel (no attention weights kept)."""

    def forward(self, query, key, value):
        b = query.size(0)
        q, k, v = [l(x).view(b, -1, self.h, self.d_k).transpose(1, 2)
                   for l, x in zip(self.linears, (query, key, value))]
        x = torch.nn.functional.scaled_dot_product_attention(q, k, v)
        return self.linears[-1](x.transpose(1, 2).reshape(b, -1, self.h * self.d_k))


SDPA = "--sdpa" in sys.argv
RUNS = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 9


class CrossBlock(torch.nn.Module):
    """clothcorr-nets' `BlockKind::Cross` (FlowNet3d's default): mem = LN(other);
    x = own + CrossAttn(LN(own), mem); x = x + FF(LN(x)); out = LN(x)."""

    def __init__(self, d, h, d_ff):
        super().__init__()
        attention = SdpaAttention if SDPA else DcpAttention
        self.attn, self.ff = attention(h, d), DcpFeedForward(d, d_ff)
        self.ln = torch.nn.ModuleList([DcpLayerNorm(d) for _ in range(4)])

    def forward(self, own, other):
        memory = self.ln[0](other)
        x = own + self.attn(self.ln[1](own), memory, memory)
        x = x + self.ff(self.ln[2](x))
        return self.ln[3](x)


class FlowNet3d(torch.nn.Module):
    """clothcorr-nets' FlowNet3d with its defaults: shared GATConv(3 -> 4x16) -> ReLU ->
    GATConv(64 -> 4x16) on obs and goal, the cross block (4 heads, FFN 128), residual add,
    MLP 64 -> 64 -> 3; clouds shifted by the obs centroid and scaled by 10."""

    def __init__(self):
        super().__init__()
        from torch_geometric.nn import GATConv

        self.gat1, self.gat2 = GATConv(3, 16, heads=4), GATConv(64, 16, heads=4)
        self.cross = CrossBlock(64, 4, 128)
        self.head = torch.nn.Sequential(
            torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 3))

    def forward(self, obs, goal, edges):
        """obs, goal [B, N, 3]; edges: the mesh graph batched over the B*N rows."""
        b, n, _ = obs.shape
        centroid = obs.mean(1, keepdim=True)
        embed = lambda x: self.gat2(torch.relu(self.gat1(x.reshape(b * n, 3), edges)), edges)
        obs_emb = embed((obs - centroid) * 10).reshape(b, n, 64)
        goal_emb = embed((goal - centroid) * 10).reshape(b, n, 64)
        return self.head(obs_emb + self.cross(obs_emb, goal_emb)) / 10


def bench_flownet():
    for side, batch in ((40, 1), (48, 1), (40, 8), (48, 8)):
        n = side * side
        edges = grid_edges(side, side)
        edges = torch.cat([edges + i * n for i in range(batch)], 1)
        net = FlowNet3d()
        obs, goal = torch.rand(batch, n, 3) * 0.3, torch.rand(batch, n, 3) * 0.3
        target = torch.rand(batch, n, 3) * 0.05
        with torch.no_grad():
            fwd = median_ms(lambda: net(obs, goal, edges))
        optim = torch.optim.Adam(net.parameters(), lr=1e-3)

        def step():
            optim.zero_grad()
            ((net(obs, goal, edges) - target) ** 2).mean().backward()
            optim.step()
        print(f"{f'flownet/{side}x{side}/b{batch}':<48} forward {fwd:8.2f} ms   "
              f"train step {median_ms(step):8.2f} ms")


class CorrNet(torch.nn.Module):
    """clothcorr-nets' CorrNet (`src/models/corrnet.rs`): separate DCP DGCNN encoders (static
    kNN on xyz, cat(x_j, x_i), 1x1 Conv2d + BN2d + ReLU, max over k) on each cloud scaled by 10
    and centred; DCP's full transformer direction (encoder self-attention + FF over the goal,
    decoder self-attention, cross-attention, FF; d_ff = 2 emb); weights = the cross-attention
    averaged over the heads; flow = weights @ goal - obs + MLP(phi + T(phi, psi)) / 10, the MLP
    emb -> hidden... -> 3 with ReLU and no norm."""

    def __init__(self, channels, emb, heads, hidden):
        super().__init__()
        self.obs_encoder, self.goal_encoder = DcpDgcnn(channels, emb), DcpDgcnn(channels, emb)
        self.cross = DcpBlock(emb, heads, 2 * emb)
        if SDPA:
            self.cross.enc_attn, self.cross.dec_self = SdpaAttention(heads, emb), SdpaAttention(heads, emb)
        widths = [emb] + hidden + [3]
        layers = []
        for i in range(len(widths) - 1):
            layers.append(torch.nn.Linear(widths[i], widths[i + 1]))
            if i + 2 < len(widths):
                layers.append(torch.nn.ReLU())
        self.residual = torch.nn.Sequential(*layers)

    def forward(self, obs, goal, obs_idx, goal_idx):
        phi = self.obs_encoder(obs * 10, obs_idx)
        psi = self.goal_encoder(goal * 10, goal_idx)
        embedding, attention = self.cross(phi, psi)
        weights = attention.mean(1)
        return weights @ goal - obs + self.residual(phi + embedding) / 10, weights


# name: (DGCNN channels, emb, k, residual hidden widths); 4 heads in both.
CORRNET_SIZES = {
    "corrnet": ([64, 64, 128, 256], 512, 20, [256, 128, 64]),  # TAX-Pose's
    "corrnet-small": ([32, 32, 64, 128], 256, 16, [128, 64, 32]),  # what `train corrnet` trains
}


def bench_corrnet(n=400, batch=1):
    for name, (channels, emb, k, hidden) in CORRNET_SIZES.items():
        torch.manual_seed(0)
        net = CorrNet(channels, emb, 4, hidden)

        def cloud():
            # The Rust bench's clouds: a 0.3 m square, 2 cm thick.
            return torch.rand(batch, n, 3) * torch.tensor([0.3, 0.3, 0.02]) - torch.tensor([0.15, 0.15, 0.0])
        obs, goal = cloud(), cloud()
        obs_idx, goal_idx = knn_index(obs, k), knn_index(goal, k)
        target = (torch.rand(batch, n, 3) * 2 - 1) * 0.05
        net.eval()
        with torch.no_grad():
            fwd = median_ms(lambda: net(obs, goal, obs_idx, goal_idx))
        net.train()
        optim = torch.optim.Adam(net.parameters(), lr=1e-3)

        def step():
            optim.zero_grad()
            ((net(obs, goal, obs_idx, goal_idx)[0] - target) ** 2).mean().backward()
            optim.step()
        print(f"{f'{name}/n{n}/b{batch}':<48} forward {fwd:8.2f} ms   "
              f"train step {median_ms(step):8.2f} ms")


def main():
    args = sys.argv[1:]
    if "--threads" in args:
        torch.set_num_threads(int(args[args.index("--threads") + 1]))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads"
          + (", scaled_dot_product_attention where no weights are kept" if SDPA else ""))
    cases = [c for c in ("flownet", "corrnet", "layers") if c in args] or ["flownet", "corrnet", "layers"]
    for case in cases:
        {"flownet": bench_flownet, "corrnet": bench_corrnet, "layers": bench_layers}[case]()


def bench_layers():
    from torch_geometric.nn import GATConv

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
