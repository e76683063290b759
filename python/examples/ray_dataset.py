"""Generate a dataset of cloth transitions across Ray workers with Ray Data.

Each row is one episode's first transition: the observation (the camera's visible cloud and
the true flow to the goal), a pick-and-place drawn from the episode's seed (a random observed
point moved by up to 10 cm in the table plane), its reward and the distance to the goal
after it. The environment is shipped to the workers by pickling (it is rebuilt there from
its configuration), and every row is a pure function of its seed, so the dataset is the same
whatever the number of workers.

    python python/examples/ray_dataset.py --episodes 8 --out out/ray_dataset
"""

from __future__ import annotations

import argparse

import numpy as np

import clothcorr


def transition(env: clothcorr.ClothEnv, seed: int) -> dict:
    """The first transition of episode `seed` under the seeded random pick-and-place."""
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pick = obs["cloud"][rng.integers(len(obs["cloud"]))]
    place = pick + np.append(rng.uniform(-0.1, 0.1, 2), 0.0).astype(np.float32)
    place[2] = 0.0
    action = np.clip(np.stack([pick, place]), env.action_space.low, env.action_space.high)
    _, reward, terminated, truncated, after = env.step(action)
    return {
        "seed": seed,
        "cloud": obs["cloud"],
        "flow": obs["flow"],
        "action": action,
        "reward": reward,
        "distance_before_mm": info["distance_mm"],
        "distance_after_mm": after["distance_mm"],
    }


def rollouts(batch: dict, env: clothcorr.ClothEnv) -> dict:
    """A Ray Data batch of seeds (`id`) → their transitions, columns stacked."""
    rows = [transition(env, int(seed)) for seed in batch["id"]]
    return {key: np.stack([np.asarray(r[key]) for r in rows]) for key in rows[0]}


def generate(episodes: int, points: int = 64, concurrency: int = 2):
    """The Ray dataset of `episodes` transitions (Ray must be initialised)."""
    import ray

    env = clothcorr.ClothEnv(points=points)
    return ray.data.range(episodes).map_batches(
        rollouts, fn_kwargs={"env": env}, batch_size=2, concurrency=concurrency
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--points", type=int, default=64)
    parser.add_argument("--out", default="out/ray_dataset")
    args = parser.parse_args()
    import ray

    ray.init()
    ds = generate(args.episodes, args.points)
    ds.write_parquet(args.out)
    print(f"wrote {args.episodes} transitions to {args.out}")


if __name__ == "__main__":
    main()
