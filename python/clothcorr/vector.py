"""``VectorEnv``: several cloth environments stepped together in Rust threads (rayon), the
GIL released for the whole step, as gymnasium's ``VectorEnv`` with next-step autoreset.

It gives the same bits as gymnasium's ``SyncVectorEnv`` over ``ClothEnv``s of the same
configuration and seeds (python/tests/test_vector.py).
"""

from __future__ import annotations

import inspect

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as _GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _clothcorr
from .env import SEED_BOUND, ClothEnv, _config, _rebuild, action_space, observation_space, step_core


class VectorEnv(_GymVectorEnv):
    """``num_envs`` cloth environments of one configuration (``ClothEnv``'s arguments).

    Sub-environment ``k`` reset with ``seed=s`` runs episode ``s + k`` (a list of seeds gives
    each its own); later episodes (the autoresets) draw their seeds from each environment's
    own ``np_random``, as ``ClothEnv`` does.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 4,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 2, render_mode: str | None = None, **kwargs):
        if int(num_envs) < 1:
            raise _clothcorr.ClothcorrError(f"num_envs={num_envs}: pass 1 or more")
        if render_mode is not None and render_mode != "rgb_array":
            raise _clothcorr.ClothcorrError(f"render_mode={render_mode!r}: pass None or 'rgb_array'")
        # The settings and their defaults are ClothEnv's.
        params = inspect.signature(ClothEnv.__init__).parameters
        unknown = set(kwargs) - set(params) | ({"self", "render_mode"} & set(kwargs))
        if unknown:
            raise _clothcorr.ClothcorrError(f"unknown arguments {sorted(unknown)}")
        full = {k: p.default for k, p in params.items() if k not in ("self", "render_mode")}
        full.update(kwargs)
        self._kwargs = dict(full, num_envs=int(num_envs), render_mode=render_mode)
        config = _config(
            full["task"], full["horizon"], full["generator"], full["max_goal_folds"],
            full["points"], full["goal"], full["depth"], full["corrnet_weights"],
        )
        self.num_envs = int(num_envs)
        self._core = _clothcorr.CoreEnv(config, self.num_envs)
        self.spec_dict = self._core.spec()
        self._action = full["action"]
        self.single_observation_space = observation_space(self.spec_dict)
        self.single_action_space = action_space(self.spec_dict, self._action)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._rngs = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._steps = np.zeros(self.num_envs, dtype=np.int64)

    def __reduce__(self):
        return (_rebuild, (type(self), self._kwargs))

    def _episode_seed(self, k: int, seed: int | None) -> int:
        """The episode seed of environment `k` (and its ``np_random``, as ``ClothEnv``)."""
        if seed is not None:
            self._rngs[k], _ = seeding.np_random(int(seed))
            return int(seed)
        if self._rngs[k] is None:
            self._rngs[k], _ = seeding.np_random()
        return int(self._rngs[k].integers(0, SEED_BOUND))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=None if isinstance(seed, (list, tuple)) else (None if seed is None else int(seed)))
        if options:
            raise _clothcorr.ClothcorrError(f"reset options {sorted(options)}: none are known")
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise _clothcorr.ClothcorrError(
                    f"{len(seeds)} seeds for {self.num_envs} environments"
                )
        episodes = [self._episode_seed(k, s) for k, s in enumerate(seeds)]
        obs = self._core.reset(episodes)
        self._autoreset[:] = False
        self._steps[:] = 0
        info = {
            "episode_seed": np.array(episodes, dtype=np.uint64),
            "_episode_seed": np.ones(self.num_envs, dtype=np.bool_),
        }
        return obs, info

    def step(self, actions):
        resets = [
            self._episode_seed(k, None) if self._autoreset[k] else None
            for k in range(self.num_envs)
        ]
        obs, rewards, terminated, truncated, distance = step_core(
            self._core, self._action, actions, resets
        )
        rewards = rewards.astype(np.float64)
        self._steps = np.where(self._autoreset, 0, self._steps + 1)
        self._autoreset = truncated | terminated
        ones = np.ones(self.num_envs, dtype=np.bool_)
        info = {
            "distance_mm": distance.astype(np.float64),
            "_distance_mm": ones,
            "step": self._steps.copy(),
            "_step": ones.copy(),
        }
        return obs, rewards, terminated, truncated, info

    def render(self):
        """Every environment's picture, a tuple of ``(H, W, 3)`` uint8."""
        if self.render_mode is None:
            return None
        return tuple(self._core.render(k) for k in range(self.num_envs))

    def state(self, k: int) -> dict:
        """Environment `k`'s full state (**privileged**), as ``ClothEnv.state``."""
        return self._core.state(int(k))
