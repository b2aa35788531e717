"""EEF-pose and EEF-delta decoders: IK reaches the commanded poses; the pull-back through
actions -> IK -> joints -> cost matches central finite differences (float64)."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge import rotations
from nudge.decoders.eef import EEFDelta, EEFPose
from nudge.ik import IKConfig
from nudge.world import Box, Union
from tests.conftest import READY, central_fd, chain_gradient, seeded

TIGHT = IKConfig(tol_pos=1e-12, tol_rot=1e-12, max_iters=200, damping=1e-7)


def _path(robot, n, gen, start):
    """A smooth joint path from ``start`` and its EEF poses ``[1, n, 4, 4]``."""
    dq = 0.04 * torch.randn(1, 1, robot.n_q, generator=gen, dtype=torch.float64)
    q = start + torch.cumsum(dq.expand(1, n, robot.n_q), dim=1)
    return q, robot.ee_pose(q)


def _pose_actions(T, rep):
    return torch.cat([T[..., :3, 3], rotations.from_matrix(rep, T[..., :3, :3])], dim=-1)


def _delta_actions(T_t, T, rep, frame):
    T_all = torch.cat([T_t.unsqueeze(-3), T], dim=-3)
    prev, cur = T_all[..., :-1, :, :], T_all[..., 1:, :, :]
    if frame == "base":
        dp = cur[..., :3, 3] - prev[..., :3, 3]
        dR = cur[..., :3, :3] @ prev[..., :3, :3].transpose(-1, -2)
    else:
        dT = torch.linalg.inv(prev) @ cur
        dp, dR = dT[..., :3, 3], dT[..., :3, :3]
    return torch.cat([dp, rotations.from_matrix(rep, dR)], dim=-1)


CASES = [("pose", "axis_angle", None), ("pose", "quaternion", None), ("pose", "rot6d", None),
         ("delta", "axis_angle", "base"), ("delta", "axis_angle", "ee"), ("delta", "quaternion", "ee")]


def _decoder(robot, kind, rep, frame, **kw):
    if kind == "pose":
        return EEFPose(robot, rotation=rep, **kw)
    return EEFDelta(robot, rotation=rep, frame=frame, **kw)


def _actions(robot, kind, rep, frame, q_t, T):
    return _pose_actions(T, rep) if kind == "pose" else _delta_actions(robot.ee_pose(q_t), T, rep, frame)


@pytest.mark.parametrize("name", ["panda", "ur5e"])
@pytest.mark.parametrize("kind,rep,frame", CASES)
def test_ik_reaches_the_commanded_poses(name, kind, rep, frame):
    robot = nudge.load_robot(name)
    gen = seeded(4)
    lo, hi = robot.lower_limits.clamp(-2, 2), robot.upper_limits.clamp(-2, 2)
    q_t = (lo + (hi - lo) * (0.3 + 0.4 * torch.rand(robot.n_q, generator=gen, dtype=torch.float64)))[None]
    _, T = _path(robot, 12, gen, q_t[:, None])
    dec = _decoder(robot, kind, rep, frame)
    q, ctx = dec(_actions(robot, kind, rep, frame, q_t, T), q_t)
    T_q = robot.ee_pose(q)
    assert float((T_q[..., :3, 3] - T[..., :3, 3]).norm(dim=-1).max()) < 1e-3
    ang = rotations.rotation_error(T[..., :3, :3], T_q[..., :3, :3]).norm(dim=-1)
    assert float(ang.max()) < 0.01
    assert bool(ctx.ik.converged.all()) and torch.equal(ctx.ik.q, q)


@pytest.mark.parametrize("kind,rep,frame", CASES)
def test_pullback_matches_finite_differences(kind, rep, frame):
    """UR5e (6 DOF: the IK solution is locally unique, so FD of the solver is well defined)."""
    robot = nudge.load_robot("ur5e")
    q_t = torch.tensor([[0.3, -1.2, 1.5, -1.6, -1.4, 0.2]], dtype=torch.float64)
    gen = seeded(5)
    q_path, T = _path(robot, 5, gen, q_t[:, None])
    # A box where the wrist passes, so the hinge is active on several steps.
    # Off-centre, so no sphere centre sits on the box's medial planes (non-smooth there).
    p_mid = robot.sphere_centers(q_path[0, 2])[-6] + torch.tensor([0.031, 0.017, 0.011], dtype=torch.float64)
    world = Union([Box(center=tuple(p_mid.tolist()), half_extents=(0.04, 0.04, 0.04))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    dec = _decoder(robot, kind, rep, frame, ik=TIGHT, reuse_solution=False,
                   action_dim=3 + rotations.rep_size(rep) + 1)
    A = _actions(robot, kind, rep, frame, q_t, T)
    A = torch.cat([A, torch.zeros(*A.shape[:-1], 1, dtype=torch.float64)], dim=-1)  # + gripper

    grad, C = chain_gradient(dec, cost, A, q_t)
    assert float(C(A)) > 0, "fixture must be in contact"
    fd = central_fd(C, A, batch_dims=1)
    err = float((grad - fd).norm() / fd.norm())
    assert err < 1e-4, err
    assert torch.equal(grad[..., -1], torch.zeros_like(grad[..., -1]))


def test_libero_style_scaled_deltas_and_bad_input():
    robot = nudge.load_robot("panda")
    dec = EEFDelta(robot, action_dim=7, action_scale=(0.05, 0.05, 0.05, 0.5, 0.5, 0.5))
    q_t = torch.tensor([READY], dtype=torch.float64)
    A = torch.zeros(1, 4, 7, dtype=torch.float64)
    A[..., 2] = 0.1  # +0.1 normalized -> +5 mm per step along base z
    q, _ = dec(A, q_t)
    dz = robot.ee_pose(q)[0, :, 2, 3] - robot.ee_pose(q_t)[0, 2, 3]
    torch.testing.assert_close(dz, torch.tensor([0.005, 0.01, 0.015, 0.02], dtype=torch.float64), atol=1e-4,
                               rtol=0)
    with pytest.raises(ValueError, match=r"A0_hat must have shape \[\.\.\., H, 7\]"):
        dec(torch.zeros(1, 4, 6, dtype=torch.float64), q_t)
    with pytest.raises(ValueError, match="frame must be"):
        EEFDelta(robot, frame="tool")
    with pytest.raises(ValueError, match="rep"):
        EEFPose(robot, rotation="euler")
