"""Batched damped-least-squares inverse kinematics and its implicit gradient.

Frames and units (SPEC section 2): targets are ``T_base_ee [..., 4, 4]`` of
``robot.ee_link`` in the robot's base frame, metres and radians. Rotation perturbations
are in the SPACE (base) frame: ``T' = (p + dp, Exp(dw) R)``, the convention of the
geometric Jacobian :meth:`nudge.Robot.ee_jacobian` (rows 0-2 linear, 3-5 angular).

Algorithm (:func:`solve_ik`): Levenberg-Marquardt-damped least squares with an active
set for the joint limits. With ``W = diag(1, 1, 1, w, w, w)`` (``w =
IKConfig.rot_weight``, metres per radian) and, at the current ``q``,

    e = W [p_t - p(q); Log(R_t R(q)^T)]        (position, then SPACE-frame rotation)
    J_w = W J(q),   E = |e|^2,   mu = lambda^2 + error_damping * E
    dq = J_w^T (J_w J_w^T + mu I)^{-1} e       (one batched 6x6 solve)

then ``dq`` is clipped to ``[-max_step, max_step]`` per joint, applied and projected onto
the joint limits. The error-dependent term of ``mu`` (Sugihara, "Solvability-unconcerned
inverse kinematics by the Levenberg-Marquardt method", 2011) keeps far-away steps short
and vanishes near the solution, where the iteration is Gauss-Newton (fast local
convergence). Joints sitting at a limit whose descent direction ``J_w^T e`` points out
of the box are dropped from that step's Jacobian (else projection stalls the solve).

Each batch element stops moving as soon as it meets both tolerances
(``|p_t - p| <= tol_pos`` and angle ``<= tol_rot``), so its result never depends on the
rest of the batch; the loop ends after ``max_iters`` steps or, in eager mode, once every
element has converged (a fixed count under ``torch.compile``). Elements that never
converge return the iterate with the smallest weighted error ``|dp|^2 + w^2 angle^2``
seen, with ``converged = False``. Nothing in the loop can produce NaN: the rotation
error is ``theta / (2 sin theta) * sum_i r_i x t_i`` with the divisor floored and
``theta`` from ``atan2``, and the damped system is positive definite.

Implicit gradient (:func:`ik_pullback`). At a solution, ``J dq = [dp; dw]`` to first
order; the decoders of SPEC section 3 use the damped pseudo-inverse
``J^+ = J^T (J J^T + lambda^2 I)^{-1}``, so a joint gradient ``g = dC/dq`` pulls back
to the target as ``J^{+T} g = (J J^T + lambda^2 I)^{-1} J g`` (``[..., 6]``: ``dC/dp``
then ``dC/dw``). For a 6-DOF arm away from singularities this is the exact derivative
of the converged solution as ``lambda -> 0``; for a redundant arm it is the
minimum-norm choice (the null-space motion depends on the seed, not the target).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from ._checks import FAR, check_tensor, is_compiling
from ._consts import ConstCache
from .robot.model import Robot

__all__ = ["IKConfig", "IKResult", "solve_ik", "solve_ik_sequence", "solve_ik_sequence_unchecked", "ik_pullback",
           "ik_pullback_unchecked"]

_SEQ_MODES = ("parallel", "sequential")


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class IKConfig:
    """Settings of :func:`solve_ik` (defaults tuned on the Panda and UR5e, see docs/ik.md)."""

    max_iters: int = 30
    """Maximum number of damped-least-squares steps per solve (>= 1)."""
    tol_pos: float = 1e-4
    """Position tolerance, metres: converged when ``|p_target - p| <= tol_pos`` (> 0) ..."""
    tol_rot: float = 1e-3
    """... and the rotation angle between target and pose is ``<= tol_rot`` radians (> 0)."""
    damping: float = 3e-3
    """``lambda`` of the damped pseudo-inverse, metres (> 0): bounds steps near singularities."""
    error_damping: float = 0.05
    """Error-dependent damping (Sugihara 2011), dimensionless (>= 0): the damped system is
    ``J_w J_w^T + (lambda^2 + error_damping * E) I`` with ``E = |dp|^2 + (w angle)^2`` (m^2),
    so far from the target steps are short and careful, and near it the iteration is
    Gauss-Newton with ``lambda`` only (fast local convergence)."""
    rot_weight: float = 0.3
    """Weight of the rotation residual against the position residual, metres per radian (> 0)."""
    max_step: float = 0.5
    """Largest change of any joint per step, radians (metres for prismatic joints) (> 0)."""
    clamp_to_limits: bool = True
    """Project the seed and every iterate onto the joint limits (with the active set
    described in the module docstring). ``False`` ignores the limits."""

    def __post_init__(self):
        if not isinstance(self.max_iters, int) or isinstance(self.max_iters, bool) or self.max_iters < 1:
            raise ValueError(f"IKConfig.max_iters must be an int >= 1, got {self.max_iters!r}")
        positive = ("tol_pos", "tol_rot", "damping", "rot_weight", "max_step")
        for name in (*positive, "error_damping"):
            v = getattr(self, name)
            number = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not number or not (v > 0 if name in positive else v >= 0):
                bound = "> 0" if name in positive else ">= 0"
                raise ValueError(f"IKConfig.{name} must be a finite number {bound}, got {v!r}")
        if not isinstance(self.clamp_to_limits, bool):
            raise ValueError(f"IKConfig.clamp_to_limits must be a bool, got {self.clamp_to_limits!r}")


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class IKResult:
    """What :func:`solve_ik` / :func:`solve_ik_sequence` return (batch dims ``...``)."""

    q: torch.Tensor
    """``[..., n_q]`` the solution (the best iterate where not converged)."""
    converged: torch.Tensor
    """``[...]`` bool: both tolerances met."""
    iterations: torch.Tensor
    """``[...]`` int64: steps taken before converging (``max_iters`` if never; chunk steps
    re-solved by :func:`solve_ik_sequence`'s repair sweep count both solves)."""
    pos_err: torch.Tensor
    """``[...]`` position error ``|p_target - p(q)|`` at ``q``, metres."""
    rot_err: torch.Tensor
    """``[...]`` rotation angle between target and ``R(q)`` at ``q``, radians."""

    @property
    def success_rate(self) -> float:
        """Fraction of converged elements (1.0 for an empty batch)."""
        n = self.converged.numel()
        return float(self.converged.sum()) / n if n else 1.0

    def summary(self) -> str:
        """One line: converged fraction, iteration and error statistics."""
        n = self.converged.numel()
        if n == 0:
            return "IK: empty batch"
        it = self.iterations.reshape(-1).to(torch.float64)
        pe = self.pos_err.reshape(-1).to(torch.float64)
        re = self.rot_err.reshape(-1).to(torch.float64)
        return (f"IK: {int(self.converged.sum())}/{n} converged ({100 * self.success_rate:.1f}%), "
                f"iterations median {it.median().item():.0f} max {it.max().item():.0f}, "
                f"pos err median {pe.median().item():.2e} max {pe.max().item():.2e} m, "
                f"rot err median {re.median().item():.2e} max {re.max().item():.2e} rad")


# --------------------------------------------------------------------------- kernels
def _rot_residual(Rt4: torch.Tensor, T3: torch.Tensor, one: torch.Tensor):
    """``(s = sum_i r_i x t_i [N, 3], |s| [N, 1], theta [N, 1])`` for ``Log(R_t R^T) = theta * axis``.

    ``sum_i r_i x t_i = vee(M - M^T) = 2 sin(theta) axis`` with ``M = R_t R^T`` and
    ``r_i, t_i`` the columns of ``R, R_t``; ``tr(M) - 1 = 2 cos(theta)``; ``theta``
    comes from ``atan2``, accurate on all of ``[0, pi]``. ``T3 = [R | p]`` and
    ``Rt4 = [R_t | 0]`` (``[N, 3, 4]``): the zero column makes ``p`` drop out.
    """
    s = torch.linalg.cross(T3, Rt4, dim=-2).sum(-1)  # [N, 3]
    sn = (s * s).sum(-1, keepdim=True).sqrt()
    cs = (T3 * Rt4).sum(-1).sum(-1, keepdim=True) - one
    return s, sn, torch.atan2(sn, cs)


class _Scalars(NamedTuple):
    """A config's numbers as 0-dim tensors (ops with Python scalars cost extra copies)."""

    w: torch.Tensor
    tol_p2: torch.Tensor
    tol_r: torch.Tensor
    one: torch.Tensor
    zero: torch.Tensor
    tiny: torch.Tensor
    max_step: torch.Tensor
    neg_max_step: torch.Tensor
    lam2_eye: torch.Tensor  # [6, 6] lambda^2 I
    beta_eye: torch.Tensor  # [6, 6] error_damping I
    eye6: torch.Tensor  # [6, 6] I


@functools.lru_cache(maxsize=64)
def _scalars(cfg: IKConfig) -> ConstCache[_Scalars]:
    """A config's :class:`_Scalars` per (dtype, device)."""

    def build(dtype: torch.dtype, device: torch.device) -> _Scalars:
        v = torch.tensor([cfg.rot_weight, cfg.tol_pos ** 2, cfg.tol_rot, 1.0, 0.0, 1e-12, cfg.max_step,
                          -cfg.max_step], dtype=dtype, device=device)
        eye = torch.eye(6, dtype=dtype, device=device)
        return _Scalars(*v.unbind(), eye * cfg.damping ** 2, eye * cfg.error_damping, eye)

    return ConstCache(build)


@torch.no_grad()
def _solve_flat(robot: Robot, T_t: torch.Tensor, q: torch.Tensor, cfg: IKConfig):
    """The DLS loop on flat tensors ``T_t [N, 4, 4]``, ``q [N, n_q]``.

    Returns ``(q, converged, iterations, pos_err, rot_err)``. Written for few tensor ops
    per iteration (each costs microseconds on a CPU thread): the per-element
    bookkeeping (best iterate, iteration counts) is read off the stacked history once,
    after the loop.
    """
    ee = robot.end_effector
    c = ee.consts(q.dtype, q.device)
    k = _scalars(cfg)(q.dtype, q.device)
    p_t = T_t[:, :3, 3].clamp(-FAR[q.dtype], FAR[q.dtype])  # far targets: the squared error stays finite
    Rt4 = torch.cat([T_t[:, :3, :3], torch.zeros_like(p_t).unsqueeze(-1)], dim=-1)  # [R_t | 0]
    clamp = cfg.clamp_to_limits
    if clamp:
        q = torch.clamp(q, c.lo, c.hi)
    eager = not is_compiling()
    hist_q, hist_p2, hist_th, hist_act = [], [], [], []
    act = None
    for it in range(cfg.max_iters + 1):
        T, T3 = ee.pose(q, c)
        dp = p_t - T3[:, :, 3]
        s, sn, theta = _rot_residual(Rt4, T3, k.one)  # [N, 3], [N, 1], [N, 1]
        p2 = (dp * dp).sum(-1, keepdim=True)
        nc = (p2 > k.tol_p2) | (theta > k.tol_r)
        act = nc if act is None else act & nc  # [N, 1]: not yet converged
        hist_q.append(q)
        hist_p2.append(p2)
        hist_th.append(theta)
        hist_act.append(act)
        if it == cfg.max_iters or (eager and not bool(act.any())):
            break
        # Converged elements keep iterating (harmlessly; cheaper than masking them): their
        # result is read from the history at the iterate where they first converged.
        Jt = ee.jacobian_t(c, T, T3, k.w)
        e = torch.cat([dp, s * (theta * k.w / sn.clamp_min(k.tiny))], dim=-1).unsqueeze(-1)  # W [dp; log]
        if clamp:
            # Active set: a joint at a limit whose descent direction J_w^T e_w points out
            # of the box sits this step out (projection alone would stall the solve).
            g = torch.bmm(Jt, e).squeeze(-1)
            Jt = torch.where((q != torch.where(g < k.zero, c.lo, c.hi)).unsqueeze(-1), Jt, k.zero)
        D = torch.addcmul(k.lam2_eye, (e * e).sum(-2, keepdim=True), k.beta_eye)  # (lam^2 + beta E) I
        A = torch.baddbmm(D, Jt.transpose(-1, -2), Jt)
        dq = torch.bmm(Jt, torch.linalg.solve_ex(A, e)[0]).squeeze(-1)
        q = q + torch.clamp(dq, k.neg_max_step, k.max_step)
        if clamp:
            q = torch.clamp(q, c.lo, c.hi)
    conv = ~act[:, 0]
    K = len(hist_q)
    if K == 1:
        return q, conv, torch.zeros_like(conv, dtype=torch.int64), hist_p2[0][:, 0].sqrt(), hist_th[0][:, 0]
    iters = torch.cat(hist_act, -1).sum(-1)  # index of the first converged iterate (K if none)
    P2, TH = torch.cat(hist_p2, -1), torch.cat(hist_th, -1)  # [N, K]
    best = torch.where(conv, iters, torch.argmin(P2 + TH * TH * (k.w * k.w), dim=-1))  # [N]
    Q = torch.stack(hist_q, dim=1)  # [N, K, n_q]
    q_out = torch.gather(Q, 1, best[:, None, None].expand(-1, 1, Q.shape[-1])).squeeze(1)
    m = torch.gather(torch.stack([P2, TH], dim=-1), 1, best[:, None, None].expand(-1, 1, 2)).squeeze(1)
    return q_out, conv, iters.clamp_max(K - 1), m[:, 0].sqrt(), m[:, 1]


# --------------------------------------------------------------------------- validation
def _check_T(T: object, name: str, last_dims: tuple, expected: str) -> torch.Tensor:
    """Shape, finiteness and ``R^T R = I`` of target poses (only ``[:3, :4]`` is read)."""
    T = check_tensor(T, name, last_dims=last_dims, expected=expected)
    if is_compiling() or T.numel() == 0:
        return T
    R = T[..., :3, :3]
    dev = (R.transpose(-1, -2) @ R - torch.eye(3, dtype=T.dtype, device=T.device)).abs().amax()
    tol = 1e-6 if T.dtype == torch.float64 else 1e-3
    if bool(dev > tol):
        raise ValueError(f"{name}[..., :3, :3] must be rotation matrices (R^T R = I within {tol}); "
                         f"largest deviation {float(dev):.3g}")
    return T


def _check_same(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    if a.dtype != b.dtype or a.device != b.device:
        raise ValueError(f"{name_a} ({a.dtype}, {a.device}) and {name_b} ({b.dtype}, {b.device}) "
                         f"must share dtype and device")


def _batch(a: torch.Size, b: torch.Size) -> torch.Size:
    """Broadcast two batch shapes (fast path when equal)."""
    return a if a == b else torch.broadcast_shapes(a, b)


def _config(config: IKConfig | None) -> IKConfig:
    if config is None:
        return IKConfig()
    if not isinstance(config, IKConfig):
        raise ValueError(f"config must be an IKConfig, got {type(config).__name__}")
    return config


# --------------------------------------------------------------------------- public API
def solve_ik(robot: Robot, T_target: torch.Tensor, q_init: torch.Tensor,
             config: IKConfig | None = None) -> IKResult:
    """Batched damped-least-squares IK of ``robot.ee_link`` (see the module docstring).

    Args:
        robot: the robot.
        T_target: target poses ``T_base_ee [..., 4, 4]`` (rotation part orthonormal).
        q_init: seeds ``[..., n_q]``; batch dims broadcast against ``T_target``'s.
        config: :class:`IKConfig` (default ``IKConfig()``).

    Returns:
        :class:`IKResult` with ``q [..., n_q]`` and ``converged, iterations, pos_err,
        rot_err [...]``. Unreachable targets return the closest iterate found (finite,
        within limits when ``clamp_to_limits``) with ``converged = False``.

    Raises:
        ValueError: wrong shapes (names the tensor and the expected shape), NaN/Inf,
            mismatched dtype/device, a non-rotation target, a bad config.
    """
    cfg = _config(config)
    T_target = _check_T(T_target, "T_target", (4, 4), "[..., 4, 4] (T_base_ee)")
    q_init = robot.check_q(q_init, "q_init")
    _check_same(T_target, q_init, "T_target", "q_init")
    batch = _batch(T_target.shape[:-2], q_init.shape[:-1])
    T = T_target.expand(*batch, 4, 4).reshape(-1, 4, 4)
    q0 = q_init.expand(*batch, robot.n_q).reshape(-1, robot.n_q)
    q, conv, iters, pe, re = _solve_flat(robot, T, q0, cfg)
    return IKResult(q.reshape(*batch, robot.n_q), conv.reshape(batch), iters.reshape(batch),
                    pe.reshape(batch), re.reshape(batch))


def solve_ik_sequence(robot: Robot, T_targets: torch.Tensor, q_t: torch.Tensor,
                      config: IKConfig | None = None, q_init: torch.Tensor | None = None,
                      mode: str = "parallel") -> IKResult:
    """IK of a chunk of targets ``T_targets [..., H, 4, 4]`` starting from joints ``q_t``.

    Two ways to seed the ``H`` solves:

    * ``mode="sequential"``: step ``i`` is seeded with the solution of step ``i - 1``
      (step 1 with ``q_t``): ``q_{t+i} = IK(T_i; q_{t+i-1})``, the decoder semantics of
      SPEC section 3, taken literally. ``H`` dependent solves (each batched over ``...``).
    * ``mode="parallel"`` (default): all ``H`` steps are solved at once as one batch,
      step ``i`` seeded with ``q_init[..., i, :]`` when given (e.g. the previous call's
      solution for a slightly changed chunk: the guidance loop decodes a new ``A0_hat``
      at every denoising step) and with ``q_t`` otherwise. Steps that this shared seed
      fails to bring within tolerance are then re-solved, front to back, seeded with
      their predecessor's solution (the sequential rule, applied only where needed; one
      host sync when nothing failed). Over 10x faster than ``"sequential"`` on one CPU
      thread (docs/ik.md). Along a smooth path both modes reach the same targets; for a
      6-DOF arm away from singularities they give the same solutions (the branch is the
      seed's); for a redundant arm the null-space posture can differ slightly (seeded
      from ``q_t`` it stays close to ``q_t``'s, sequentially it drifts along the path).

    ``q_init`` is for ``"parallel"`` mode only (giving it with ``"sequential"`` raises).
    Under ``torch.compile`` the repair sweep is skipped (it needs host syncs).

    Args:
        robot: the robot.
        T_targets: ``[..., H, 4, 4]`` target EE poses.
        q_t: ``[..., n_q]`` current joints.
        config: :class:`IKConfig`.
        q_init: optional ``[..., H, n_q]`` seeds for ``"parallel"`` mode.
        mode: ``"parallel"`` or ``"sequential"``.

    Returns:
        :class:`IKResult` with ``q [..., H, n_q]`` and the rest ``[..., H]``.
    """
    cfg = _config(config)
    if mode not in _SEQ_MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {list(_SEQ_MODES)}")
    if mode == "sequential" and q_init is not None:
        raise ValueError("q_init seeds mode='parallel'; mode='sequential' seeds each step with the previous solution")
    T_targets = _check_T(T_targets, "T_targets", (None, 4, 4), "[..., H, 4, 4] (T_base_ee per chunk step)")
    q_t = robot.check_q(q_t, "q_t")
    _check_same(T_targets, q_t, "T_targets", "q_t")
    if q_init is not None:
        H, n_q = T_targets.shape[-3], robot.n_q
        q_init = check_tensor(q_init, "q_init", last_dims=(H, n_q), min_ndim=2,
                              expected=f"[..., {H}, {n_q}] (one seed per chunk step)")
        _check_same(q_init, q_t, "q_init", "q_t")
    return solve_ik_sequence_unchecked(robot, T_targets, q_t, cfg, q_init, mode)


def solve_ik_sequence_unchecked(robot: Robot, T_targets: torch.Tensor, q_t: torch.Tensor, config: IKConfig,
                                q_init: torch.Tensor | None = None, mode: str = "parallel") -> IKResult:
    """The kernel of :func:`solve_ik_sequence`: same arguments, nothing checked.

    For callers whose inputs are valid by construction (a decoder's targets built from
    checked actions): ``T_targets [..., H, 4, 4]`` with rotation blocks, ``q_t [..., n_q]``
    and ``q_init [..., H, n_q]`` (or None) finite and on one dtype and device, ``config``
    an :class:`IKConfig`, ``mode`` one of ``"parallel"``, ``"sequential"``. The only
    host synchronisations are the solver's own (the early exit of the DLS loop, one per
    iteration, and the repair sweep's test for unconverged steps, one when none failed).
    """
    cfg = config
    H, n_q = T_targets.shape[-3], robot.n_q
    batch = _batch(T_targets.shape[:-3], q_t.shape[:-1])
    T = T_targets.expand(*batch, H, 4, 4)
    if H == 0 or T.numel() == 0:  # empty chunk or batch
        z = T_targets.new_zeros(*batch, H)
        return IKResult(T_targets.new_zeros(*batch, H, n_q), z.bool(), z.long(), z, z.clone())
    if mode == "sequential":
        T = T.reshape(-1, H, 4, 4)
        q = q_t.expand(*batch, n_q).reshape(-1, n_q)
        outs = []
        for i in range(H):
            out = _solve_flat(robot, T[:, i], q, cfg)
            q = out[0]
            outs.append(out)
        q, conv, iters, pe, re = (torch.stack(x, dim=1) for x in zip(*outs))
    else:
        if q_init is None:
            seed = q_t.expand(*batch, n_q).unsqueeze(-2).expand(*batch, H, n_q)
        else:
            seed = q_init.expand(*batch, H, n_q)
        M = T.reshape(-1, H, 4, 4).shape[0]
        out = _solve_flat(robot, T.reshape(-1, 4, 4), seed.reshape(-1, n_q), cfg)
        q, conv, iters, pe, re = (x.reshape(M, H, *x.shape[1:]) for x in out)
        if not is_compiling() and H > 1:
            q_t_flat = q_t.expand(*batch, n_q).reshape(M, n_q)
            q, conv, iters, pe, re = _repair(robot, T.reshape(M, H, 4, 4), q_t_flat, (q, conv, iters, pe, re),
                                             cfg, retry_first=q_init is not None)
    return IKResult(q.reshape(*batch, H, n_q), conv.reshape(*batch, H), iters.reshape(*batch, H),
                    pe.reshape(*batch, H), re.reshape(*batch, H))


def _repair(robot: Robot, T: torch.Tensor, q_t: torch.Tensor, out: tuple, cfg: IKConfig, retry_first: bool):
    """Sweeps that re-solve unconverged chunk steps seeded with their predecessor's solution.

    ``T [M, H, 4, 4]``, ``q_t [M, n_q]``, ``out`` the ``[M, H, ...]`` results of the parallel
    solve. A sweep re-solves (as one batch) every unconverged step whose predecessor
    converged (step 1's predecessor is ``q_t``, retried only when the parallel pass was
    seeded from ``q_init``), seeded with that solution: the sequential semantics, applied
    where the shared seed failed. Sweeps repeat while they make progress, so a run of
    failures far along a chunk is fixed front to back; an unreachable step stops the
    wave. The new result is kept where it converged or lowered the weighted error;
    ``iterations`` adds both solves' steps. Costs one host sync when nothing failed.
    """
    q, conv, iters, pe, re = out
    w2 = cfg.rot_weight ** 2
    tried = torch.zeros_like(conv)
    for _ in range(conv.shape[1]):
        prev_ok = torch.cat([torch.full_like(conv[:, :1], retry_first), conv[:, :-1]], dim=1)
        cand = ~conv & prev_ok & ~tried
        if not bool(cand.any()):
            break
        idx = cand.nonzero(as_tuple=True)
        seeds = torch.cat([q_t[:, None], q[:, :-1]], dim=1)[idx]
        nq, nc, ni, npe, nre = _solve_flat(robot, T[idx], seeds, cfg)
        keep = nc | (npe * npe + w2 * nre * nre < pe[idx] ** 2 + w2 * re[idx] ** 2)
        sel = tuple(i[keep] for i in idx)
        q, conv, pe, re = q.clone(), conv.clone(), pe.clone(), re.clone()
        q[sel], conv[sel], pe[sel], re[sel] = nq[keep], nc[keep], npe[keep], nre[keep]
        iters = iters.index_put(idx, iters[idx] + ni)
        tried = tried.index_put(idx, torch.ones_like(nc))
    return q, conv, iters, pe, re


def ik_pullback(robot: Robot, q: torch.Tensor, grad_q: torch.Tensor, damping: float = 1e-2) -> torch.Tensor:
    """Implicit IK gradient: joint gradient ``grad_q`` at solution ``q`` -> target gradient.

    Returns ``J^{+T} g = (J J^T + lambda^2 I)^{-1} J g`` ``[..., 6]``, ordered
    ``(dC/dp, dC/dw)``: the gradient with respect to a perturbation of the target
    ``T' = (p + dp, Exp(dw) R)`` (``dw`` in the SPACE/base frame), where
    ``J = robot.ee_jacobian(q)`` and ``J^+ = J^T (J J^T + lambda^2 I)^{-1}`` is the
    damped pseudo-inverse with which ``dq = J^+ [dp; dw]``. Unweighted: as
    ``lambda -> 0`` and ``J`` of full row rank the pseudo-inverse does not depend on the
    rotation weight used while solving. Pure tensor algebra: works under
    ``torch.inference_mode()``, on CPU and CUDA, in float32 and float64. To reach an
    axis-angle / quaternion / 6D parametrisation of the target rotation multiply the
    rotation part by :func:`nudge.rotations.omega_jacobian` (space frame) transposed.

    Args:
        robot: the robot.
        q: ``[..., n_q]`` IK solutions.
        grad_q: ``[..., n_q]`` ``dC/dq`` at ``q``.
        damping: ``lambda`` (metres, > 0; e.g. 1e-6 for the undamped pseudo-inverse of a
            well-conditioned ``J``). Larger values bound the gradient near singularities.

    Returns:
        ``[..., 6]``: ``dC/dp`` (rows 0-2) and ``dC/dw`` (rows 3-5).
    """
    number = isinstance(damping, (int, float)) and not isinstance(damping, bool) and math.isfinite(damping)
    if not number or damping <= 0:
        raise ValueError(f"damping must be a finite number > 0, got {damping!r}")
    q = robot.check_q(q, "q")
    grad_q = robot.check_q(grad_q, "grad_q")
    _check_same(q, grad_q, "q", "grad_q")
    return ik_pullback_unchecked(robot, q, grad_q, float(damping))


def ik_pullback_unchecked(robot: Robot, q: torch.Tensor, grad_q: torch.Tensor, damping: float) -> torch.Tensor:
    """The kernel of :func:`ik_pullback`: same arguments and result, nothing checked
    (``q``, ``grad_q [..., n_q]`` finite, one dtype and device; ``damping > 0``). No host
    synchronisation."""
    batch = _batch(q.shape[:-1], grad_q.shape[:-1])
    n_q = robot.n_q
    ee = robot.end_effector
    c = ee.consts(q.dtype, q.device)
    q = q.expand(*batch, n_q).reshape(-1, n_q)
    Jt = ee.jacobian_t(c, *ee.pose(q, c), 1.0)
    g = grad_q.expand(*batch, n_q).reshape(-1, n_q, 1)
    eye6 = _scalars(IKConfig())(q.dtype, q.device).eye6
    A = torch.baddbmm(eye6 * (damping ** 2), Jt.transpose(-1, -2), Jt)  # J J^T + lambda^2 I
    Jg = torch.bmm(Jt.transpose(-1, -2), g)  # [N, 6, 1]
    return torch.linalg.solve_ex(A, Jg)[0].reshape(*batch, 6)
