"""ClothEnv follows gymnasium's Env API: check_env passes in each observation and action
setting, observations lie in the space, seeds replay episodes bit for bit."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import clothcorr


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(goal="goal-points", depth=True, action="hybrid", points=64),
        dict(task="smooth", goal="none", points=32),
    ],
    ids=["pick-place-gt", "hybrid-goal-points-depth", "smooth-none"],
)
def test_check_env(kwargs):
    env = clothcorr.ClothEnv(render_mode="rgb_array", **kwargs)
    check_env(env)


def test_check_env_estimated_flow(models):
    env = clothcorr.ClothEnv(
        goal="estimated",
        corrnet_weights=str(models / "corrnet_visible_400.safetensors"),
        render_mode="rgb_array",
    )
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert obs["flow"].shape == (400, 3) and np.isfinite(obs["flow"]).all()


def test_spaces_and_shapes():
    env = clothcorr.ClothEnv(points=100, depth=True, render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    assert obs["cloud"].shape == (100, 3) and obs["cloud"].dtype == np.float32
    assert obs["flow"].shape == (100, 3)
    assert obs["depth"].shape == (200, 200) and obs["depth"].dtype == np.float32
    assert env.observation_space.contains(obs)
    assert info["episode_seed"] == 3 and info["distance_mm"] > 0
    picture = env.render()
    assert picture.shape == (200, 200, 3) and picture.dtype == np.uint8
    # The towel lies on the table, inside the workspace; the camera sees it from above.
    assert np.all(np.abs(obs["cloud"][:, :2]) < 0.5) and np.all(obs["cloud"][:, 2] > -0.01)
    assert obs["depth"].max() > 0.5


def test_episode_ends_at_the_horizon():
    env = clothcorr.ClothEnv(horizon=2, points=32)
    obs, _ = env.reset(seed=1)
    state = env.state()
    # Fold the corner particle onto the centre: a real action on the towel.
    pick = state["positions"][0]
    action = np.stack([pick, np.zeros(3, np.float32)])
    _, reward, terminated, truncated, info = env.step(action)
    assert isinstance(reward, float) and not terminated and not truncated
    assert info["step"] == 1
    _, _, _, truncated, info = env.step(action)
    assert truncated and info["step"] == 2


def test_seed_replays_the_episode():
    a, b = clothcorr.ClothEnv(points=50), clothcorr.ClothEnv(points=50)
    actions = a.action_space
    actions.seed(7)
    sampled = [actions.sample() for _ in range(2)]
    runs = []
    for env in (a, b):
        obs, _ = env.reset(seed=11)
        steps = [obs] + [env.step(x) for x in sampled]
        runs.append(steps)
    assert all(np.array_equal(runs[0][0][k], runs[1][0][k]) for k in runs[0][0])
    for (o1, r1, *_), (o2, r2, *_) in zip(runs[0][1:], runs[1][1:]):
        assert r1 == r2
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)


def test_unseeded_reset_draws_from_np_random():
    env = clothcorr.ClothEnv(points=16)
    env.reset(seed=5)
    _, first = env.reset()
    env.reset(seed=5)
    _, again = env.reset()
    assert first["episode_seed"] == again["episode_seed"] != 5


def test_registered_with_gymnasium():
    env = gym.make("clothcorr/Cloth-v0", points=16, render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["cloud"].shape == (16, 3)
    vec = gym.make_vec("clothcorr/Cloth-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       points=16)
    assert isinstance(vec.unwrapped, clothcorr.VectorEnv)
    assert vec.reset(seed=0)[0]["cloud"].shape == (2, 16, 3)


def test_towel_out_of_view_terminates():
    env = clothcorr.ClothEnv(points=16, depth=True, action="hybrid", horizon=5)
    obs, _ = env.reset(seed=0)
    # Grasp the point nearest a corner and throw the towel to the workspace's far corner,
    # repeatedly, until the camera loses it.
    for _ in range(5):
        k = int(np.argmax(obs["cloud"][:, 0] + obs["cloud"][:, 1]))
        obs, _, terminated, truncated, _ = env.step({"point": k, "motion": np.ones(3, np.float32)})
        if terminated:
            break
    assert terminated and not truncated
    assert not obs["cloud"].any() and not obs["depth"].any()
    with pytest.raises(clothcorr.ClothcorrError, match="reset"):
        env.step({"point": 0, "motion": np.zeros(3, np.float32)})
