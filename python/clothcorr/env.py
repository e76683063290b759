"""``ClothEnv``: the cloth environment as a gymnasium ``Env`` over the Rust core.

One step is one pick-and-place of the simulated towel; the observation is what the depth
camera sees, the reward the decrease of the mean particle distance to the goal in cm. An
episode is truncated at its horizon and terminated when an action leaves the towel where the
camera sees none of it (the observation's arrays are then zeros). docs/python.md has it all.
"""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _clothcorr

#: The goal inputs (``goal=``) and the observation key each adds.
GOAL_KEYS = {"gt": "flow", "estimated": "flow", "goal-points": "goal_cloud", "none": None}

#: The action kinds (``action=``).
ACTIONS = ("pick-place", "hybrid")

#: Episode seeds are drawn below this (the Rust environment takes a u64; numpy's integers
#: take an int64 bound).
SEED_BOUND = 2**63


def _config(
    task: str,
    horizon: int,
    generator: str,
    max_goal_folds: int,
    points: int,
    goal: str,
    depth: bool,
    corrnet_weights: str | None,
) -> str:
    """The core's configuration as JSON (its keys are the Rust structs')."""
    if goal not in GOAL_KEYS:
        raise _clothcorr.ClothcorrError(
            f"goal={goal!r}: pass one of {', '.join(map(repr, GOAL_KEYS))}"
        )
    config: dict[str, Any] = {
        "env": {
            "task": task,
            "horizon": int(horizon),
            "generator": generator,
            "max_goal_folds": int(max_goal_folds),
        },
        "points": int(points),
        "goal": goal,
        "depth": bool(depth),
    }
    if corrnet_weights is not None:
        config["corrnet_weights"] = str(corrnet_weights)
    return json.dumps(config)


def observation_space(spec: dict) -> spaces.Dict:
    """The observation space of one environment of `spec` (the core's)."""
    n = spec["points"]
    inf = np.float32(np.inf)
    items = {"cloud": spaces.Box(-inf, inf, shape=(n, 3), dtype=np.float32)}
    if spec["goal_key"] is not None:
        items[spec["goal_key"]] = spaces.Box(-inf, inf, shape=(n, 3), dtype=np.float32)
    if spec["depth"]:
        items["depth"] = spaces.Box(
            np.float32(0), inf, shape=(spec["height"], spec["width"]), dtype=np.float32
        )
    return spaces.Dict(items)


def action_space(spec: dict, action: str) -> spaces.Space:
    """The action space of one environment: pick and place points inside the workspace
    (``(2, 3)``, m), or the hybrid point index and motion."""
    if action == "pick-place":
        low = np.array([spec["workspace_min"]] * 2, dtype=np.float32)
        high = np.array([spec["workspace_max"]] * 2, dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32)
    if action == "hybrid":
        return spaces.Dict(
            {
                "point": spaces.Discrete(spec["points"]),
                "motion": spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
            }
        )
    raise _clothcorr.ClothcorrError(
        f"action={action!r}: pass one of {', '.join(map(repr, ACTIONS))}"
    )


def step_core(core, action_kind: str, actions: Any, resets: list) -> tuple:
    """Steps a core of ``core.count`` environments with a batch of actions."""
    n = core.count
    if action_kind == "pick-place":
        a = np.asarray(actions, dtype=np.float32)
        # (n, 2, 3), or (n, arms, 2, 3) for several arms at once (what Policy.act returns).
        if a.shape[:1] != (n,) or a.shape[-2:] != (2, 3) or a.ndim not in (3, 4):
            shape = a.shape[1:] if n == 1 and a.ndim else a.shape
            want = "(2, 3) or (arms, 2, 3)" if n == 1 else f"({n}, 2, 3) or ({n}, arms, 2, 3)"
            raise _clothcorr.ClothcorrError(
                f"action: shape {shape}, expected {want} (pick, place; m)"
            )
        return core.step_pick_place(np.ascontiguousarray(a), resets)
    point = np.asarray(actions["point"]).reshape(-1)
    if point.shape != (n,) or not np.issubdtype(point.dtype, np.integer):
        raise _clothcorr.ClothcorrError(
            f"action['point']: {point!r} is not {n} integer point index(es)"
        )
    motion = np.asarray(actions["motion"], dtype=np.float32).reshape(-1)
    if motion.shape != (3 * n,):
        raise _clothcorr.ClothcorrError(
            f"action['motion']: {motion.size} values, expected {3 * n} (3 per environment)"
        )
    return core.step_hybrid(
        [int(p) for p in point], np.ascontiguousarray(motion.reshape(n, 3)), resets
    )


class ClothEnv(gym.Env):
    """The cloth environment (gymnasium ``Env``).

    Args:
        task: ``"fold"`` (flat start, a folded goal) or ``"smooth"`` (crumpled, folded or
            flipped start, the flat towel as goal).
        horizon: actions per episode (``truncated`` after the last).
        generator: the fold generator of the goals (``"wide"`` or ``"centre"``).
        max_goal_folds: most folds in a folding goal.
        points: points of the observed cloud (and of the goal cloud).
        goal: the goal input: ``"gt"`` (the true flow, key ``flow``; privileged),
            ``"estimated"`` (CorrNet's flow, key ``flow``; needs ``corrnet_weights``),
            ``"goal-points"`` (the goal's complete cloud, key ``goal_cloud``) or ``"none"``.
        depth: also observe the depth image (key ``depth``).
        action: ``"pick-place"`` (a ``(2, 3)`` array: pick and place points, m) or
            ``"hybrid"`` (HAC-Cloth's: ``{"point": i, "motion": (3,) in [-1, 1]}``).
        corrnet_weights: CorrNet's weights file for ``goal="estimated"``.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "fold",
        horizon: int = 2,
        generator: str = "wide",
        max_goal_folds: int = 1,
        points: int = 400,
        goal: str = "gt",
        depth: bool = False,
        action: str = "pick-place",
        corrnet_weights: str | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise _clothcorr.ClothcorrError(
                f"render_mode={render_mode!r}: pass None or 'rgb_array'"
            )
        self._kwargs = dict(
            task=task,
            horizon=horizon,
            generator=generator,
            max_goal_folds=max_goal_folds,
            points=points,
            goal=goal,
            depth=depth,
            action=action,
            corrnet_weights=corrnet_weights,
            render_mode=render_mode,
        )
        config = _config(task, horizon, generator, max_goal_folds, points, goal, depth, corrnet_weights)
        self._core = _clothcorr.CoreEnv(config, 1)
        self.spec_dict = self._core.spec()
        self.observation_space = observation_space(self.spec_dict)
        self.action_space = action_space(self.spec_dict, action)
        self._action = action
        self.render_mode = render_mode
        self._steps = 0

    # Pickling rebuilds the environment from its configuration (Ray ships environments so);
    # the episode in progress is not carried: reset the copy.
    def __reduce__(self):
        return (_rebuild, (type(self), self._kwargs))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts an episode. With ``seed`` the episode is the one of that seed (the same
        bits as the Rust environment's ``reset(seed)``); without, its seed is drawn from
        ``np_random``. ``options`` may hold ``{"episode_seed": s}`` to start episode ``s``
        without reseeding ``np_random``."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"episode_seed"}
        if unknown:
            raise _clothcorr.ClothcorrError(
                f"reset options {sorted(unknown)}: only 'episode_seed' is known"
            )
        if "episode_seed" in options:
            episode = int(options["episode_seed"])
        elif seed is not None:
            episode = int(seed)
        else:
            episode = int(self.np_random.integers(0, SEED_BOUND))
        if not 0 <= episode < 2**64:
            raise _clothcorr.ClothcorrError(f"seed {episode}: pass 0 to 2**64 - 1")
        obs = self._core.reset([episode])
        self._steps = 0
        return _unbatch(obs), self._info(episode)

    def step(self, action):
        batched = (
            np.asarray(action, dtype=np.float32)[None]
            if self._action == "pick-place"
            else action
        )
        obs, reward, terminated, truncated, distance = step_core(
            self._core, self._action, batched, [None]
        )
        self._steps += 1
        info = {"distance_mm": float(distance[0]), "step": self._steps}
        return _unbatch(obs), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        """The camera's shaded picture, ``(H, W, 3)`` uint8 (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        return self._core.render(0)

    def _info(self, episode: int) -> dict:
        state = self._core.state(0)
        return {"distance_mm": float(state["distance_mm"]), "step": 0, "episode_seed": episode}

    def state(self) -> dict:
        """The full state (**privileged**): ``positions``, ``velocities``, ``goal``, ``start``
        (``(P, 3)`` float32, m and m/s), ``distance_mm``, ``episode_seed``, ``steps``."""
        return self._core.state(0)

    def save_state(self, path: str, goal: bool = False) -> None:
        """Writes the current state (or the goal's) as a state file (``.npz``)."""
        self._core.save_state(0, str(path), goal)


def _unbatch(obs: dict) -> dict:
    return {k: v[0] for k, v in obs.items()}


def _rebuild(cls, kwargs):
    return cls(**kwargs)
