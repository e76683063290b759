"""Steps per second of clothcorr.VectorEnv with 1 and 2 environments, beside the Rust
VecEnv stepping the same actions (the `vec_env_steps` example of clothcorr-rl), and the
Python overhead per step.

Every configuration steps the same two alternating corner-to-centre pick-and-places with no
reset inside the timed loop, each step followed by the observation (400 points, the true
flow). The overhead is the wall time of ``VectorEnv.step`` minus the time the core spent in
the Rust environments with the GIL released (its ``rust_seconds`` counter), i.e. everything
Python and the binding add: argument checks, the numpy arrays in and out, the GIL hand-over.
Figures are medians of ``--repeats`` runs, Python and Rust runs interleaved.

    cargo build --release -p clothcorr-rl --example vec_env_steps
    python python/benchmarks/bench_env.py --rust target/release/examples/vec_env_steps
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time

import numpy as np

import clothcorr


def actions(t: int, n: int) -> np.ndarray:
    """Step `t`'s actions for `n` environments (the Rust example's `action(t)`)."""
    c = 0.14 if t % 2 == 0 else -0.14
    one = np.array([[c, c, 0.0], [0.0, 0.0, 0.0]], dtype=np.float32)
    return np.ascontiguousarray(np.broadcast_to(one, (n, 2, 3)))


def python_run(n: int, steps: int) -> tuple[float, float]:
    """(wall seconds, seconds in Rust) of `steps` VectorEnv steps of `n` environments."""
    env = clothcorr.VectorEnv(num_envs=n, horizon=steps + 1)
    env.reset(seed=0)
    batch = [actions(t, n) for t in range(steps)]
    rust0 = env._core.rust_seconds
    t0 = time.perf_counter()
    for a in batch:
        env.step(a)
    return time.perf_counter() - t0, env._core.rust_seconds - rust0


def rust_run(binary: str, n: int, steps: int) -> float:
    out = subprocess.run([binary, str(n), str(steps)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)["wall_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rust", help="the vec_env_steps example binary")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; {args.steps} steps per run, median of {args.repeats} runs")
    print(f"{'envs':>4} {'VectorEnv env-steps/s':>22} {'Rust VecEnv env-steps/s':>24}"
          f" {'ms per step':>12} {'overhead ms':>12} {'overhead %':>11}")
    for n in args.envs:
        walls, overheads, rusts = [], [], []
        for _ in range(args.repeats):
            wall, inside = python_run(n, args.steps)
            walls.append(wall)
            overheads.append(wall - inside)
            if args.rust:
                rusts.append(rust_run(args.rust, n, args.steps))
        wall, over = statistics.median(walls), statistics.median(overheads)
        rust = f"{n * args.steps / statistics.median(rusts):>24.2f}" if rusts else f"{'-':>24}"
        per = 1e3 * wall / args.steps
        over_ms = 1e3 * over / args.steps
        print(f"{n:>4} {n * args.steps / wall:>22.2f} {rust} {per:>12.1f}"
              f" {over_ms:>12.3f} {100 * over_ms / per:>10.2f}%")


if __name__ == "__main__":
    main()
