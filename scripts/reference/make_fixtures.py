#!/usr/bin/env python3
"""Writes the reference fixtures of clothcorr-nets' layers from PyTorch / PyG.

Each layer is built with a fixed seed on tiny inputs; for each case two files are written under
crates/clothcorr-nets/tests/fixtures/:

  <case>.weights.safetensors  the layer's parameters under burn's names and layouts
                              (Linear weights transposed to [in, out], BatchNorm weight/bias as
                              gamma/beta), loaded by burn-store straight into the Rust module;
  <case>.data.safetensors     inputs (float32), index arrays (int64), outputs, the fixed weights
                              `loss_weights.*` of the scalar loss L = sum_k sum(out_k * R_k), and
                              the gradients of L with respect to the inputs (`grad_input.*`) and
                              the parameters (`grad.<burn name>`, in burn's layout).

Run from the repository root:  /work/pyref/bin/python scripts/reference/make_fixtures.py
(see scripts/reference/README.md). Output is deterministic for a given torch/PyG version.
"""

import math
import os
import sys

import torch
from safetensors.torch import save_file

OUT = os.path.join(os.path.dirname(__file__), "..", "..", "crates", "clothcorr-nets", "tests", "fixtures")
torch.set_default_dtype(torch.float32)


def transposed(t):
    return t.detach().t().contiguous()


def ident(t):
    return t.detach().contiguous()


def save_case(name, params, inputs, outputs, extra=None):
    """params: list of (burn_name, torch Parameter or buffer, transform).
    inputs: dict name -> tensor (float inputs must have .grad filled by the caller).
    outputs: dict name -> (tensor, loss weights)."""
    weights = {}
    data = {}
    for burn_name, p, f in params:
        weights[burn_name] = f(p)
        if p.grad is not None:
            data["grad." + burn_name] = f(p.grad)
    for k, v in inputs.items():
        data["input." + k] = v.detach().contiguous()
        if v.dtype.is_floating_point and v.grad is not None:
            data["grad_input." + k] = v.grad.detach().contiguous()
    for k, (out, w) in outputs.items():
        data["output." + k] = out.detach().contiguous()
        if w is not None:
            data["loss_weights." + k] = w.detach().contiguous()
    for k, v in (extra or {}).items():
        data[k] = v.detach().contiguous()
    os.makedirs(OUT, exist_ok=True)
    save_file(weights, os.path.join(OUT, f"{name}.weights.safetensors"))
    save_file(data, os.path.join(OUT, f"{name}.data.safetensors"))
    print(f"{name}: {len(weights)} weights, {len(data)} data tensors")


def loss_of(outputs, gen):
    """Scalar loss sum_k sum(out_k * R_k) with fixed random R_k; returns (loss, {k: (out, R)})."""
    total = 0.0
    pairs = {}
    for k, out in outputs.items():
        r = torch.randn(out.shape, generator=gen)
        total = total + (out * r).sum()
        pairs[k] = (out, r)
    return total, pairs


def batch_norm_params(prefix, bn):
    return [
        (f"{prefix}.gamma", bn.weight, ident),
        (f"{prefix}.beta", bn.bias, ident),
        (f"{prefix}.running_mean", bn.running_mean, ident),
        (f"{prefix}.running_var", bn.running_var, ident),
    ]


def mlp_params(prefix, mlp):
    """Parameters of a torch_geometric.nn.MLP (Linear + BatchNorm) under clothcorr's Mlp names."""
    params = []
    for l, lin in enumerate(mlp.lins):
        params.append((f"{prefix}lins.{l}.weight", lin.weight, transposed))
        if lin.bias is not None:
            params.append((f"{prefix}lins.{l}.bias", lin.bias, ident))
    for l, norm in enumerate(mlp.norms):
        if isinstance(norm, torch.nn.Identity):
            continue
        bn = norm.module if hasattr(norm, "module") else norm
        params += batch_norm_params(f"{prefix}norms.{l}", bn)
    return params


def randomise_batch_norms(module, gen):
    """Non-trivial affine parameters, so a wrong gamma/beta mapping cannot pass."""
    for m in module.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            with torch.no_grad():
                m.weight.copy_(1.0 + 0.3 * torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(0.2 * torch.randn(m.bias.shape, generator=gen))


# ----------------------------------------------------------------------------------------------
def case_mlp():
    from torch_geometric.nn import MLP

    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(101)
    mlp = MLP([5, 16, 16, 8], norm="batch_norm", act="relu", plain_last=True)
    randomise_batch_norms(mlp, gen)
    mlp.train()
    x = torch.randn(24, 5, generator=gen, requires_grad=True)
    out = mlp(x)
    loss, pairs = loss_of({"train": out}, gen)
    loss.backward()
    # One training forward has updated the running statistics; the eval output uses them.
    mlp.eval()
    with torch.no_grad():
        out_eval = mlp(x)
    pairs["eval"] = (out_eval, None)
    # The running statistics after the training pass are the saved weights.
    save_case("mlp", mlp_params("", mlp), {"x": x}, pairs)


def case_gat(name, heads, out_channels, concat, seed):
    from torch_geometric.nn import GATConv

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed + 100)
    # Two graphs batched as one disjoint union, with a self-loop and a duplicate edge in graph a
    # to check that self-loops are replaced by exactly one and duplicates count twice.
    n_a, n_b, in_channels = 7, 5, 4
    edges_a = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 0], [1, 0], [3, 3], [2, 5],
               [2, 5], [6, 2]]
    edges_b = [[0, 1], [1, 0], [1, 2], [3, 2], [4, 3], [0, 4], [2, 4]]
    ea = torch.tensor(edges_a, dtype=torch.int64)
    eb = torch.tensor(edges_b, dtype=torch.int64)
    edge_index = torch.cat([ea, eb + n_a], 0).t().contiguous()  # [2, E] (source, target)
    conv = GATConv(in_channels, out_channels, heads=heads, concat=concat)
    with torch.no_grad():
        conv.bias.copy_(0.1 * torch.randn(conv.bias.shape, generator=gen))
    x = torch.randn(n_a + n_b, in_channels, generator=gen, requires_grad=True)
    out = conv(x, edge_index)
    loss, pairs = loss_of({"y": out}, gen)
    loss.backward()
    h, c = heads, out_channels
    params = [
        ("lin.weight", conv.lin.weight, transposed),
        ("att_src", conv.att_src, lambda t: t.detach().reshape(h, c).contiguous()),
        ("att_dst", conv.att_dst, lambda t: t.detach().reshape(h, c).contiguous()),
        ("bias", conv.bias, ident),
    ]
    save_case(name, params, {"x": x, "edges_a": ea, "edges_b": eb}, pairs,
              extra={"config.sizes": torch.tensor([n_a, n_b, in_channels, h, c, int(concat)])})


# ----------------------------------------------------------------------------------------------
# DCP's transformer (WangYueFt/dcp, model.py; TAX-Pose uses the same), restated: pre-norm
# residual sublayers, DCP's LayerNorm (unbiased std, eps added to the std), no dropout.
class DcpLayerNorm(torch.nn.Module):
    def __init__(self, d, eps=1e-6):
        super().__init__()
        self.a_2 = torch.nn.Parameter(torch.ones(d))
        self.b_2 = torch.nn.Parameter(torch.zeros(d))
        self.eps = eps

    def forward(self, x):
        mean = x.mean(-1, keepdim=True)
        std = x.std(-1, keepdim=True)
        return self.a_2 * (x - mean) / (std + self.eps) + self.b_2


class DcpAttention(torch.nn.Module):
    def __init__(self, h, d):
        super().__init__()
        self.h, self.d_k = h, d // h
        self.linears = torch.nn.ModuleList([torch.nn.Linear(d, d) for _ in range(4)])
        self.attn = None

    def forward(self, query, key, value):
        b = query.size(0)
        q, k, v = [l(x).view(b, -1, self.h, self.d_k).transpose(1, 2)
                   for l, x in zip(self.linears, (query, key, value))]
        scores = torch.matmul(q, k.transpose(-2, -1)) / math.sqrt(self.d_k)
        self.attn = torch.softmax(scores, dim=-1)
        x = torch.matmul(self.attn, v).transpose(1, 2).contiguous().view(b, -1, self.h * self.d_k)
        return self.linears[-1](x)


class DcpFeedForward(torch.nn.Module):
    def __init__(self, d, d_ff):
        super().__init__()
        self.w_1 = torch.nn.Linear(d, d_ff)
        self.w_2 = torch.nn.Linear(d_ff, d)

    def forward(self, x):
        return self.w_2(torch.relu(self.w_1(x)))


class DcpBlock(torch.nn.Module):
    """encode(other) then decode(own) with n_blocks = 1: DCP's EncoderDecoder."""

    def __init__(self, d, h, d_ff):
        super().__init__()
        self.enc_attn, self.enc_ff = DcpAttention(h, d), DcpFeedForward(d, d_ff)
        self.enc_ln = torch.nn.ModuleList([DcpLayerNorm(d) for _ in range(3)])
        self.dec_self, self.dec_src = DcpAttention(h, d), DcpAttention(h, d)
        self.dec_ff = DcpFeedForward(d, d_ff)
        self.dec_ln = torch.nn.ModuleList([DcpLayerNorm(d) for _ in range(4)])

    def forward(self, own, other):
        e = self.enc_ln[0](other)
        e = other + self.enc_attn(e, e, e)
        e = e + self.enc_ff(self.enc_ln[1](e))
        memory = self.enc_ln[2](e)
        x = self.dec_ln[0](own)
        x = own + self.dec_self(x, x, x)
        x = x + self.dec_src(self.dec_ln[1](x), memory, memory)
        x = x + self.dec_ff(self.dec_ln[2](x))
        return self.dec_ln[3](x), self.dec_src.attn


def attention_params(prefix, a):
    names = ["query", "key", "value", "output"]
    out = []
    for name, lin in zip(names, a.linears):
        out += [(f"{prefix}.{name}.weight", lin.weight, transposed),
                (f"{prefix}.{name}.bias", lin.bias, ident)]
    return out


def ff_params(prefix, f):
    return [(f"{prefix}.w_1.weight", f.w_1.weight, transposed), (f"{prefix}.w_1.bias", f.w_1.bias, ident),
            (f"{prefix}.w_2.weight", f.w_2.weight, transposed), (f"{prefix}.w_2.bias", f.w_2.bias, ident)]


def ln_params(prefix, ln):
    return [(f"{prefix}.gamma", ln.a_2, ident), (f"{prefix}.beta", ln.b_2, ident)]


def case_attention():
    torch.manual_seed(4)
    gen = torch.Generator().manual_seed(104)
    d, h, b, n, m = 16, 4, 2, 10, 7
    block = DcpBlock(d, h, 2 * d)
    with torch.no_grad():
        for ln in list(block.enc_ln) + list(block.dec_ln):
            ln.a_2.copy_(1.0 + 0.3 * torch.randn(d, generator=gen))
            ln.b_2.copy_(0.2 * torch.randn(d, generator=gen))
    own = torch.randn(b, n, d, generator=gen, requires_grad=True)
    other = torch.randn(b, m, d, generator=gen, requires_grad=True)
    emb, attn = block(own, other)
    loss, pairs = loss_of({"embedding": emb, "attention": attn}, gen)
    loss.backward()
    params = (attention_params("encoder_self_attn", block.enc_attn)
              + ff_params("encoder_feed_forward", block.enc_ff)
              + ln_params("encoder_norm_self", block.enc_ln[0])
              + ln_params("encoder_norm_feed_forward", block.enc_ln[1])
              + ln_params("encoder_norm", block.enc_ln[2])
              + attention_params("decoder_self_attn", block.dec_self)
              + attention_params("decoder_cross_attn", block.dec_src)
              + ff_params("decoder_feed_forward", block.dec_ff)
              + ln_params("decoder_norm_self", block.dec_ln[0])
              + ln_params("decoder_norm_cross", block.dec_ln[1])
              + ln_params("decoder_norm_feed_forward", block.dec_ln[2])
              + ln_params("decoder_norm", block.dec_ln[3]))
    save_case("attention", params, {"own": own, "other": other}, pairs)


# ----------------------------------------------------------------------------------------------
# DCP's DGCNN (get_graph_feature with cat(x_j, x_i), 1x1 Conv2d + BatchNorm2d + ReLU, max over
# the k neighbours after each, concat, Conv2d + BN + ReLU), on a given kNN index, after
# TAX-Pose's mean-centring.
def knn_index(points, k):
    """[B, N, 3] -> [B, N, k] nearest neighbours (self included), by squared distance."""
    d = torch.cdist(points, points)
    return d.topk(k, dim=-1, largest=False).indices


class DcpDgcnn(torch.nn.Module):
    def __init__(self, channels, emb):
        super().__init__()
        widths = [6] + channels
        self.convs = torch.nn.ModuleList(
            [torch.nn.Conv2d(widths[i], widths[i + 1], 1, bias=False) for i in range(len(channels))])
        self.bns = torch.nn.ModuleList([torch.nn.BatchNorm2d(c) for c in channels])
        self.conv5 = torch.nn.Conv2d(sum(channels), emb, 1, bias=False)
        self.bn5 = torch.nn.BatchNorm2d(emb)

    def forward(self, x, idx):
        # x: [B, N, 3], idx: [B, N, k]
        b, n, c = x.shape
        k = idx.shape[-1]
        x = x - x.mean(dim=1, keepdim=True)
        flat = (idx + torch.arange(b).view(-1, 1, 1) * n).view(-1)
        feature = x.reshape(b * n, c)[flat].view(b, n, k, c)
        centre = x.view(b, n, 1, c).repeat(1, 1, k, 1)
        h = torch.cat((feature, centre), dim=3).permute(0, 3, 1, 2)  # [B, 2C, N, k]
        pooled = []
        for conv, bn in zip(self.convs, self.bns):
            h = torch.relu(bn(conv(h)))
            pooled.append(h.max(dim=-1, keepdim=True)[0])
        y = torch.relu(self.bn5(self.conv5(torch.cat(pooled, dim=1))))  # [B, emb, N, 1]
        return y.squeeze(-1).transpose(1, 2)  # [B, N, emb]


def conv_weight(t):
    return t.detach().reshape(t.shape[0], t.shape[1]).t().contiguous()


def case_dgcnn():
    torch.manual_seed(5)
    gen = torch.Generator().manual_seed(105)
    b, n, k, channels, emb = 2, 16, 6, [8, 8, 12, 16], 24
    net = DcpDgcnn(channels, emb)
    randomise_batch_norms(net, gen)
    net.train()
    points = (torch.rand(b, n, 3, generator=gen) + torch.tensor([0.5, -0.2, 0.1])).requires_grad_(True)
    idx = knn_index(points.detach(), k)
    y = net(points, idx)
    loss, pairs = loss_of({"y": y.reshape(b * n, emb)}, gen)
    loss.backward()
    params = []
    for i, (conv, bn) in enumerate(zip(net.convs, net.bns)):
        params.append((f"convs.{i}.weight", conv.weight, conv_weight))
        params += batch_norm_params(f"norms.{i}", bn)
    params.append(("embedding.weight", net.conv5.weight, conv_weight))
    params += batch_norm_params("embedding_norm", net.bn5)
    save_case("dgcnn", params, {"points": points, "knn": idx.reshape(b, n * k)}, pairs,
              extra={"config.sizes": torch.tensor([b, n, k, emb] + channels)})


# ----------------------------------------------------------------------------------------------
# PointNet++ as PyG's pointnet2_segmentation example (HACMan's backbone): SAModule =
# PointNetConv(MLP, add_self_loops=False) with max aggregation over fixed-size groups,
# GlobalSAModule = MLP(cat(x, pos)) + global_max_pool, FPModule = knn_interpolate + MLP.
# Groups are built here (FPS + the k nearest points) so that both sides see the same indices.
def farthest_points(pos, count):
    chosen = [0]
    d = ((pos - pos[0]) ** 2).sum(-1)
    for _ in range(count - 1):
        nxt = int(d.argmax())
        chosen.append(nxt)
        d = torch.minimum(d, ((pos - pos[nxt]) ** 2).sum(-1))
    return torch.tensor(chosen)


def case_pointnet2():
    from torch_geometric.nn import MLP, PointNetConv, global_max_pool

    torch.manual_seed(6)
    gen = torch.Generator().manual_seed(106)
    b, n, s, k, c_in = 2, 32, 8, 6, 3
    pos = torch.rand(b * n, 3, generator=gen)
    x = torch.randn(b * n, c_in, generator=gen, requires_grad=True)
    batch = torch.arange(b).repeat_interleave(n)
    centroids, groups = [], []
    for cloud in range(b):
        p = pos[cloud * n:(cloud + 1) * n]
        idx = farthest_points(p, s)
        near = torch.cdist(p[idx], p).topk(k, dim=-1, largest=False).indices
        centroids.append(idx + cloud * n)
        groups.append(near + cloud * n)
    centroids = torch.cat(centroids)          # [B*S]
    groups = torch.cat(groups)                # [B*S, k]
    target = torch.arange(b * s).repeat_interleave(k)
    edge_index = torch.stack([groups.reshape(-1), target], 0)  # source j (dense), target i (centroid)

    sa_mlp = MLP([c_in + 3, 8, 8, 16])
    sa = PointNetConv(sa_mlp, add_self_loops=False)
    global_mlp = MLP([16 + 3, 16, 32])
    fp_global = MLP([32 + 16, 16])
    fp_dense = MLP([16 + c_in, 16, 16])
    for m in (sa_mlp, global_mlp, fp_global, fp_dense):
        randomise_batch_norms(m, gen)
        m.train()

    pos_s = pos[centroids]
    x_sa = sa((x, x[centroids]), (pos, pos_s), edge_index)                 # [B*S, 16]
    batch_s = batch[centroids]
    x_global = global_max_pool(global_mlp(torch.cat([x_sa, pos_s], 1)), batch_s)  # [B, 32]
    x_fp1 = fp_global(torch.cat([x_global[batch_s], x_sa], 1))            # k = 1: copy
    # knn_interpolate (k = 3) from the centroids to the dense points, PyG's formula.
    dense_near = []
    for cloud in range(b):
        d = torch.cdist(pos[cloud * n:(cloud + 1) * n], pos_s[cloud * s:(cloud + 1) * s])
        dense_near.append(d.topk(3, dim=-1, largest=False).indices + cloud * s)
    dense_near = torch.cat(dense_near)        # [B*N, 3]
    sq = ((pos_s[dense_near] - pos[:, None, :]) ** 2).sum(-1)            # [B*N, 3]
    w = 1.0 / torch.clamp(sq, min=1e-16)
    interp = (x_fp1[dense_near] * w[..., None]).sum(1) / w.sum(1, keepdim=True)
    y = fp_dense(torch.cat([interp, x], 1))                               # [B*N, 16]

    loss, pairs = loss_of({"sa": x_sa, "global": x_global, "y": y}, gen)
    loss.backward()
    params = (mlp_params("sa.mlp.", sa_mlp) + mlp_params("global.mlp.", global_mlp)
              + mlp_params("fp_global.mlp.", fp_global) + mlp_params("fp_dense.mlp.", fp_dense))
    save_case("pointnet2", params,
              {"x": x, "pos": pos, "centroids": centroids, "groups": groups,
               "dense_near": dense_near, "dense_sq_dist": sq},
              pairs, extra={"config.sizes": torch.tensor([b, n, s, k, c_in])})


if __name__ == "__main__":
    cases = {
        "mlp": case_mlp,
        "gat_concat": lambda: case_gat("gat_concat", heads=2, out_channels=3, concat=True, seed=2),
        "gat_mean": lambda: case_gat("gat_mean", heads=3, out_channels=4, concat=False, seed=3),
        "attention": case_attention,
        "dgcnn": case_dgcnn,
        "pointnet2": case_pointnet2,
    }
    wanted = sys.argv[1:] or list(cases)
    for name in wanted:
        cases[name]()
