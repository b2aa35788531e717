"""End-effector decoders: EEF poses or deltas -> IK -> joints (SPEC section 3).

Action layout of the arm dims: position ``[3]`` (metres, base frame unless stated),
then a rotation in ``rotation`` form (``"axis_angle"`` [3], ``"quaternion"`` wxyz [4],
``"rot6d"`` [6]). Joints come from :func:`nudge.ik.solve_ik_sequence`; the gradient
flows back through the implicit IK gradient :func:`nudge.ik.ik_pullback`, which gives
``(g_p, g_w)``: the gradient with respect to a target perturbation
``T' = (p + dp, Exp(dw) R)`` (space frame).

EEF pose, ``T_i = (a_p, R(a_r))``::

    dC/da_p = g_p,    dC/da_r = Omega_space(a_r)^T g_w

EEF delta in the base frame, ``p_i = p_{i-1} + dp_i``, ``R_i = R(dr_i) R_{i-1}``. A
space perturbation ``dw`` of ``R(dr_j)`` rotates every later ``R_i`` by ``R_i R_j^T dw``::

    dC/ddp_j = sum_{i>=j} g_p_i
    dC/ddr_j = Omega_space(dr_j)^T  R_j sum_{i>=j} R_i^T g_w_i

EEF delta in the EEF frame, ``T_i = T_{i-1} dT_i``. A body perturbation ``xi`` of
``dT_j`` moves every later ``T_i`` by the space twist ``Ad_{T_j} xi``; collecting
``G_j = sum_{i>=j} g_p_i`` and ``M_j = sum_{i>=j} (p_i x g_p_i + g_w_i)``::

    dC/ddp_j = R_{j-1}^T G_j
    dC/ddr_j = Omega_body(dr_j)^T  R_j^T (M_j - p_j x G_j)

Cumulative products of the deltas use a log-depth (Hillis-Steele) scan: ``ceil(log2 H)``
batched products instead of ``H`` sequential ones.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .. import rotations
from .._checks import FAR
from ..ik import IKConfig, IKResult, ik_pullback_unchecked, solve_ik_sequence_unchecked
from .base import ActionDecoder, revcumsum

__all__ = ["EEFPose", "EEFDelta", "EEFContext"]


def _prefix_products(M: torch.Tensor, left: bool) -> torch.Tensor:
    """Inclusive prefix products along dim -3 of ``M [..., H, n, n]``.

    ``left=True``: ``P_i = M_i M_{i-1} ... M_1``; ``left=False``: ``P_i = M_1 ... M_i``.
    """
    H = M.shape[-3]
    eye = torch.eye(M.shape[-1], dtype=M.dtype, device=M.device).expand(*M.shape[:-3], 1, *M.shape[-2:])
    P, off = M, 1
    while off < H:
        shifted = torch.cat([eye.expand(*M.shape[:-3], off, *M.shape[-2:]), P[..., : H - off, :, :]], dim=-3)
        P = P @ shifted if left else shifted @ P
        off *= 2
    return P


class EEFContext(NamedTuple):
    """What an EEF decode hands its pull-back (and the caller: ``ik`` is the IK report)."""

    ik: IKResult  # the chunk's IK solve: q [..., H, n_q], converged, errors [..., H]
    q: torch.Tensor  # [..., H, n_q] IK solutions
    rot: torch.Tensor  # [..., H, k] rotation parameters of the actions
    R: torch.Tensor | None  # [..., H, 3, 3] target rotations (deltas only)
    p: torch.Tensor | None  # [..., H, 3] target positions (EEF-frame deltas only)
    R_prev: torch.Tensor | None  # [..., H, 3, 3] R_{i-1} (EEF-frame deltas only)


class _EEFDecoder(ActionDecoder):
    """Shared IK plumbing and the warm start (see :class:`~nudge.decoders.base.Decoder`).

    The state a decode takes and :meth:`next_state` returns is the previous decode's IK
    solution ``q [..., H, n_q]``: consecutive denoising steps change the chunk little,
    so it seeds the next solve (``reuse_solution=True``, ``ik_mode="parallel"``).
    ``state=None`` is the cold start (seeded from ``q_t``). :meth:`check_state` rejects a
    state of another shape, dtype or device than the chunk's, or with NaN/Inf (within the
    boundary's one finiteness test). The decoder itself holds no state.
    """

    def __init__(self, robot, rotation: str = "axis_angle", ik: IKConfig | None = None,
                 ik_mode: str = "parallel", reuse_solution: bool = True, **kw):
        self.rotation = rotation
        self.native_dim = 3 + rotations.rep_size(rotation)
        super().__init__(robot, **kw)
        if ik_mode not in ("parallel", "sequential"):
            raise ValueError(f"ik_mode must be 'parallel' or 'sequential', got {ik_mode!r}")
        if ik is not None and not isinstance(ik, IKConfig):
            raise ValueError(f"ik must be an IKConfig, got {type(ik).__name__}")
        robot.end_effector  # raises now if the EE link is fixed to the base
        self.ik = ik or IKConfig()
        self.ik_mode = ik_mode
        self.reuse_solution = bool(reuse_solution)
        self._warm = self.reuse_solution and ik_mode == "parallel"

    def check_state(self, state, A: torch.Tensor) -> list[tuple[torch.Tensor, str]]:
        """A warm start must be ``[..., H, n_q]`` joints of the chunk's batch, dtype and
        device (finite: checked with the chunk); ignored without warm starts."""
        if state is None:
            return []
        want = tuple(A.shape[:-1]) + (self.robot.n_q,)
        if not isinstance(state, torch.Tensor) or tuple(state.shape) != want:
            got = tuple(state.shape) if isinstance(state, torch.Tensor) else type(state).__name__
            raise ValueError(f"state must be the previous step's IK solution, a tensor of shape {want} "
                             f"(the chunk's batch and H, n_q joints), got {got}; pass state=None for a cold start")
        if state.dtype != A.dtype or state.device != A.device:
            raise ValueError(f"state ({state.dtype}, {state.device}) must match A0_hat ({A.dtype}, {A.device})")
        return [(state, "state")] if self._warm else []

    def next_state(self, ctx: EEFContext) -> torch.Tensor | None:
        """The IK solution of this decode, the seed of the next (None without warm starts)."""
        return ctx.q if self._warm else None

    def _solve(self, T: torch.Tensor, q_t: torch.Tensor, state: torch.Tensor | None) -> IKResult:
        """IK of ``T [..., H, 4, 4]`` from ``q_t``, seeded with ``state`` when it fits (class doc)."""
        seed = state if self._warm else None  # checked by check_state at the boundary
        return solve_ik_sequence_unchecked(self.robot, T, q_t, self.ik, q_init=seed, mode=self.ik_mode)

    def _twist_grad(self, ctx: EEFContext, grad_q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g = ik_pullback_unchecked(self.robot, ctx.q, grad_q, self.ik.damping)
        return g[..., :3], g[..., 3:]


def _pose(R: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    T = torch.cat([R, p.unsqueeze(-1)], dim=-1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=R.dtype, device=R.device).expand(*R.shape[:-2], 1, 4)
    return torch.cat([T, bottom], dim=-2)


def _far_clamped(rot: torch.Tensor) -> torch.Tensor:
    """Rotation parameters clamped to ``+-FAR`` (1e18 in float32): the norms the rotation maps
    square stay finite, so a far waypoint decodes to finite joints instead of NaN (the IK
    clamps far positions the same way). Identity for every value within ``FAR``; beyond it
    the rotation is meaningless anyway (a rotation vector of 1e20 rad)."""
    far = FAR[rot.dtype]
    return rot.clamp(-far, far)


class EEFPose(_EEFDecoder):
    """Absolute EEF targets ``a_i = (p, rotation)`` in the base frame.

    Args:
        robot: the robot (its ``ee_link`` is the controlled frame).
        rotation: ``"axis_angle"``, ``"quaternion"`` (wxyz) or ``"rot6d"``.
        ik: :class:`~nudge.ik.IKConfig`; ``ik_mode``: ``"parallel"`` or ``"sequential"``.
        reuse_solution: seed IK with the ``state`` passed in (the previous step's solution).
        Other keywords: see :class:`~nudge.decoders.base.ActionDecoder`.
    """

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state=None):
        rot = _far_clamped(a[..., 3:])
        ik = self._solve(_pose(rotations.to_matrix_unchecked(self.rotation, rot), a[..., :3]), q_t, state)
        return ik.q, EEFContext(ik, ik.q, rot, None, None, None)

    def _pullback(self, ctx: EEFContext, grad_q: torch.Tensor) -> torch.Tensor:
        g_p, g_w = self._twist_grad(ctx, grad_q)
        Om = rotations.omega_jacobian_unchecked(self.rotation, ctx.rot, "space")  # [..., H, 3, k]
        g_r = (Om.transpose(-1, -2) @ g_w.unsqueeze(-1)).squeeze(-1)
        return torch.cat([g_p, g_r], dim=-1)


class EEFDelta(_EEFDecoder):
    """EEF deltas chained from the current pose ``T_t = FK(q_t)``.

    Args:
        frame: ``"base"`` (``p_i = p_{i-1} + dp_i``, ``R_i = R(dr_i) R_{i-1}``; LIBERO/OSC
            style) or ``"ee"`` (``T_i = T_{i-1} dT_i``).
        action_scale: e.g. LIBERO's ``(0.05, 0.05, 0.05, 0.5, 0.5, 0.5)`` (+-1 -> 5 cm, 0.5 rad).
        Other arguments as :class:`EEFPose`.
    """

    def __init__(self, robot, rotation: str = "axis_angle", frame: str = "base", **kw):
        if frame not in ("base", "ee"):
            raise ValueError(f"frame must be 'base' or 'ee', got {frame!r}")
        self.frame = frame
        super().__init__(robot, rotation, **kw)

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state=None):
        T_t = self.robot.ee_pose_unchecked(q_t)  # [..., 4, 4]
        rot = _far_clamped(a[..., 3:])
        dR = rotations.to_matrix_unchecked(self.rotation, rot)  # [..., H, 3, 3]
        R_t, p_t = T_t[..., :3, :3].unsqueeze(-3), T_t[..., :3, 3].unsqueeze(-2)
        if self.frame == "base":
            R = _prefix_products(dR, left=True) @ R_t
            p = p_t + torch.cumsum(a[..., :3], dim=-2)
            ik = self._solve(_pose(R, p), q_t, state)
            return ik.q, EEFContext(ik, ik.q, rot, R, None, None)
        P = _prefix_products(_pose(dR, a[..., :3]), left=False)  # dT_1 ... dT_i
        T = T_t.unsqueeze(-3) @ P
        ik = self._solve(T, q_t, state)
        R = T[..., :3, :3]
        R_prev = torch.cat([R_t, R[..., :-1, :, :]], dim=-3)
        far = FAR[T.dtype]  # a far target's lever arm (the IK clamps it the same way): finite products
        return ik.q, EEFContext(ik, ik.q, rot, R, T[..., :3, 3].clamp(-far, far), R_prev)

    def _pullback(self, ctx: EEFContext, grad_q: torch.Tensor) -> torch.Tensor:
        g_p, g_w = self._twist_grad(ctx, grad_q)
        R = ctx.R
        if self.frame == "base":
            U = revcumsum((R.transpose(-1, -2) @ g_w.unsqueeze(-1)).squeeze(-1))
            g_dw = (R @ U.unsqueeze(-1)).squeeze(-1)
            Om = rotations.omega_jacobian_unchecked(self.rotation, ctx.rot, "space")
            g_r = (Om.transpose(-1, -2) @ g_dw.unsqueeze(-1)).squeeze(-1)
            return torch.cat([revcumsum(g_p), g_r], dim=-1)
        G = revcumsum(g_p)
        M = revcumsum(torch.linalg.cross(ctx.p, g_p) + g_w)
        g_dp = (ctx.R_prev.transpose(-1, -2) @ G.unsqueeze(-1)).squeeze(-1)
        g_xi = (R.transpose(-1, -2) @ (M - torch.linalg.cross(ctx.p, G)).unsqueeze(-1)).squeeze(-1)
        Om = rotations.omega_jacobian_unchecked(self.rotation, ctx.rot, "body")
        g_r = (Om.transpose(-1, -2) @ g_xi.unsqueeze(-1)).squeeze(-1)
        return torch.cat([g_dp, g_r], dim=-1)
