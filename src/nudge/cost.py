"""The whole-body collision cost of SPEC section 3 and its analytic joint gradient.

For a joint trajectory ``q [..., H, n_q]`` and spheres ``(c_j, r_j)`` on links ``l_j``::

    C(q) = sum_i sum_j h_ij^2,    h_ij = [ d_safe - phi(p_ij) + r_j ]_+,
    p_ij = T_{l_j}(q_i) c_j

    dC/dp_ij = -2 h_ij grad phi(p_ij)
    dC/dq_i  = sum_j (dC/dp_ij)^T J_j(q_i)      (analytic pull-back, no autograd)

The hinge is one-sided: spheres that clear every obstacle by at least ``d_safe``
contribute exactly zero cost and zero gradient; at the hinge itself (``h = 0``) the
gradient is zero (the one-sided derivative of ``h^2`` is 0 there), and deep
penetration gives a finite gradient of magnitude ``2 h`` per sphere.

Optional sub-steps (``substeps = n``) add ``n`` linearly interpolated configurations
between consecutive chunk configurations (a swept-volume approximation); the gradient
at an interpolated configuration ``(1 - s) q_a + s q_b`` is split ``(1 - s)`` to ``q_a``
and ``s`` to ``q_b``.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import torch

from nudge._consts import ConstCache
from ._checks import FLOAT_DTYPES, check_all_finite, check_length, check_tensor, is_compiling
from .robot.model import Robot
from .world.base import SDF, distance_kernel

__all__ = ["CollisionCost", "CostDiagnostics"]


@dataclass(frozen=True)
class CostDiagnostics:
    """Per-step, per-sphere clearance of one trajectory batch.

    Attributes:
        clearance: ``[..., H, S]`` signed gap ``phi(p) - r`` of every sphere (metres;
            ``< 0`` means the sphere penetrates an obstacle).
        min_clearance: ``[..., H]`` the smallest clearance at each step.
        violating: ``[..., H, S]`` bool, the sphere is within ``d_safe`` (hinge > 0).
        colliding: ``[..., H, S]`` bool, the sphere penetrates (clearance < 0).
        sphere_links: ``[S]`` the link of each sphere.
    """

    clearance: torch.Tensor
    min_clearance: torch.Tensor
    violating: torch.Tensor
    colliding: torch.Tensor
    sphere_links: tuple[str, ...]

    def violating_links(self) -> list[str]:
        """Links with at least one violating sphere anywhere in the batch, in robot order."""
        hit = self.violating.reshape(-1, len(self.sphere_links)).any(0).tolist()
        seen: list[str] = []
        for link, h in zip(self.sphere_links, hit):
            if h and link not in seen:
                seen.append(link)
        return seen

    def violating_spheres(self) -> list[int]:
        """Indices of spheres violating anywhere in the batch."""
        hit = self.violating.reshape(-1, len(self.sphere_links)).any(0)
        return torch.nonzero(hit).flatten().tolist()


def _threshold(robot: Robot, d_safe: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return robot.radii(dtype, device) + d_safe


def _cast(x: torch.Tensor, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return x.to(dtype=dtype, device=device)


class CollisionCost:
    """Hinge-squared whole-body collision cost (module doc has the math).

    Args:
        robot: kinematics and collision spheres.
        world: any :class:`~nudge.world.SDF` (analytic primitives, a union, a voxel ESDF).
        d_safe: safety margin, metres, finite, ``>= 0`` and at most ``1e15``
            (:data:`nudge._checks.MAX_LENGTH`; beyond it the hinge's squares overflow float32).
        substeps: interpolated configurations between consecutive chunk steps
            (0 = only the chunk's own configurations, as in the paper).

    ``cost(q_traj, q_start=None) -> (value [...], grad_q [..., H, n_q])``; ``q_start
    [..., n_q]`` (the current joints) only matters with ``substeps > 0``, where the
    segment from it to ``q_traj[..., 0, :]`` is checked too.
    """

    def __init__(self, robot: Robot, world: SDF, d_safe: float = 0.02, substeps: int = 0):
        d_safe = check_length(d_safe, "d_safe")  # finite, >= 0, <= 1e15 m (inf gave NaN costs)
        if not (isinstance(substeps, int) and substeps >= 0):
            raise ValueError(f"substeps must be an int >= 0, got {substeps!r}")
        if not isinstance(world, SDF):
            raise ValueError(f"world must implement the SDF protocol (distance, is_empty), got {type(world).__name__}")
        self.robot = robot
        self.world = world
        self.d_safe = float(d_safe)
        self.substeps = substeps
        _warn_if_band_too_narrow(robot, world, self.d_safe)
        self._threshold = ConstCache(functools.partial(_threshold, robot, self.d_safe))  # [S] d_safe + r
        self._interp: dict[int, ConstCache[torch.Tensor]] = {}  # per chunk length

    # ----------------------------------------------------------------- helpers
    def _check(self, q_traj: object, q_start: object | None) -> torch.Tensor:
        n_q = self.robot.n_q
        q = check_tensor(q_traj, "q_traj", last_dims=(None, n_q), finite=False, dtypes=FLOAT_DTYPES,
                         expected=f"[..., H, {n_q}] (joints {self.robot.joint_names})")
        if q_start is None:
            check_all_finite((q, "q_traj"))
            return q
        check_tensor(q_start, "q_start", last_dims=(n_q,), expected=f"[..., {n_q}]", finite=False)
        if q_start.device != q.device:  # before any value is read (that would fail across devices)
            raise ValueError(f"q_start is on device {q_start.device} but q_traj on {q.device}: "
                             f"both must be on one device")
        if q_start.dtype != q.dtype:
            raise ValueError(f"q_start dtype {q_start.dtype} must match q_traj ({q.dtype})")
        if q_start.shape[:-1] != q.shape[:-2]:
            raise ValueError(f"q_start must have shape {tuple(q.shape[:-2]) + (n_q,)} to match "
                             f"q_traj {tuple(q.shape)}, got {tuple(q_start.shape)}")
        check_all_finite((q, "q_traj"), (q_start, "q_start"))
        return q

    def _interp_matrix(self, n_in: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """``[n_dense, n_in]``: rows interpolate consecutive inputs with ``substeps`` in between."""
        cache = self._interp.get(n_in)
        if cache is None:
            n = self.substeps + 1
            W = torch.zeros((n_in - 1) * n + 1, n_in, dtype=torch.float64)
            for i in range(n_in - 1):
                for k in range(n):
                    s = k / n
                    W[i * n + k, i] = 1.0 - s
                    W[i * n + k, i + 1] += s
            W[-1, -1] = 1.0
            cache = self._interp[n_in] = ConstCache(functools.partial(_cast, W))
        return cache(dtype, device)

    def _dense(self, q: torch.Tensor, q_start: torch.Tensor | None):
        """Configurations checked: the chunk, plus sub-steps (and ``q_start``) when enabled."""
        if self.substeps == 0:
            return q, None, False
        with_start = q_start is not None
        q_in = torch.cat([q_start.unsqueeze(-2), q], dim=-2) if with_start else q
        W = self._interp_matrix(q_in.shape[-2], q.dtype, q.device)
        return W @ q_in, W, with_start

    # ----------------------------------------------------------------- API
    def __call__(self, q_traj: torch.Tensor, q_start: torch.Tensor | None = None):
        """``q_traj [..., H, n_q]`` -> ``(value [...], grad_q [..., H, n_q])``, analytic.

        Runs under ``torch.inference_mode()`` internally (no autograd bookkeeping on the
        hot path) and returns ordinary tensors.
        """
        q = self._check(q_traj, q_start)
        if is_compiling() or torch.is_inference_mode_enabled():
            return self.evaluate_unchecked(q, q_start)
        with torch.inference_mode():
            value, grad_q = self.evaluate_unchecked(q, q_start)
        return value.clone(), grad_q.clone()

    def evaluate_unchecked(self, q: torch.Tensor, q_start: torch.Tensor | None = None):
        """The kernel of :meth:`__call__`: same arguments and result, nothing checked.

        For callers whose ``q [..., H, n_q]`` (and ``q_start [..., n_q]``) are valid by
        construction (a decoder's output from checked actions). Runs in the caller's
        grad mode. No host synchronisation (unless the world's ``distance`` needs one).
        """
        if self.world.is_empty or self.robot.n_spheres == 0 or q.shape[:-1].numel() == 0:  # B = 0 or H = 0
            return q.new_zeros(q.shape[:-2]), torch.zeros_like(q)
        qd, W, with_start = self._dense(q, q_start)
        kin = self.robot.kinematics
        p, T = kin.sphere_centers_and_frames(qd)  # [..., Hd, S, 3]
        dist, grad = distance_kernel(self.world)(p)  # centres from trusted q: no re-check
        h = torch.relu(self._threshold(q.dtype, q.device) - dist)  # [..., Hd, S]
        value = (h * h).sum((-1, -2))
        # The pull-back is linear: scale by -2 on the small [..., Hd, n_q] result.
        grad_q = kin.pullback(T, p, h.unsqueeze(-1) * grad) * -2.0
        if W is not None:
            grad_q = W.transpose(0, 1) @ grad_q
            if with_start:
                grad_q = grad_q[..., 1:, :]
        return value, grad_q

    value_and_grad = __call__

    def value(self, q_traj: torch.Tensor, q_start: torch.Tensor | None = None) -> torch.Tensor:
        """Differentiable cost ``[...]``: autograd's backward is the analytic gradient.

        Use this when the cost is part of a larger autograd graph; inside
        ``torch.inference_mode()`` use :meth:`__call__`, which needs no autograd.
        """
        if torch.is_grad_enabled() and isinstance(q_traj, torch.Tensor) and q_traj.requires_grad:
            return _CostFunction.apply(q_traj, self, q_start)
        return self(q_traj, q_start)[0]

    def diagnostics(self, q_traj: torch.Tensor) -> CostDiagnostics:
        """Clearance of every sphere at every chunk step (no sub-steps)."""
        q = self._check(q_traj, None)
        p = self.robot.kinematics.sphere_centers_and_frames(q)[0]
        if self.world.is_empty:
            dist = torch.full(p.shape[:-1], float("inf"), dtype=q.dtype, device=q.device)
        else:
            dist = self.world.distance(p)[0]
        clearance = dist - self.robot.radii(q.dtype, q.device)
        if clearance.shape[-1] == 0:
            min_c = torch.full(clearance.shape[:-1], float("inf"), dtype=q.dtype, device=q.device)
        else:
            min_c = clearance.min(-1).values
        return CostDiagnostics(
            clearance=clearance,
            min_clearance=min_c,
            violating=clearance < self.d_safe,
            colliding=clearance < 0,
            sphere_links=tuple(self.robot.sphere_links),
        )

    def __repr__(self) -> str:
        return (f"CollisionCost(robot={self.robot.name!r}, spheres={self.robot.n_spheres}, "
                f"d_safe={self.d_safe}, substeps={self.substeps}, world={type(self.world).__name__})")


class _CostFunction(torch.autograd.Function):
    """Autograd wrapper around :meth:`CollisionCost.__call__` (first order)."""

    @staticmethod
    def forward(ctx, q_traj, cost: CollisionCost, q_start):  # type: ignore[override]
        value, grad_q = cost(q_traj.detach(), None if q_start is None else q_start.detach())
        ctx.save_for_backward(grad_q)
        return value

    @staticmethod
    def backward(ctx, grad_value):  # type: ignore[override]
        (grad_q,) = ctx.saved_tensors
        return grad_value[..., None, None] * grad_q, None, None


def _warn_if_band_too_narrow(robot: Robot, world: SDF, d_safe: float) -> None:
    """A truncated field (``world.band``, e.g. a :class:`~nudge.world.VoxelESDF`) reads
    ``band`` everywhere beyond it, outside its grid included: a sphere of radius ``r`` there
    has clearance ``band - r``. When that is below ``d_safe`` every such sphere gets a
    constant, spurious cost; say so once, at construction."""
    band = getattr(world, "band", None)
    if band is None or robot.n_spheres == 0:
        return
    r_max = max(float(s.radius) for s in robot.spheres)
    if d_safe + r_max > float(band):
        import warnings

        warnings.warn(f"d_safe ({d_safe:g} m) + the largest sphere radius ({r_max:g} m) exceeds the field's band "
                      f"({float(band):g} m): spheres beyond the band (or outside the grid) read clearance "
                      f"{float(band) - r_max:.3f} m < d_safe and are pushed for nothing; build the map with "
                      f"band >= {d_safe + r_max:.3f}", stacklevel=3)
