"""End-effector kinematics: the pose and geometric Jacobian of one link, on flat batches.

The one home of the EE Jacobian: :meth:`nudge.Robot.ee_jacobian`, the IK loop and the
implicit IK gradient (:mod:`nudge.ik`) all call :meth:`EndEffector.jacobian_t`.

Frames (SPEC section 2): base frame, metres and radians. The geometric Jacobian
``J [6, n_q]`` has rows 0-2 the linear velocity of the EE origin and rows 3-5 the
angular velocity, both in the base (space) frame. Column ``k`` (per moving frame
``k``, canonical: joint axis ``z_k`` and origin ``o_k`` are columns 2 and 3 of
``T_base_frame_k``) is ``(z_k x (p - o_k), z_k)`` for a revolute ancestor of the EE
frame, ``(z_k, 0)`` for a prismatic one, 0 otherwise; then mapped to ``q`` by the
tree's ``q_map`` (mimic joints sum their columns).

These are trusted kernels: inputs are flat ``[N, n_q]`` joints of the right dtype and
device, never checked here (the public :class:`~nudge.Robot` methods check).
"""

from __future__ import annotations

import functools

from typing import NamedTuple

import torch

from nudge._consts import ConstCache

__all__ = ["EndEffector", "EEConsts"]


class EEConsts(NamedTuple):
    """Per-(dtype, device) constants of one end effector."""

    T_frame_ee: torch.Tensor  # [4, 4] the EE link in its moving frame
    lin_rev: torch.Tensor | None  # [F, 1] ancestor & revolute (None: every frame, all revolute)
    lin_pri: torch.Tensor | None  # [F, 1] ancestor & prismatic
    q_map_T: torch.Tensor | None  # [n_q, F] (None: identity)
    lo: torch.Tensor  # [n_q] lower joint limits
    hi: torch.Tensor  # [n_q] upper joint limits


def _build(T_frame_ee, simple: bool, identity: bool, anc, rev, q_map, lo, hi, dtype: torch.dtype,
           device: torch.device) -> EEConsts:
    kw = dict(dtype=dtype, device=device)
    return EEConsts(
        T_frame_ee=torch.as_tensor(T_frame_ee, **kw),
        lin_rev=None if simple else (anc * rev)[:, None].to(**kw),
        lin_pri=None if simple else (anc * (1 - rev))[:, None].to(**kw),
        q_map_T=None if identity else q_map.T.to(**kw),
        lo=lo.to(**kw),
        hi=hi.to(**kw),
    )


class EndEffector:
    """Pose and geometric Jacobian of ``robot.ee_link`` (module doc).

    Args:
        robot: the :class:`~nudge.Robot`; its ``ee_link`` must ride on a moving frame.

    Attributes:
        frame: index of the moving frame the EE rides on.
        consts: ``consts(dtype, device) -> EEConsts`` (a :class:`~nudge._consts.ConstCache`).
    """

    def __init__(self, robot) -> None:
        kin, tree = robot.kinematics, robot.tree
        li = robot.link_names.index(robot.ee_link)
        f = int(tree.link_frame[li])
        if f < 0:
            raise ValueError(f"ee_link {robot.ee_link!r} of {robot.name!r} is fixed to the base: "
                             f"no joint moves it, so its Jacobian and IK are undefined")
        self.frame = f
        self._kin = kin
        anc = torch.as_tensor(kin.ancestors(f)[0], dtype=torch.float64)
        rev = torch.as_tensor(~tree.frame_is_prismatic, dtype=torch.float64)
        q_map = torch.as_tensor(tree.q_map, dtype=torch.float64)
        n_q = q_map.shape[1]
        simple = bool(anc.all()) and bool(rev.all())
        identity = q_map.shape == (n_q, n_q) and torch.equal(q_map, torch.eye(n_q, dtype=torch.float64))
        T_frame_ee = kin.T_frame_link[li] if robot.T_link_ee is None else kin.T_frame_link[li] @ robot.T_link_ee
        lo, hi = robot.lower_limits, robot.upper_limits

        self.consts = ConstCache(functools.partial(_build, T_frame_ee, simple, identity, anc, rev, q_map, lo, hi))

    def pose(self, q: torch.Tensor, c: EEConsts | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``q [N, n_q]`` -> frame poses ``T [N, F, 4, 4]`` and the EE's ``T3 = [R | p] [N, 3, 4]``."""
        c = c or self.consts(q.dtype, q.device)
        T = self._kin.frame_poses(q)
        return T, torch.matmul(T.select(1, self.frame)[:, :3], c.T_frame_ee)

    @staticmethod
    def jacobian_t(c: EEConsts, T: torch.Tensor, T3: torch.Tensor, w: torch.Tensor | float = 1.0) -> torch.Tensor:
        """``J_w^T [N, n_q, 6]`` from :meth:`pose`'s ``T, T3`` (module doc).

        ``J_w`` is the geometric Jacobian with its angular rows scaled by ``w`` (the IK's
        rotation weight; 1 for the plain Jacobian).
        """
        TF = T[:, :, :3]  # [N, F, 3, 4]
        z, o = TF.select(-1, 2), TF.select(-1, 3)
        lin = torch.linalg.cross(z, T3[:, None, :, 3] - o, dim=-1)  # [N, F, 3]
        if c.lin_rev is None:
            Jt = torch.cat([lin, z * w], dim=-1)
        else:
            Jt = torch.cat([lin * c.lin_rev + z * c.lin_pri, z * (w * c.lin_rev)], dim=-1)
        if c.q_map_T is not None:
            Jt = c.q_map_T @ Jt
        return Jt
