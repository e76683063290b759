"""VectorEnv: the same bits as gymnasium's SyncVectorEnv over ClothEnvs of the same seeds
(autoresets included), its spaces, and its step releasing the GIL."""

import threading
import time

import gymnasium as gym
import numpy as np
import pytest

import clothcorr


def run(env, actions, seed):
    obs, info = env.reset(seed=seed)
    out = [(obs, None)]
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        out.append((obs, (rew, term, trunc, info["distance_mm"])))
    return out


@pytest.mark.parametrize("action", ["pick-place", "hybrid"])
def test_vector_equals_single_envs(action):
    kwargs = dict(points=48, horizon=2, action=action)
    vec = clothcorr.VectorEnv(num_envs=2, **kwargs)
    sync = gym.vector.SyncVectorEnv([lambda: clothcorr.ClothEnv(**kwargs)] * 2)
    assert vec.single_observation_space == sync.single_observation_space
    assert vec.single_action_space == sync.single_action_space
    vec.action_space.seed(3)
    # Horizon 2 and five steps: each environment autoresets once (seeds from np_random).
    actions = [vec.action_space.sample() for _ in range(5)]
    a, b = run(vec, actions, seed=20), run(sync, actions, seed=20)
    for (oa, ra), (ob, rb) in zip(a, b):
        assert oa.keys() == ob.keys()
        for k in oa:
            assert oa[k].dtype == ob[k].dtype and np.array_equal(oa[k], ob[k]), k
        if ra is not None:
            for x, y in zip(ra, rb):
                assert np.array_equal(np.asarray(x), np.asarray(y))
    assert vec.observation_space.contains(a[-1][0])


def test_vector_spaces_and_render():
    vec = clothcorr.VectorEnv(num_envs=3, points=16, render_mode="rgb_array")
    obs, info = vec.reset(seed=[4, 5, 6])
    assert obs["cloud"].shape == (3, 16, 3)
    assert list(info["episode_seed"]) == [4, 5, 6]
    assert vec.observation_space.contains(obs)
    assert vec.action_space.shape == (3, 2, 3)
    pictures = vec.render()
    assert len(pictures) == 3 and pictures[0].shape == (200, 200, 3)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP


def test_step_releases_the_gil():
    vec = clothcorr.VectorEnv(num_envs=2, points=16)
    vec.reset(seed=0)
    state = vec.state(0)
    action = np.stack([np.stack([state["positions"][0], np.zeros(3, np.float32)])] * 2)
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    thread = threading.Thread(target=count)
    thread.start()
    t0 = time.perf_counter()
    vec.step(action)
    t1 = time.perf_counter()
    stop.set()
    thread.join()
    during = [t for t in ticks if t0 < t < t1]
    # A step holding the GIL would let the counter run at most once or twice.
    assert t1 - t0 > 0.02 and len(during) >= 5, (t1 - t0, len(during))
