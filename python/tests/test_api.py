"""Suites, policies, metrics, the simulator and the camera from Python; pickling."""

import pickle

import numpy as np

import clothcorr


def test_suite(suites):
    suite = clothcorr.load_suite("fold-canonical", data=str(suites))
    assert len(suite) == 40 and suite.name == "fold-canonical"
    case = suite.case(0)
    assert case["start"].shape == (48 * 48, 3) and case["goal"].shape == (48 * 48, 3)
    assert len(case["goal_actions"]) >= 1
    assert "fold-canonical" in clothcorr.suite_names()
    # The state files in the cache are plain numpy too.
    with np.load(suites / "fold-canonical" / f"{case['id']}_goal.npz") as f:
        assert np.array_equal(f["positions"], case["goal"])


def test_metrics(suites):
    case = clothcorr.load_suite("fold-canonical", data=str(suites)).case(0)
    start, goal = case["start"], case["goal"]
    assert clothcorr.particle_distance(goal, goal) == 0.0
    d = clothcorr.particle_distance(start, goal)
    assert d > 0 and clothcorr.particle_distance_sym(start, goal) <= d
    # Least squares over the particles: not always below the plain distance.
    assert 0 < clothcorr.particle_distance_aligned(start, goal) < 1000
    m = clothcorr.episode_metrics(start, start, goal)
    assert abs(m["particle_distance_mm"] - d) < 1e-4 and 0 < m["coverage"] <= 1.01


def test_policies(models):
    names = [n for n, _ in clothcorr.policy_presets()]
    assert "hac-fold-gt" in names and "random" in names
    policy = clothcorr.Policy.from_preset("ffan", ["snap=50"], models_dir=str(models))
    assert policy.kind == "ffan" and "snap=50" in policy.label
    assert "snap = 50" in policy.to_toml()
    assert clothcorr.Policy.from_preset("random").privileges


def test_evaluate_random(suites):
    result = clothcorr.evaluate(clothcorr.Policy.from_preset("random"), "fold-aligned",
                                cases=2, data=str(suites))
    assert result["policy"] == "random" and len(result["cases"]) == 2
    assert set(result["summary"]) >= {"particle_distance_mm", "success"}


def test_simulator_and_camera(tmp_path):
    sim = clothcorr.Simulator(rows=20, cols=20)
    assert sim.positions.shape == (400, 3) and sim.shape == (20, 20)
    view = clothcorr.observe(sim.positions, rows=20, cols=20, points=100)
    assert view["depth"].shape == (200, 200) and view["cloud"].shape == (100, 3)
    assert view["visible"].all()
    assert clothcorr.render(sim.positions, rows=20, cols=20).shape == (200, 200, 3)
    path = tmp_path / "s.npz"
    clothcorr.save_state(str(path), sim.positions, rows=20, cols=20)
    assert np.array_equal(clothcorr.load_state(str(path))["positions"], sim.positions)


def test_environments_pickle():
    env = clothcorr.ClothEnv(points=24, goal="goal-points", action="hybrid")
    copy = pickle.loads(pickle.dumps(env))
    a, _ = env.reset(seed=9)
    b, _ = copy.reset(seed=9)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    vec = pickle.loads(pickle.dumps(clothcorr.VectorEnv(num_envs=2, points=24)))
    assert vec.num_envs == 2 and vec.reset(seed=0)[0]["cloud"].shape == (2, 24, 3)


def test_relative_models_dir(models, monkeypatch):
    monkeypatch.chdir(models.parent)
    policy = clothcorr.Policy.from_preset("hac-fold-gt", models_dir="models")
    assert policy.models_dir == models


def test_policy_acts_in_the_env(models):
    runs = []
    for _ in range(2):
        env = clothcorr.ClothEnv(horizon=2)
        policy = clothcorr.Policy.from_preset("hac-fold-gt", models_dir=str(models))
        env.reset(seed=2)
        actions, rewards = [], []
        for _ in range(2):
            a = policy.act(env)
            assert a.shape == (1, 2, 3) and a.dtype == np.float32
            _, r, _, truncated, _ = env.step(a)
            actions.append(a)
            rewards.append(r)
        assert truncated
        runs.append((actions, rewards))
    assert all(np.array_equal(x, y) for x, y in zip(runs[0][0], runs[1][0]))
    assert runs[0][1] == runs[1][1]


def test_ffan_acts_in_a_vector_env(models):
    vec = clothcorr.VectorEnv(num_envs=2, horizon=1)
    vec.reset(seed=0)
    policy = clothcorr.Policy.from_preset("ffan", models_dir=str(models))
    a = policy.act(vec, 1)
    assert a is None or (a.ndim == 3 and a.shape[1:] == (2, 3))
    env = clothcorr.ClothEnv()
    try:
        policy.act(env)
    except clothcorr.ClothcorrError as e:
        assert "reset" in str(e)
    else:
        raise AssertionError("act before reset")


def test_suites_and_policies_pickle(suites, models):
    suite = clothcorr.load_suite("fold-canonical", data=str(suites))
    again = pickle.loads(pickle.dumps(suite))
    assert again.case_ids == suite.case_ids
    assert np.array_equal(again.case(3)["goal"], suite.case(3)["goal"])
    policy = clothcorr.Policy.from_preset("ffan", ["snap=50"], models_dir=str(models))
    copy = pickle.loads(pickle.dumps(policy))
    assert copy.label == policy.label and copy.models_dir == policy.models_dir
