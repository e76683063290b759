#!/usr/bin/env python3
"""PyTorch reference timings of HAC-Cloth's networks and TD3 update, in plain torch (no PyG).

The backbone is HACMan's PointNet++ segmentation net exactly as clothcorr-nets'
`PointNet2Segmentation` (crates/clothcorr-nets/src/models/hac.rs, layers/pointnet2.rs):
SA [C+3, 64, 64, 128] (ratio 0.2, radius 0.2 m, groups of 64), SA [131, 128, 128, 256]
(ratio 0.25, radius 0.4 m), global SA [259, 256, 512, 1024], FP [1280, 256, 256],
FP [384, 256, 128], FP [128 + C, 128, 128, 128]; every MLP is PyG's (Linear, BatchNorm1d, ReLU,
plain last layer); features and positions are multiplied by input_scale = 10 before the first
layer. An SA groups cat(x_j, p_j - p_i) over its ball and takes the max; the global SA centres
every cloud at the origin; an FP interpolates with normalised 1 / max(d², 1e-16) weights over the
3 nearest sparse points (the global one is broadcast) and mixes in the skip features.
`--width-divisor D` divides every hidden and output width of the SA/FP MLPs, the 128-wide output
and the heads' hidden widths by D (input channels unchanged), as `PointNet2Config::width_divisor`;
`--no-batch-norm` drops batch norm from the backbone's MLPs (`PointNet2Config::batch_norm =
false`, what clothcorr-rl's trainer and `cargo bench -p clothcorr-rl --bench td3` use).

Actor: backbone + per-point MLP [128/D, 128/D x 3, 3] (ReLU, no norm) + tanh. Critic: one
backbone + two heads Q1, Q2 [128/D + 3, 128/D x 3, 1] on cat(feature_i, action_i).

Timed, median of --runs (default 9) after 2 warm-ups, on --threads N (default 2), N = 400
points, C = 6 input channels ([xyz, flow]):
  hac-forward/dD/b1   one backbone forward at batch 1, eval mode, no_grad;
  hac-update/dD/bB    one full TD3 update at batch B: the target under no_grad (target actor and
                      target critic, both in eval mode, on s'; smoothing noise N(0, 0.2) clipped
                      to ±0.5, actions clamped to [-1, 1]; q' = min(Q1', Q2') per point;
                      V = Σ_i softmax(q'/0.1)_i q'_i; y = r + γ(1 - d) V, γ = 0.99); the critic
                      loss MSE(Q1, y) + MSE(Q2, y) at the taken point (the taken action given to
                      every point, its point's values read), backward, Adam step (lr 1e-4); the
                      actor loss -Σ_i softmax(Q1_i / 0.1).detach() Q1_i (mean over the batch) with
                      the actor's actions, backward through the critic (as Stable-Baselines3's
                      TD3, which HACMan uses: the critic's gradients are computed and discarded;
                      `--frozen-critic` turns them off), Adam step; Polyak τ = 0.005 on both
                      target nets (parameters; batch-norm statistics copied);
  hac-critic/dD/bB    the critic-only update (target + critic step: TD3's delayed-policy steps).
The index structures (farthest point sampling, ball query, 3-NN interpolation weights) are built
once per batch, outside the timed region, on random towel-like clouds (xy uniform in ±0.15 m,
z in 0..2 cm); the Rust bench reports its host-side index cost separately. `hac-index/bB` is the
time of this script's batched torch version of them, for reference only.

Run: /work/pyref/bin/python scripts/reference/bench_hac_torch.py
         [--width-divisor 1,2,4] [--batch 16,32,64] [--threads 2] [--runs 9] [--points 400]
         [--frozen-critic] [--no-batch-norm]
(--width-divisor and --batch take one value or a comma-separated list; default 1 and 64.)
"""

import argparse
import copy
import time

import torch
import torch.nn.functional as F

IN_CHANNELS = 6
RATIOS = (0.2, 0.25)
RADII = (0.2, 0.4)
GROUP = 64
INPUT_SCALE = 10.0
TEMPERATURE = 0.1
GAMMA = 0.99
TAU = 0.005
NOISE, NOISE_CLIP = 0.2, 0.5
LR = 1e-4


class PygMlp(torch.nn.Module):
    """PyG's MLP: Linear + BatchNorm1d + ReLU per layer, the last layer plain; `norm=False`: no
    batch norm (the heads)."""

    def __init__(self, widths, norm=True):
        super().__init__()
        self.lins = torch.nn.ModuleList(
            torch.nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.norms = torch.nn.ModuleList(
            torch.nn.BatchNorm1d(b) for b in widths[1:-1]) if norm else None

    def forward(self, x):
        shape = x.shape
        h = x.reshape(-1, shape[-1])
        for l, lin in enumerate(self.lins):
            h = lin(h)
            if l + 1 == len(self.lins):
                break
            if self.norms is not None:
                h = self.norms[l](h)
            h = F.relu(h)
        return h.reshape(*shape[:-1], h.shape[-1])


def keep(n, ratio):
    return min(max(int(torch.tensor(n * ratio, dtype=torch.float32).ceil()), 1), n)


def fps(points, n, gen):
    """Batched farthest point sampling [B, P, 3] -> [B, n], first index drawn from `gen`."""
    b, p, _ = points.shape
    idx = torch.empty(b, n, dtype=torch.long)
    idx[:, 0] = torch.randint(p, (b,), generator=gen)
    dist = torch.full((b, p), float("inf"))
    rows = torch.arange(b)
    for k in range(1, n):
        last = points[rows, idx[:, k - 1]]
        dist = torch.minimum(dist, ((points - last[:, None]) ** 2).sum(-1))
        idx[:, k] = dist.argmax(1)
    return idx


def ball_query(points, centres, radius, k):
    """PointNet++'s ball query: per centre the first k points (index order) with d² < r², padded
    with the first hit. [B, P, 3], [B, Q, 3] -> [B, Q, k]."""
    d2 = torch.cdist(centres, points) ** 2
    inside = d2 < radius * radius
    p = points.shape[1]
    order = torch.where(inside, torch.arange(p), p)
    first = order.sort(-1).values[..., :k]
    pad = first[..., :1].expand_as(first)
    first = torch.where(first == p, pad, first)
    return torch.where(first == p, d2.argmin(-1, keepdim=True).expand_as(first), first)


def three_nn(known, queries, k=3):
    """Neighbours [B, Q, k] of each query among `known` and their normalised 1/max(d², 1e-16)
    weights."""
    d2 = torch.cdist(queries, known) ** 2
    d2, nbr = d2.topk(min(k, known.shape[1]), dim=-1, largest=False)
    w = 1.0 / d2.clamp_min(1e-16)
    return nbr, w / w.sum(-1, keepdim=True)


def build_index(clouds, seed=0):
    """The flat (batch-stacked) index of clouds [B, N, 3], as `PointNet2Config::index`."""
    gen = torch.Generator().manual_seed(seed)
    b, n0, _ = clouds.shape
    n1 = keep(n0, RATIOS[0])
    n2 = keep(n1, RATIOS[1])
    rows = torch.arange(b)[:, None]
    s1 = fps(clouds, n1, gen)
    p1 = clouds[rows, s1]
    g1 = ball_query(clouds, p1, RADII[0], GROUP)
    s2 = fps(p1, n2, gen)
    p2 = p1[rows, s2]
    g2 = ball_query(p1, p2, RADII[1], GROUP)
    i2, w2 = three_nn(p2, p1)
    i1, w1 = three_nn(p1, clouds)
    off = lambda t, n: (t + (torch.arange(b) * n).view(b, *([1] * (t.dim() - 1)))).reshape(
        -1, *t.shape[2:])
    return {
        "dims": (b, n0, n1, n2),
        "sa1": (off(s1, n0), off(g1, n0)),
        "sa2": (off(s2, n1), off(g2, n1)),
        "sa3": (None, torch.arange(b * n2).view(b, n2)),
        "fp3": (torch.arange(b * n2)[:, None] // n2, torch.ones(b * n2, 1)),
        "fp2": (off(i2, n2), w2.reshape(-1, w2.shape[-1])),
        "fp1": (off(i1, n1), w1.reshape(-1, w1.shape[-1])),
    }


class SetAbstraction(torch.nn.Module):
    def __init__(self, widths, norm):
        super().__init__()
        self.mlp = PygMlp(widths, norm)

    def forward(self, x, pos, index):
        centroids, groups = index
        q, k = groups.shape
        centres = pos[centroids] if centroids is not None else pos.new_zeros(q, 3)
        rel = pos[groups] - centres[:, None]
        h = self.mlp(torch.cat([x[groups], rel], -1).reshape(q * k, -1))
        return h.reshape(q, k, -1).amax(1), centres


class FeaturePropagation(torch.nn.Module):
    def __init__(self, widths, norm):
        super().__init__()
        self.mlp = PygMlp(widths, norm)

    def forward(self, sparse, skip, index):
        nbr, w = index
        interp = (sparse[nbr] * w[..., None]).sum(1)
        return self.mlp(torch.cat([interp, skip], -1))


def div(c, d):
    if c % d:
        raise SystemExit(f"width {c} is not divisible by --width-divisor {d}")
    return c // d


class PointNet2Segmentation(torch.nn.Module):
    def __init__(self, c=IN_CHANNELS, d=1, norm=True):
        super().__init__()
        w = lambda x: div(x, d)
        self.sa1 = SetAbstraction([c + 3, w(64), w(64), w(128)], norm)
        self.sa2 = SetAbstraction([w(128) + 3, w(128), w(128), w(256)], norm)
        self.sa3 = SetAbstraction([w(256) + 3, w(256), w(512), w(1024)], norm)
        self.fp3 = FeaturePropagation([w(1024) + w(256), w(256), w(256)], norm)
        self.fp2 = FeaturePropagation([w(256) + w(128), w(256), w(128)], norm)
        self.fp1 = FeaturePropagation([w(128) + c, w(128), w(128), w(128)], norm)
        self.out_channels = w(128)

    def forward(self, features, positions, index):
        b, n, c = features.shape
        x0 = features.reshape(b * n, c) * INPUT_SCALE
        p0 = positions.reshape(b * n, 3) * INPUT_SCALE
        x1, p1 = self.sa1(x0, p0, index["sa1"])
        x2, p2 = self.sa2(x1, p1, index["sa2"])
        x3, _ = self.sa3(x2, p2, index["sa3"])
        f2 = self.fp3(x3, x2, index["fp3"])
        f1 = self.fp2(f2, x1, index["fp2"])
        f0 = self.fp1(f1, x0, index["fp1"])
        return f0.reshape(b, n, -1)


class Actor(torch.nn.Module):
    def __init__(self, d, norm):
        super().__init__()
        self.backbone = PointNet2Segmentation(d=d, norm=norm)
        h = self.backbone.out_channels
        self.head = PygMlp([h, h, h, h, 3], norm=False)

    def forward(self, features, positions, index):
        return torch.tanh(self.head(self.backbone(features, positions, index)))


class Critic(torch.nn.Module):
    def __init__(self, d, norm):
        super().__init__()
        self.backbone = PointNet2Segmentation(d=d, norm=norm)
        h = self.backbone.out_channels
        self.q1 = PygMlp([h + 3, h, h, h, 1], norm=False)
        self.q2 = PygMlp([h + 3, h, h, h, 1], norm=False)

    def forward(self, features, positions, actions, index):
        x = torch.cat([self.backbone(features, positions, index), actions], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def random_clouds(b, n, gen):
    xy = (torch.rand(b, n, 2, generator=gen) - 0.5) * 0.3
    z = torch.rand(b, n, 1, generator=gen) * 0.02
    return torch.cat([xy, z], -1)


def observation(b, n, gen):
    pos = random_clouds(b, n, gen)
    flow = (torch.rand(b, n, 3, generator=gen) - 0.5) * 0.2
    return torch.cat([pos, flow], -1), pos


class Td3:
    def __init__(self, d, frozen_critic, norm=True):
        self.actor, self.critic = Actor(d, norm), Critic(d, norm)
        self.actor_target = copy.deepcopy(self.actor).eval()
        self.critic_target = copy.deepcopy(self.critic).eval()
        for p in [*self.actor_target.parameters(), *self.critic_target.parameters()]:
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=LR)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=LR)
        self.frozen_critic = frozen_critic

    def critic_step(self, batch):
        s, s2 = batch["s"], batch["s2"]
        with torch.no_grad():
            a2 = self.actor_target(*s2)
            noise = (torch.randn_like(a2) * NOISE).clamp(-NOISE_CLIP, NOISE_CLIP)
            a2 = (a2 + noise).clamp(-1.0, 1.0)
            q1, q2 = self.critic_target(s2[0], s2[1], a2, s2[2])
            q = torch.minimum(q1, q2)
            v = (torch.softmax(q / TEMPERATURE, dim=1) * q).sum(1)
            y = batch["r"] + GAMMA * (1.0 - batch["d"]) * v
        b, n = batch["point"].shape[0], s[0].shape[1]
        actions = batch["a"][:, None].expand(b, n, 3)
        q1, q2 = self.critic(s[0], s[1], actions, s[2])
        rows = torch.arange(b)
        loss = F.mse_loss(q1[rows, batch["point"]], y) + F.mse_loss(q2[rows, batch["point"]], y)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()

    def actor_step(self, batch):
        s = batch["s"]
        if self.frozen_critic:
            for p in self.critic.parameters():
                p.requires_grad_(False)
        a = self.actor(*s)
        q1, _ = self.critic(s[0], s[1], a, s[2])
        w = torch.softmax(q1 / TEMPERATURE, dim=1).detach()
        loss = -(w * q1).sum(1).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        if self.frozen_critic:
            for p in self.critic.parameters():
                p.requires_grad_(True)

    @torch.no_grad()
    def polyak(self):
        for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            for p, t in zip(net.parameters(), target.parameters()):
                t.lerp_(p, TAU)
            for b, t in zip(net.buffers(), target.buffers()):
                t.copy_(b)

    def update(self, batch):
        self.critic_step(batch)
        self.actor_step(batch)
        self.polyak()


def median_ms(f, runs):
    f()
    f()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return sorted(times)[runs // 2]


def ints(text):
    return [int(v) for v in text.split(",") if v]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width-divisor", type=ints, default=[1])
    ap.add_argument("--batch", type=ints, default=[64])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--frozen-critic", action="store_true")
    ap.add_argument("--no-batch-norm", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    n = args.points
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {n} points, "
          f"C = {IN_CHANNELS}, median of {args.runs} after 2 warm-ups"
          + (", frozen critic in the actor step" if args.frozen_critic else "")
          + (", no batch norm" if args.no_batch_norm else ", batch norm"))
    norm = not args.no_batch_norm
    for d in args.width_divisor:
        backbone = PointNet2Segmentation(d=d, norm=norm).eval()
        params = sum(p.numel() for p in backbone.parameters())
        feats, pos = observation(1, n, gen)
        index = build_index(pos)
        with torch.no_grad():
            ms = median_ms(lambda: backbone(feats, pos, index), args.runs)
        print(f"hac-forward/d{d}/b1   {ms:.2f} ms   ({params} backbone parameters)")
        for b in args.batch:
            f, p = observation(b, n, gen)
            f2, p2 = observation(b, n, gen)
            t = time.perf_counter()
            batch = {
                "s": (f, p, build_index(p, 1)),
                "s2": (f2, p2, build_index(p2, 2)),
                "point": torch.randint(n, (b,), generator=gen),
                "a": torch.rand(b, 3, generator=gen) * 2 - 1,
                "r": -torch.rand(b, generator=gen) * 0.05,
                "d": (torch.rand(b, generator=gen) < 0.1).float(),
            }
            index_ms = (time.perf_counter() - t) * 1e3 / 2
            td3 = Td3(d, args.frozen_critic, norm)
            ms = median_ms(lambda: td3.update(batch), args.runs)
            print(f"hac-update/d{d}/b{b}   {ms:.1f} ms")
            ms = median_ms(lambda: td3.critic_step(batch), args.runs)
            print(f"hac-critic/d{d}/b{b}   {ms:.1f} ms")
            print(f"hac-index/b{b}   {index_ms:.1f} ms   (torch, once per observation batch)")


if __name__ == "__main__":
    main()
