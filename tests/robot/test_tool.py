"""A tool frame as the end effector (Robot.with_tool): pose, Jacobian, IK, immutability."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

import nudge
from nudge.ik import solve_ik

from tests.conftest import central_fd

_c, _s = np.cos(-np.pi / 2), np.sin(-np.pi / 2)
T_TOOL = np.array([[_c, -_s, 0, 0.01], [_s, _c, 0, -0.02], [0, 0, 1, 0.0965], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def robots():
    plain = nudge.load_robot("panda")
    return plain, plain.with_tool("panda_hand", T_TOOL)


def _inside(robot, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.lower_limits, robot.upper_limits
    return lo + (hi - lo) * (0.1 + 0.8 * torch.rand(n, robot.n_q, generator=g, dtype=torch.float64))


def test_tool_pose_is_the_link_pose_times_the_offset(robots):
    plain, tool = robots
    q = _inside(plain, 16)
    ref = plain.link_pose(q, "panda_hand") @ torch.as_tensor(T_TOOL)
    torch.testing.assert_close(tool.ee_pose(q), ref, rtol=0, atol=1e-12)
    assert tool.ee_link == "panda_hand" and plain.T_link_ee is None


def test_tool_jacobian_matches_finite_differences(robots):
    _, tool = robots
    q = _inside(tool, 4, seed=1)
    J = tool.ee_jacobian(q)
    v = central_fd(lambda x: tool.ee_pose(x)[..., :3, 3], q, batch_dims=1)  # [4, 3, n_q]
    dR = central_fd(lambda x: tool.ee_pose(x)[..., :3, :3], q, batch_dims=1)  # [4, 3, 3, n_q]
    W = torch.einsum("bijk,blj->bilk", dR, tool.ee_pose(q)[..., :3, :3])  # dR/dq_k R^T
    w = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=1)
    torch.testing.assert_close(J[..., :3, :], v, rtol=0, atol=1e-8)
    torch.testing.assert_close(J[..., 3:, :], w, rtol=0, atol=1e-8)


def test_ik_and_decoders_act_on_the_tool(robots):
    plain, tool = robots
    q = _inside(tool, 20, seed=2)
    res = solve_ik(tool, tool.ee_pose(q), q + 0.05)
    assert bool(res.converged.all())
    assert float((tool.ee_pose(res.q)[..., :3, 3] - tool.ee_pose(q)[..., :3, 3]).norm(dim=-1).max()) < 2e-4
    dec = nudge.decoders.EEFDelta(tool)
    A = torch.zeros(2, 4, 6, dtype=torch.float64)
    A[..., 0] = 0.01
    qd, _ = dec(A, q[:2])
    moved = tool.ee_pose(qd)[..., :3, 3] - tool.ee_pose(q[:2])[:, None, :3, 3]
    steps = torch.arange(1, 5, dtype=torch.float64)
    torch.testing.assert_close(moved[..., 0], 0.01 * steps.expand(2, 4), rtol=0, atol=2e-4)


def test_variants_keep_the_tool_and_it_pickles(robots):
    _, tool = robots
    sub = tool.with_spheres("arm")
    assert np.array_equal(sub.T_link_ee, T_TOOL) and sub.ee_link == "panda_hand"
    copy = pickle.loads(pickle.dumps(tool))
    q = _inside(tool, 2)
    assert torch.equal(copy.ee_pose(q), tool.ee_pose(q))


@pytest.mark.parametrize("bad, match", [
    (np.eye(3), "finite \\[4, 4\\]"),
    (np.full((4, 4), np.nan), "finite \\[4, 4\\]"),
    (np.diag([2.0, 1.0, 1.0, 1.0]), "rigid transform"),
    (np.diag([-1.0, 1.0, 1.0, 1.0]), "rigid transform"),
])
def test_bad_tool_transforms_raise(robots, bad, match):
    plain, _ = robots
    with pytest.raises(ValueError, match=match):
        plain.with_tool("panda_hand", bad)
    with pytest.raises(ValueError, match="unknown link"):
        plain.with_tool("gripper", T_TOOL)
