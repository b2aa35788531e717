"""nudge bench libero-trace on the real simulator: a recorded episode re-simulated into a
trace, recording without changing the episode, and the trace read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero")
pytest.importorskip("mujoco")

REPO = Path(__file__).resolve().parents[3]
RECORD = REPO / "benchmarks" / "results" / "libero"
STEPS = 12


def test_a_short_episode_trace_is_the_episode_the_planner_alone_runs(tmp_path):
    import torch

    from nudge.bench.libero.env import LiberoTask
    from nudge.bench.libero.methods import make_planner
    from nudge.bench.libero.policy import load_pretrained
    from nudge.bench.libero.rollout import run_episode
    from nudge.bench.libero.trace import _config, episode_trace, find_record
    from nudge.viz.trace import load_trace, save_trace

    trace = episode_trace(RECORD, 0, 0, "one", "nudge", max_steps=STEPS)
    back = load_trace(save_trace(trace, tmp_path / "t.npz"))
    a = back.arrays
    assert back.kind == "episode" and back.meta["outcome"]["matches"] is None
    assert a["q"].shape == (STEPS + 1, 7) and a["obstacles"].shape == (STEPS + 1, 1, 4)
    assert list(a["replan_steps"]) == [0, 5, 10] and a["plans"].shape == (3, 10, 7)
    assert len(a["esdf_offsets"]) == 4 and a["esdf_offsets"][-1] == len(a["esdf_voxels"]) > 0
    # the planned chunk starts where the robot stands: its first joints are one step from q
    assert np.abs(a["plans"][:, 0] - a["q"][a["replan_steps"]]).max() < 0.1

    # the same episode without recording ends at the same joints
    cfg, seed = _config(find_record(RECORD, 0, 0, "one", "nudge")["settings"])
    torch.set_num_threads(1)
    task, policy = LiberoTask(0), load_pretrained()
    try:
        run_episode(task, make_planner("nudge", cfg, policy, task.robot), policy, 0, "one", seed, cfg.noise_seed,
                    STEPS, cfg.exec_steps)
        np.testing.assert_array_equal(a["q"][-1], np.asarray(task.q, dtype=np.float32))
    finally:
        task.close()
