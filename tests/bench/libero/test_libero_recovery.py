"""``nudge bench libero-recovery``: its argument errors (torch-free) and one real displaced episode.

The argument checks run everywhere; the episode is skipped where the libero extra is not
installed (one task built, about 10-20 s, and two episodes of a few seconds each).
"""

from __future__ import annotations

import argparse

import pytest

from nudge.bench.libero.cli import POLICY_NAMES, RECOVERY_DIRECTIONS, Recovery


def _args(**kw) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    Recovery.add_arguments(p)
    ns = p.parse_args([])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_defaults_are_both_shipped_policies_both_directions_and_the_test_inits():
    c = Recovery.config(_args())
    assert c["policies"] == POLICY_NAMES and c["directions"] == RECOVERY_DIRECTIONS
    assert c["displacements"] == (0.05, 0.10) and c["inits"] == tuple(range(10)) and c["tasks"] == tuple(range(10))


@pytest.mark.parametrize("kw, says", [
    ({"policies": "nope"}, "'nope' is neither a shipped policy"),
    ({"policies": ""}, "give at least one"),
    ({"policies": "default,default"}, "named twice"),
    ({"displacements": "0.05,abc"}, "'abc' is not a number"),
    ({"displacements": "0"}, r"in \(0, 0.3\]"),
    ({"displacements": "0.5"}, r"in \(0, 0.3\]"),
    ({"displacements": "nan"}, r"in \(0, 0.3\]"),
    ({"directions": "down"}, "valid are up, side"),
    ({"inits": "0-60"}, "--inits"),
    ({"tasks": "12"}, "--tasks"),
    ({"workers": 0}, "--workers"),
    ({"exec_steps": 11}, "--exec-steps"),
])
def test_argument_errors_name_the_flag_and_the_value(kw, says):
    with pytest.raises(ValueError, match=says):
        Recovery.config(_args(**kw))


def test_the_cli_names_are_the_modules():
    pytest.importorskip("torch")
    from nudge.bench.libero.policy import SHIPPED
    from nudge.bench.libero.recovery import DIRECTIONS

    assert tuple(SHIPPED) == POLICY_NAMES and DIRECTIONS == RECOVERY_DIRECTIONS


def test_a_push_up_displaces_the_held_object_and_the_policy_takes_over():
    pytest.importorskip("libero.libero")
    from nudge.bench.libero import LiberoTask
    from nudge.bench.libero.policy import load_policy
    from nudge.bench.libero.recovery import Push, run_pushed

    with pytest.raises(ValueError, match="direction"):
        Push("down", 0.05)
    with pytest.raises(ValueError, match="distance"):
        Push("up", 0.0)
    task = LiberoTask(6)  # butter: a short episode
    try:
        policy = load_policy("default")
        rec = run_pushed(task, policy, 0, "up", 0.05)
        base = run_pushed(task, policy, 0, "none", 0.0)
    finally:
        task.close()
    assert rec["pushed"] and rec["push_steps"] >= 2 and rec["direction_vec"] == [0.0, 0.0, 1.0]
    assert 0.03 <= rec["displaced_end"] <= rec["displaced"]  # it moved the held object up; the overshoot after
    assert rec["push_step"] > 10 and rec["steps"] > rec["push_step"] + rec["push_steps"]  # the policy ran on after it
    assert not base["pushed"] and base["direction"] == "none"


def test_an_unknown_policy_names_the_shipped_ones(tmp_path):
    pytest.importorskip("torch")
    from nudge.bench.libero.policy import policy_path, pretrained_path

    with pytest.raises(FileNotFoundError, match="'nope'.*default, dart"):
        policy_path("nope")
    assert policy_path(None) == policy_path("default") == pretrained_path()


def test_the_dart_policy_ships_small_and_says_what_it_was_trained_on():
    pytest.importorskip("safetensors")
    from nudge.bench.libero.policy import load_policy, policy_path

    path = policy_path("dart")
    assert path.name == "libero_policy_dart.safetensors" and path.stat().st_size <= 5 * 2 ** 20
    assert (path.parent / "libero_policy_dart.README.md").exists()
    info = load_policy("dart").info
    assert info["num_demos"] == 298 and info["inits"] == list(range(20, 50)) and info["steps_done"] == 15000
