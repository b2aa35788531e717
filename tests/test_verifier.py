"""NUDGE + verifier (nudge.NudgeVerifier): the guided chunk, checked, with a fallback only where it fails."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.baselines import SafetyFilter
from nudge.decoders import JointDelta
from nudge.samplers import flow_sample
from nudge.world import Box, Union

Q0 = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78], dtype=torch.float64)
BOX = Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))
H = 16


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda", spheres="arm_hand")


def _sweep_target(B):
    """Normalized joint-delta chunks (scale 0.1 rad) that swing joint 1 through the box."""
    A = torch.zeros(B, H, 7, dtype=torch.float64)
    A[..., 0] = 0.75  # 0.075 rad per step, 1.2 rad in all
    return A


def _denoiser(target):
    def v(x, t, cond):  # exact flow velocity of a point mass at target
        return (x - target) / t.double()[:, None, None].clamp_min(1e-6)
    return v


def test_guided_chunks_pass_and_only_failures_fall_back(robot):
    dec = JointDelta(robot, action_scale=0.1)
    cost = nudge.CollisionCost(robot, BOX, d_safe=0.03)
    guide = nudge.Guide(cost, dec, w=1e3, step_rule=nudge.GaussNewtonStep(gain=2.0, iters=3))
    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, BOX, margin=0.01))
    q_t = Q0.expand(2, 7).contiguous()
    target = _sweep_target(2)
    noise = torch.zeros_like(target)
    bare = flow_sample(_denoiser(target), None, q_t, None, 10, noise=noise)
    guided = flow_sample(_denoiser(target), None, q_t, nv.guide, 10, noise=noise)
    # unguided: the check refuses it and the robot holds; guided: it passes and runs as planned
    out_b, verdict_b = nv(bare, q_t)
    assert not bool(verdict_b.safe.any()) and torch.equal(out_b, Q0.expand(2, H, 7))
    out_g, verdict_g = nv(guided, q_t)
    assert bool(verdict_g.safe.all()) and not bool(verdict_g.fallback.any())
    assert torch.equal(out_g, dec(guided, q_t)[0]) and torch.equal(verdict_g.guided, out_g)
    # mixed rows: the fallback only where the guided chunk fails
    mixed = torch.stack([guided[0], bare[1]])
    out, verdict = nv(mixed, q_t)
    assert verdict.safe.tolist() == [True, False]
    assert torch.equal(out[0], out_g[0]) and torch.equal(out[1], Q0.expand(H, 7))


def test_backup_is_explicit_state(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX, d_safe=0.03), dec, w=0.0)  # guidance off: failures stay
    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, BOX, margin=0.01))
    safe = torch.zeros(1, H, 7, dtype=torch.float64)
    safe[..., 6] = 0.1  # wrist roll, far from the box
    out1, v1 = nv(safe, Q0[None])
    assert bool(v1.safe.all())
    q_now = out1[:, 7]
    out2, v2 = nv(_sweep_target(1), q_now, executed=8, backup=v1.backup)
    assert not bool(v2.safe.any()) and torch.equal(out2[:, :8], out1[:, 8:])   # the verified tail
    out3, _ = nv(_sweep_target(1), q_now, executed=8)                             # no backup given: hold
    assert torch.equal(out3, q_now[:, None].expand(1, H, 7))
    again, _ = nv(_sweep_target(1), q_now, executed=8, backup=v1.backup)
    assert torch.equal(again, out2), "the result depends on the arguments only"


def test_world_agnostic_with_a_ground_truth_checker_and_velocity_limit(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, Union([]), d_safe=0.03), dec, w=1.0)  # an empty map
    checker = nudge.CollisionCost(robot, BOX, d_safe=0.0, substeps=2)

    def ground_truth(q_path, q_t):
        return checker(q_path, q_t)[0] <= 0

    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, checker=ground_truth, max_step=0.05))
    out, verdict = nv(_sweep_target(1), Q0[None])
    assert not bool(verdict.safe.any()) and torch.equal(out[0], Q0.expand(H, 7))
    assert float(verdict.guided.diff(dim=1).abs().max()) <= 0.05 + 1e-12  # what was checked is the executed path


def test_bad_pieces_are_named(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX), dec, w=1.0)
    with pytest.raises(ValueError, match="SafetyFilter"):
        nudge.NudgeVerifier(guide, object())
    with pytest.raises(ValueError, match="nudge.Guide"):
        nudge.NudgeVerifier(object(), SafetyFilter(robot, BOX))
    ur5 = nudge.load_robot("ur5e")
    with pytest.raises(ValueError, match="joints"):
        nudge.NudgeVerifier(guide, SafetyFilter(ur5, BOX))
