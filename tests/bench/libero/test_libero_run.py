"""``nudge bench libero``: the RunConfig, the method registry, the executor (local processes
and Ray), resuming, the summary, and the quick pipeline end to end (local and on Ray)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np
import pytest

from nudge.bench.kit.executor import Executor, Progress
from nudge.bench.libero.config import RunConfig
from nudge.bench.libero.methods import (METHODS, Method, SameAs, default_methods, get_method, register, same_as,
                                        settings)

TIMING_FIELDS = ("seconds", "plan_ms", "timing_ms")


def _parser() -> argparse.ArgumentParser:
    from nudge.bench.libero.cli import Bench

    p = argparse.ArgumentParser()
    Bench.add_arguments(p)
    return p


def test_bad_arguments_are_one_line_errors():
    p = _parser()
    for argv, match in ((["--tasks", "12"], "--tasks"), (["--conditions", "two"], "--conditions"),
                        (["--methods", "magic"], "--methods"), (["--inits", "3-1"], "3-1 is a reversed range: write 1-3"),
                        (["--inits", "x"], "--inits"), (["--calib-rhos", "1.5"], "--calib-rhos"),
                        (["--verifier-margin", "-1"], "--verifier-margin"), (["--calib-inits", "3"], "test init"),
                        (["--rho", "1.0"], "--rho"), (["--exec-steps", "11"], "--exec-steps"),
                        (["--action-scale", "1,2"], "--action-scale"), (["--workers", "0"], "--workers"),
                        (["--kappa", "-1"], "--kappa"), (["--d-safe", "nan"], "--d-safe"), (["--ray", ""], "--ray")):
        with pytest.raises(ValueError, match=match):
            RunConfig.from_args(p.parse_args(argv))
    config = RunConfig.from_args(p.parse_args([]))
    assert config == RunConfig() and config.methods is None and config.kappa is None


def test_the_config_is_frozen_and_calibration_makes_a_new_one():
    config = RunConfig(tasks=(0,), inits=(0, 1), conditions=("one",))
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.kappa = 0.01
    cal = dataclasses.replace(config, kappa=0.0066, rho_cal=0.7)
    assert config.kappa is None and cal.kappa == 0.0066 and cal.tasks == (0,)
    with pytest.raises(ValueError, match="rho_cal"):  # the replaced config is checked too
        dataclasses.replace(config, rho_cal=1.5)
    assert config.obstacle_seed == 0 and dataclasses.replace(config, episode_seed=1).obstacle_seed == 1
    quick = RunConfig.from_args(_parser().parse_args(["--quick", "--tasks", "3"]))
    assert quick.quick and quick.tasks == (0,) and quick.methods == ("unguided", "nudge", "nudge-verifier")
    assert quick.calibration_steps == 200 and RunConfig().calibration_steps == 280


def test_each_condition_runs_its_methods():
    everything = RunConfig(conditions=("none", "one"))
    assert everything.cells() == [("none", "unguided"), ("none", "nudge")] + [("one", m) for m in METHODS]
    assert RunConfig(conditions=("three",), methods=("unguided", "rail")).cells() == [("three", "unguided"),
                                                                                     ("three", "rail")]
    assert default_methods("three") == ("unguided", "omniguide", "rail", "nudge", "nudge-cal", "nudge-verifier")
    assert set(default_methods("moving")) == {"unguided", "nudge", "nudge-verifier"}
    assert [m for m in METHODS if get_method(m).needs_kappa] == [m for m in METHODS if m.startswith("nudge")]


def test_the_registry_checks_what_it_is_given():
    with pytest.raises(ValueError, match="unknown method 'magic'; valid: unguided, omniguide"):
        get_method("magic")
    toy = Method("toy", "a toy", ("one",), (), lambda c, policy, robot: None)
    for bad, match in ((dataclasses.replace(toy, name="nudge"), "already registered"),
                       (dataclasses.replace(toy, conditions=("two",)), "unknown conditions"),
                       (dataclasses.replace(toy, settings=("margin",)), "not RunConfig fields"),
                       (dataclasses.replace(toy, name="a,b"), "without commas"),
                       (dataclasses.replace(toy, same_as=SameAs("magic", "rho", "rho_cal", "x")), "not another"),
                       (dataclasses.replace(toy, same_as=SameAs("toy", "rho", "rho_cal", "x")), "not another"),
                       (dataclasses.replace(toy, same_as=SameAs("nudge", "rho", "margin", "x")), "same_as fields"),
                       (dataclasses.replace(toy, same_as=("nudge", "rho_cal")), "must be a SameAs")):
        with pytest.raises(ValueError, match=match):
            register(bad)
    assert "toy" not in METHODS


def test_a_method_whose_planner_is_another_s_reuses_its_episodes():
    """nudge-cal at a calibrated rho equal to --rho is nudge: the run reuses nudge's episodes
    (Method.same_as), and no other method stands for another."""
    assert get_method("nudge-cal").same_as == SameAs("nudge", "rho_cal", "rho", "calibrated: the same rho")
    assert same_as("nudge-cal", RunConfig(rho=0.85, rho_cal=0.85)) == "nudge"
    assert same_as("nudge-cal", RunConfig(rho=0.85, rho_cal=0.7)) is None
    assert same_as("nudge-cal", RunConfig()) is None  # not calibrated yet
    assert [m for m in METHODS if same_as(m, RunConfig(rho_cal=0.85)) is not None] == ["nudge-cal"]


def test_resume_reuses_only_records_with_the_same_settings():
    """A changed d_safe reruns the NUDGE cells; the policy alone, OmniGuide-style and the
    RAIL-style filter do not depend on it and are reused."""
    config = RunConfig(rho_cal=0.7, kappa=0.0066, d_safe=0.03)
    other = dataclasses.replace(config, d_safe=0.02)
    changed = {m for m in METHODS if settings(m, config) != settings(m, other)}
    assert changed == {m for m in METHODS if m.startswith("nudge")}
    assert settings("rail", config) != settings("rail", dataclasses.replace(config, verifier_margin=0.01))
    assert settings("unguided", config) != settings("unguided", dataclasses.replace(config, noise_seed=1))
    assert settings("nudge", config) == {"policy": None, "max_steps": 280, "exec_steps": 5, "noise_seed": 0,
                                         "episode_seed": 0, "action_scale": [0.00978, 0.01196, 0.01138, 0.1062,
                                                                             0.0806, 0.0971],
                                         "rho": 0.85, "kappa": 0.0066, "d_safe": 0.03}


def test_summary_rates():
    from nudge.bench.libero.run import summarize

    recs = [dict(task=0, init=0, condition="one", method="Unguided", success=True, steps=100, contact_steps=10,
                 plan_ms=1.0),
            dict(task=1, init=0, condition="one", method="Unguided", success=False, steps=300, contact_steps=0,
                 plan_ms=3.0)]
    (row,) = summarize(recs)["overall"]
    assert row["episodes"] == 2 and row["success"] == 50.0 and row["coll_ep"] == 50.0
    assert row["coll_rate"] == pytest.approx(100 * 10 / 400)  # steps in contact over all steps
    assert [r["task"] for r in summarize(recs)["per_task"]] == [0, 1]
    assert row["success_se"] == pytest.approx(100 * np.sqrt(0.5 * 0.5 / 2))
    # CR's standard error: the ratio estimator's, from the episodes' residuals c_i - CR s_i
    cr = 10 / 400
    res = np.array([10 - cr * 100, 0 - cr * 300])
    assert row["coll_rate_se"] == pytest.approx(100 * np.sqrt((res ** 2).sum() / 1 * 2) / 400)
    assert row["ends"] == {"time limit": 2} and row["fallback_pct"] == 0.0


def test_the_executor_returns_results_in_the_jobs_order(tmp_path):
    jobs = [(17, 5), (9, 4), (100, 7)]
    want = [divmod(*j) for j in jobs]
    with Executor() as local:
        assert local.backend == "local" and local.map(divmod, jobs, Progress("jobs", 3)) == want
    with Executor(workers=2) as processes:
        assert processes.backend == "processes" and processes.map(divmod, jobs) == want
    with pytest.raises(ValueError, match="workers"):
        Executor(workers=0)
    with pytest.raises(ZeroDivisionError):  # a job's error reaches the caller
        Executor().map(divmod, [(1, 0)])


def test_ray_without_the_extra_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as where the extra is missing
    with pytest.raises(ImportError, match=r"--ray needs Ray.*pip install"):
        Executor(ray="auto").map(divmod, [(7, 2)])


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray", reason="the ray extra is not installed (pip install -e '.[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_the_executor_runs_on_a_local_ray_instance(local_ray):
    jobs = [(17, 5), (9, 4), (100, 7)]
    with Executor(ray="auto") as ex:
        assert ex.backend == "ray" and ex.map(divmod, jobs, Progress("jobs", 3)) == [divmod(*j) for j in jobs]
        with pytest.raises(Exception, match="division"):
            ex.map(divmod, [(1, 0)])
    assert local_ray.is_initialized()  # an instance this process started is left to it


# --------------------------------------------------------------------------- on the simulator
def _needs_libero():
    pytest.importorskip("libero.libero")
    from nudge.bench.libero.policy import pretrained_path

    if not pretrained_path().exists():
        pytest.skip("no shipped LIBERO policy")


def _records(out) -> list[dict]:
    from nudge.bench.libero.run import read_records

    recs = [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in read_records(out)]
    return sorted(recs, key=lambda r: (r["task"], r["init"], r["condition"], r["method_key"]))


@pytest.fixture(scope="module")
def quick_local(tmp_path_factory):
    _needs_libero()
    from nudge.cli import main

    out = tmp_path_factory.mktemp("quick_local")
    assert main(["bench", "libero", "--quick", "--out", str(out)]) == 0
    return out


def test_quick_smoke(quick_local):
    """``nudge bench libero --quick`` end to end (needs the libero extra and the shipped policy)."""
    rec = json.loads((quick_local / "libero.json").read_text())
    assert rec["quick"] and {e["method_key"] for e in rec["episodes"]} == {"unguided", "nudge", "nudge-verifier"}
    assert len(rec["episodes"]) == 6 and rec["kappa"] > 0
    assert "smoke test" in (quick_local / "libero.md").read_text()


def test_quick_on_ray_gives_the_local_records(quick_local, local_ray, tmp_path):
    """The acceptance: a Ray-backed ``--quick`` run writes the records of the local one
    (every field but the timings), and the same kappa."""
    from nudge.cli import main

    assert main(["bench", "libero", "--quick", "--ray", "auto", "--out", str(tmp_path)]) == 0
    local, on_ray = _records(quick_local), _records(tmp_path)
    assert len(on_ray) == 6 and on_ray == local
    assert json.loads((tmp_path / "kappa.json").read_text()) == json.loads((quick_local / "kappa.json").read_text())


def test_a_registered_method_runs_in_the_pipeline(tmp_path):
    """docs/libero.md's "Adding a method": one register call, then ``--methods`` runs it."""
    _needs_libero()
    from nudge.bench.libero.planners import Nudge
    from nudge.cli import main

    register(Method(
        "nudge-last3", "NUDGE at --rho, guiding only the last 3 denoising steps",
        conditions=(), settings=("rho", "kappa", "d_safe"),
        factory=lambda c, policy, robot: Nudge(policy, c.rho, c.kappa, d_safe=c.d_safe, action_scale=c.action_scale,
                                               robot=robot, schedule=("last", 3))))
    try:
        assert default_methods("one") == tuple(m for m in METHODS if m != "nudge-last3")  # no default conditions
        assert main(["bench", "libero", "--methods", "nudge-last3", "--tasks", "0", "--inits", "0", "--conditions",
                     "one", "--max-steps", "10", "--kappa", "0.0066", "--out", str(tmp_path)]) == 0
        (rec,) = json.loads((tmp_path / "libero.json").read_text())["episodes"]
        assert rec["method_key"] == "nudge-last3" and rec["method"] == "NUDGE rho=0.85" and rec["steps"] == 10
        assert rec["settings"]["kappa"] == 0.0066 and rec["replans"] == 2
    finally:
        METHODS.pop("nudge-last3", None)
