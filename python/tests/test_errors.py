"""Bad input is a Python exception carrying the Rust error's message, never a crash."""

import numpy as np
import pytest

import clothcorr
from clothcorr import ClothcorrError


@pytest.fixture
def env():
    env = clothcorr.ClothEnv(points=16)
    env.reset(seed=0)
    return env


def test_errors_are_value_errors():
    assert issubclass(ClothcorrError, ValueError)


def test_action_outside_the_workspace(env):
    with pytest.raises(ClothcorrError, match="outside|workspace"):
        env.step(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], np.float32))


def test_nan_action(env):
    with pytest.raises(ClothcorrError, match="finite"):
        env.step(np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32))


def test_wrong_shape(env):
    with pytest.raises(ClothcorrError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_bad_action_moves_no_environment():
    vec = clothcorr.VectorEnv(num_envs=2, points=16)
    vec.reset(seed=0)
    before = [vec.state(k)["positions"] for k in range(2)]
    good = np.zeros((2, 3), np.float32)
    bad = np.array([[0.0, 0.0, 0.0], [9.0, 0.0, 0.0]], np.float32)
    with pytest.raises(ClothcorrError, match="environment 1"):
        vec.step(np.stack([good, bad]))
    for k in range(2):
        assert np.array_equal(vec.state(k)["positions"], before[k])


def test_hybrid_point_out_of_range():
    env = clothcorr.ClothEnv(points=16, action="hybrid")
    env.reset(seed=0)
    with pytest.raises(ClothcorrError, match="point 16"):
        env.step({"point": 16, "motion": np.zeros(3, np.float32)})
    with pytest.raises(ClothcorrError, match="finite"):
        env.step({"point": 0, "motion": np.array([np.nan, 0, 0], np.float32)})


def test_step_before_reset():
    env = clothcorr.ClothEnv(points=16)
    with pytest.raises(ClothcorrError, match="reset"):
        env.step(np.zeros((2, 3), np.float32))


def test_bad_settings():
    with pytest.raises(ClothcorrError, match="goal"):
        clothcorr.ClothEnv(goal="telepathy")
    with pytest.raises(ClothcorrError, match="horizon"):
        clothcorr.ClothEnv(horizon=0)
    with pytest.raises(ClothcorrError, match="unknown variant|task"):
        clothcorr.ClothEnv(task="iron")
    with pytest.raises(ClothcorrError, match="points"):
        clothcorr.ClothEnv(points=0)


def test_missing_suite(suites):
    with pytest.raises(ClothcorrError, match="fold-nowhere"):
        clothcorr.load_suite("fold-nowhere", data=str(suites))


def test_missing_weights(tmp_path):
    with pytest.raises(ClothcorrError, match=str(tmp_path)):
        clothcorr.Policy.from_preset("hac-fold-gt", models_dir=str(tmp_path))
    with pytest.raises(ClothcorrError, match="none.safetensors"):
        clothcorr.ClothEnv(goal="estimated", corrnet_weights=str(tmp_path / "none.safetensors"))


def test_unknown_policy():
    with pytest.raises(ClothcorrError, match="no-such-policy"):
        clothcorr.Policy.from_preset("no-such-policy")


def test_bad_state_file(tmp_path):
    path = tmp_path / "broken.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(ClothcorrError, match="broken.npz"):
        clothcorr.load_state(str(path))
    with pytest.raises(ClothcorrError, match="missing.npz"):
        clothcorr.Simulator(state=str(tmp_path / "missing.npz"))


def test_positions_of_the_wrong_towel():
    with pytest.raises(ClothcorrError, match="shape"):
        clothcorr.particle_distance(np.zeros((10, 3)), np.zeros((10, 3)))
