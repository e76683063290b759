"""The Ray examples on a local Ray instance, tiny sizes: a dataset generated across workers
with Ray Data (the same rows as in-process), and PPO on the environment registered with
RLlib (one iteration; needs torch)."""

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

ray = pytest.importorskip("ray")

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(EXAMPLES)}})
    yield
    ray.shutdown()


def test_ray_data_dataset(local_ray):
    ray_dataset = example("ray_dataset")
    rows = sorted(ray_dataset.generate(episodes=4, points=16).take_all(), key=lambda r: r["seed"])
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    import clothcorr

    env = clothcorr.ClothEnv(points=16)
    for row in rows:
        expected = ray_dataset.transition(env, int(row["seed"]))
        assert np.array_equal(row["cloud"], expected["cloud"])
        assert np.array_equal(row["action"], expected["action"])
        assert row["reward"] == expected["reward"]


def test_rllib_registered_env_builds_and_steps_on_a_worker(local_ray):
    """Without torch: the environment registered by name with RLlib, built on a Ray worker
    from that name as RLlib's env runners build it, passes gymnasium's checks (what RLlib's
    single-agent runners rely on) and steps there."""
    pytest.importorskip("ray.rllib")
    from ray.tune.registry import ENV_CREATOR, _global_registry, register_env

    rllib_ppo = example("rllib_ppo")
    register_env("clothcorr-check", rllib_ppo.make_env)

    @ray.remote
    def check_on_worker():
        from gymnasium.utils.env_checker import check_env

        from ray.tune.registry import ENV_CREATOR as creator_kind
        from ray.tune.registry import _global_registry as registry

        env = registry.get(creator_kind, "clothcorr-check")({"points": 16, "horizon": 2})
        check_env(env.unwrapped, skip_render_check=True)
        obs, _ = env.reset(seed=3)
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        return obs.shape, float(reward), bool(terminated or truncated)

    shape, reward, _ = ray.get(check_on_worker.remote())
    local = _global_registry.get(ENV_CREATOR, "clothcorr-check")({"points": 16, "horizon": 2})
    assert shape == local.observation_space.shape
    assert np.isfinite(reward)


def test_rllib_ppo_one_iteration(local_ray):
    pytest.importorskip("torch")
    rllib_ppo = example("rllib_ppo")
    algo = rllib_ppo.build(points=16, horizon=2, env_runners=1)
    try:
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 8
    finally:
        algo.stop()
