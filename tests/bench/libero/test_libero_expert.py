"""The scripted expert, its demonstrations in LIBERO's layout, and the controller-response fits.

Skipped where the libero extra is not installed. Two tasks are built once for the module
(about 20 s each); the episodes run on them (a few seconds each).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero")
h5py = pytest.importorskip("h5py")
import torch  # noqa: E402

from nudge.bench.libero import LiberoTask, TASKS  # noqa: E402
from nudge.bench.libero import demos as D  # noqa: E402
from nudge.bench.libero import fidelity as F  # noqa: E402
from nudge.bench.libero.expert import run_expert  # noqa: E402


@pytest.fixture(scope="module")
def butter():
    t = LiberoTask(6, depth_backend="raycast")  # a flat item
    D.use_task(t)  # before another task is built (MuJoCo saves the last parsed model's XML)
    yield t
    t.close()


@pytest.fixture(scope="module")
def dressing():
    t = LiberoTask(2, depth_backend="raycast")  # a tall bottle
    yield t
    t.close()


@pytest.mark.parametrize("init", [10, 11])
def test_expert_succeeds_on_a_flat_item(butter, init):
    ep = run_expert(butter, init, seed=0)
    assert ep.success and len(ep) < 250
    assert ep.actions.shape == (len(ep), 7) and np.all(np.abs(ep.actions) <= 1.0)


@pytest.mark.parametrize("init", [12, 13])
def test_expert_succeeds_on_a_tall_item(dressing, init):
    ep = run_expert(dressing, init, seed=0)
    assert ep.success and len(ep) < 250


def test_expert_is_deterministic_whatever_ran_before(butter):
    a = run_expert(butter, 14, seed=3)
    run_expert(butter, 15, seed=3)  # another episode in between (gripper left closed, solver warm)
    b = run_expert(butter, 14, seed=3)
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
    c = run_expert(butter, 14, seed=4)
    assert not np.array_equal(a.actions[:20], c.actions[:20])  # the seed changes the draw


def test_demo_file_has_liberos_keys_and_round_trips(butter, tmp_path):
    s = D.generate(tmp_path / "a", tasks=[6], inits=[16], seed=0, progress=False)
    assert s[TASKS[6]]["ok"] == 1
    path = D.demo_path(tmp_path / "a", 6)
    with h5py.File(path, "r") as f:
        data = f["data"]
        for k in ("env_args", "problem_info", "bddl_file_name", "bddl_file_content", "env_name", "num_demos", "total"):
            assert k in data.attrs
        assert data.attrs["num_demos"] == 1
        g = data["demo_16"]
        for k in ("actions", "states", "robot_states", "rewards", "dones", "obs"):
            assert k in g
        for k in D.LIBERO_OBS_KEYS + D.EXTRA_OBS_KEYS:
            assert k in g["obs"]
        T = g["actions"].shape[0]
        assert g["states"].shape == (T, 110) and g["robot_states"].shape == (T, 9)
        assert g["dones"][-1] == 1 and g["rewards"][-1] == 1 and g["dones"][:-1].sum() == 0
        assert g.attrs["num_samples"] == T and data.attrs["total"] == T
        assert "/" + "work" not in g.attrs["model_file"]  # asset paths are portable
        import json

        assert json.loads(data.attrs["problem_info"])["language_instruction"] == "pick the butter and place it in the basket"
    # round trip: the stored episode is the expert's
    ep = run_expert(butter, 16, seed=0)
    back = D.read_demo(path, "demo_16")
    assert np.array_equal(back["actions"], ep.actions) and np.array_equal(back["states"], ep.states)
    assert np.array_equal(back["obs"]["ee_pos"], ep.obs["robot0_eef_pos"])
    # resumable: a second run skips it; same seed -> same content, bit for bit
    s2 = D.generate(tmp_path / "a", tasks=[6], inits=[16], seed=0, progress=False)
    assert s2[TASKS[6]]["skipped"] == 1 and s2[TASKS[6]]["ok"] == 0
    D.generate(tmp_path / "b", tasks=[6], inits=[16], seed=0, progress=False)
    assert D.digest(path) == D.digest(D.demo_path(tmp_path / "b", 6))


def test_demos_refuse_test_init_states():
    with pytest.raises(ValueError, match="test episodes"):
        D.plan(tasks=[0], inits=[5, 10])
    assert [j.key for j in D.plan(tasks=[1], inits=[11, 10], variants=2)] == ["demo_10", "demo_60", "demo_11",
                                                                              "demo_61"]


def _synthetic_runs(n, rng, k=None, alpha=None, b=None, T=80):
    runs = []
    for _ in range(n):
        a = np.zeros((T, 7))
        x = np.zeros(3)
        for t in range(T):
            x = 0.8 * x + 0.6 * rng.standard_normal(3)
            a[t, :3] = np.clip(x, -1, 1)
        d, prev = np.zeros((T, 3)), np.zeros(3)
        for t in range(T):
            prev = (k * a[t, :3]) if k is not None else alpha * prev + b * a[t, :3]
            d[t] = prev + 1e-5 * rng.standard_normal(3)
        p = np.vstack([np.zeros(3), np.cumsum(d, 0)])
        runs.append(F.Run(p, np.tile([1.0, 0, 0, 0], (T + 1, 1)), np.zeros((T + 1, 7)), a, np.zeros(T, bool), "random"))
    return runs


def test_fit_recovers_a_known_gain_and_lag():
    rng = np.random.default_rng(0)
    k = np.array([0.008, 0.011, 0.012])
    fit = F.fit_models(_synthetic_runs(2, rng, k=k))
    assert np.allclose(fit["gain"]["k"], k, rtol=1e-2)
    sc = F.score(fit, _synthetic_runs(1, rng, k=k))
    assert min(sc["gain"]["r2"]) > 0.999
    alpha, b = np.array([0.55, 0.45, 0.6]), np.array([0.0057, 0.0065, 0.005])
    fit = F.fit_models(_synthetic_runs(2, rng, alpha=alpha, b=b))
    assert np.allclose(fit["lag"]["alpha"], alpha, atol=1e-2) and np.allclose(fit["lag"]["b"], b, rtol=2e-2)
    sc = F.score(fit, _synthetic_runs(1, rng, alpha=alpha, b=b))
    assert min(sc["lag"]["r2"]) > 0.999 and min(sc["lag3"]["r2"]) > 0.999 and max(sc["gain"]["r2"]) < 0.99


def test_lag_response_is_linear_and_its_pullback_is_the_transpose():
    rng = np.random.default_rng(1)
    A, B = 0.5 * np.eye(3) + 0.05 * rng.standard_normal((3, 3)), np.diag([0.006, 0.005, 0.007])
    r = F.LagResponse(A, B)
    Hh = 6
    a = torch.as_tensor(rng.standard_normal((2, Hh, 3)))
    d0 = torch.as_tensor(rng.standard_normal((2, 3)) * 0.01)
    L = r.matrix(Hh)
    free = r.apply(torch.zeros_like(a), d0)
    assert torch.allclose(r.apply(a, d0), (a.reshape(2, -1) @ L.T).reshape(2, Hh, 3) + free, atol=1e-14)
    g = torch.as_tensor(rng.standard_normal((2, Hh, 3)))
    assert torch.allclose(r.pullback(g), (g.reshape(2, -1) @ L).reshape(2, Hh, 3), atol=1e-14)
    # closed-form recursion of the per-axis lag from the fit
    fit = {"lag": {"alpha": [0.5, 0.6, 0.7], "b": [1.0, 2.0, 3.0]}}
    rr = F.LagResponse.from_fit(fit)
    one = torch.zeros(1, 3, 3, dtype=torch.float64)
    one[0, 0] = 1.0
    out = rr.apply(one, torch.zeros(1, 3, dtype=torch.float64))[0]
    assert torch.allclose(out[:, 0], torch.tensor([1.0, 0.5, 0.25], dtype=torch.float64))
