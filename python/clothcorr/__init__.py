"""clothcorr from Python: the cloth environment as gymnasium's ``Env`` (``ClothEnv``) and
``VectorEnv`` (``VectorEnv``, stepped in Rust threads without the GIL), the simulator, the
camera, the benchmark suites, the metrics and the policies.

>>> import clothcorr
>>> env = clothcorr.ClothEnv(task="fold", horizon=2)
>>> obs, info = env.reset(seed=0)
>>> obs["cloud"].shape
(400, 3)

Units are the simulator's: metres, the world frame (z up, table at z = 0, the towel centred
at the origin); distances in mm where the name says so. docs/python.md has the whole API.
"""

from __future__ import annotations

import json

import numpy as np

from . import _clothcorr
from ._clothcorr import (
    ClothcorrError,
    Policy,
    Simulator,
    Suite,
    load_state,
    policy_presets,
    suite_names,
)
from .env import ClothEnv
from .vector import VectorEnv

__version__ = _clothcorr.__version__

# `gymnasium.make("clothcorr/Cloth-v0", ...)` and `gymnasium.make_vec(..., vectorization_mode=
# "vector_entry_point")` build the environments by name (the arguments are ClothEnv's).
import gymnasium as _gym

if "clothcorr/Cloth-v0" not in _gym.registry:
    _gym.register(
        id="clothcorr/Cloth-v0",
        entry_point="clothcorr.env:ClothEnv",
        vector_entry_point="clothcorr.vector:VectorEnv",
    )

__all__ = [
    "ClothEnv",
    "VectorEnv",
    "ClothcorrError",
    "Policy",
    "Simulator",
    "Suite",
    "load_suite",
    "evaluate",
    "episode_metrics",
    "load_state",
    "save_state",
    "observe",
    "render",
    "particle_distance",
    "particle_distance_sym",
    "particle_distance_aligned",
    "policy_presets",
    "suite_names",
]


def load_suite(name: str, data: str = "data/suites") -> Suite:
    """The suite `name` from ``data/NAME`` (generated and cached there first when missing
    or stale), as ``clothcorr eval --suite NAME --data DATA`` loads it."""
    return _clothcorr.load_suite(name, str(data))


def evaluate(
    policy: Policy,
    suite: Suite | str,
    horizon: int | None = None,
    cases: int | None = None,
    seed: int = 0,
    data: str = "data/suites",
) -> dict:
    """Runs `policy` on every case of `suite` (or the first `cases`), cases in parallel, and
    returns what ``clothcorr eval --json`` writes, as a dict: ``suite``, ``policy``,
    ``privileged``, ``privileged_info``, ``policy_config``, ``horizon``, ``cases`` (one row
    each), ``summary``, ``wall_s``. The same seed gives the CLI's numbers bit for bit."""
    if isinstance(suite, str):
        suite = load_suite(suite, data)
    if isinstance(policy, str):
        policy = Policy.from_preset(policy)
    return json.loads(_clothcorr.evaluate_json(policy, suite, horizon, cases, int(seed)))


def _f32(a):
    """`a` as the C-ordered float32 array the core takes (None stays None)."""
    return None if a is None else np.ascontiguousarray(a, dtype=np.float32)


def particle_distance(achieved, goal, rows: int | None = None, cols: int | None = None) -> float:
    """Mean distance between corresponding particles of `achieved` and `goal` (``(P, 3)``
    positions, m, of the ``rows × cols`` towel, default 48 × 48), mm."""
    return _clothcorr.particle_distance(_f32(achieved), _f32(goal), rows, cols)


def particle_distance_sym(achieved, goal, rows: int | None = None, cols: int | None = None) -> float:
    """The particle distance minimised over the towel's symmetries (smoothing's), mm."""
    return _clothcorr.particle_distance_sym(_f32(achieved), _f32(goal), rows, cols)


def particle_distance_aligned(achieved, goal, rows: int | None = None, cols: int | None = None) -> float:
    """The particle distance after the least-squares rigid motion of `achieved` onto `goal` in the table plane (heights kept), mm."""
    return _clothcorr.particle_distance_aligned(_f32(achieved), _f32(goal), rows, cols)


def observe(positions, rows: int | None = None, cols: int | None = None, points: int | None = None, seed: int = 0) -> dict:
    """The depth camera's view of `positions`: ``depth`` (``(H, W)`` float32, m along the
    optical axis, 0 = background), ``visible`` (``(P,)`` bool) and ``cloud`` (the
    back-projected depth pixels, world frame, m; resampled to `points` with `seed`)."""
    return _clothcorr.observe(_f32(positions), rows, cols, points, int(seed))


def render(positions, rows: int | None = None, cols: int | None = None):
    """A shaded picture of `positions` through the camera, ``(H, W, 3)`` uint8."""
    return _clothcorr.render(_f32(positions), rows, cols)


def save_state(path: str, positions, velocities=None, rows: int | None = None, cols: int | None = None) -> None:
    """Writes a state file (``.npz``: positions, velocities, faces, rows, cols)."""
    _clothcorr.save_state(str(path), _f32(positions), _f32(velocities), rows, cols)


def episode_metrics(start, achieved, goal, rows: int | None = None, cols: int | None = None) -> dict:
    """Every metric of an episode's end state `achieved` against `goal` from `start`
    (``(P, 3)`` float32 positions of the ``rows × cols`` towel, default 48 × 48), as
    ``clothcorr eval``'s per-case rows: particle distances (mm), NI, coverage, covered area."""
    return json.loads(
        _clothcorr.episode_metrics_json(_f32(start), _f32(achieved), _f32(goal), rows, cols)
    )
