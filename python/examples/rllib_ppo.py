"""Register the cloth environment with RLlib and train PPO on it for one iteration.

RLlib's default models take a flat observation and a flat action, so the environment is
wrapped: the observation dict flattened (gymnasium's FlattenObservation), the `(2, 3)`
pick-and-place action taken as 6 numbers. The sizes are tiny: this shows the wiring (the
environment built from its registered name on a remote env runner, sampled, trained), not a
policy worth having.

    python python/examples/rllib_ppo.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import clothcorr


class FlatAction(gym.ActionWrapper):
    """The pick-and-place action as a flat `(6,)` box: pick then place, m."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.action_space
        self.action_space = gym.spaces.Box(box.low.reshape(-1), box.high.reshape(-1), dtype=np.float32)

    def action(self, action):
        return np.asarray(action, dtype=np.float32).reshape(2, 3)


def make_env(config: dict) -> gym.Env:
    """The environment RLlib builds on each env runner, from the registered name's config."""
    env = clothcorr.ClothEnv(**config)
    return FlatAction(gym.wrappers.FlattenObservation(env))


def build(points: int = 16, horizon: int = 2, env_runners: int = 1):
    """A PPO algorithm on tiny sizes (Ray must be initialised)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env("clothcorr", make_env)
    config = (
        PPOConfig()
        .environment("clothcorr", env_config={"points": points, "horizon": horizon})
        .env_runners(num_env_runners=env_runners, rollout_fragment_length=4)
        .training(train_batch_size=8, minibatch_size=4, num_epochs=1)
        .rl_module(model_config={"fcnet_hiddens": [16]})
        .debugging(seed=0)
    )
    return config.build_algo()


def main() -> None:
    import ray

    ray.init()
    algo = build()
    result = algo.train()
    steps = result["env_runners"]["num_env_steps_sampled_lifetime"]
    print(f"one PPO iteration: {steps} environment steps sampled")
    algo.stop()


if __name__ == "__main__":
    main()
