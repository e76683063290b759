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


if __name__ == "__main__":
    cases = {
        "mlp": case_mlp,
        "gat_concat": lambda: case_gat("gat_concat", heads=2, out_channels=3, concat=True, seed=2),
        "gat_mean": lambda: case_gat("gat_mean", heads=3, out_channels=4, concat=False, seed=3),
    }
    wanted = sys.argv[1:] or list(cases)
    for name in wanted:
        cases[name]()
