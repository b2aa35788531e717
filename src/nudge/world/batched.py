"""Column-layout building blocks shared by the analytic SDFs, batched over K shapes.

Every primitive's math (see :mod:`nudge.world.primitives`) is written once, for
parameters that are either one shape's (``h [3, 1]``, results ``[1, N]`` / ``[3, N]``)
or ``K`` stacked shapes' (``h [K, 3, 1]``, results ``[K, 1, N]`` / ``[K, 3, N]``):
per-point vectors live along dim ``-2`` and every reduction is over ``-2`` with
``keepdim``, so one code path serves both and a single shape is the unstacked K = 1
case. :class:`Batch` stacks the parameters of several primitives of one type, so
``Union`` evaluates all its boxes (spheres, ...) with one pass of ~15 torch ops
instead of ~15 ops per box; :func:`select_min` then takes the per-point minimum
over the rows and the winning gradient.

A stacked shape gets the same numbers as on its own up to rounding: its parameters
are its own float64 masters, cast the same way, and the element-wise ops and the
reductions over dim ``-2`` are the same sequence per row, but the stacked ``addmm`` /
``bmm`` can round the last bit differently (BLAS picks kernels by matrix size).
"""

from __future__ import annotations

import functools
from typing import Iterable, Sequence

import torch

from nudge._checks import FAR
from nudge._consts import ConstCache

__all__ = ["ParamCache", "RigidPose", "Batch", "select_min", "columns_to_rows", "box_core"]

_F64 = torch.float64
# Per-dtype "zero" scale: squares stay normal numbers, and it vanishes next to any
# realistic coordinate.
_EPS = {torch.float32: 1e-18, torch.float64: 1e-150}
# Per-dtype clamp of the vectors whose length is taken: no point within it of a shape is
# changed (see nudge.world.primitives, "far points", and nudge._checks.FAR).
_BIG = FAR


class ParamCache(ConstCache[tuple[torch.Tensor, ...]]):
    """Float64 master copies of tensors plus their casts per ``(dtype, device)``.

    ``ParamCache(*tensors, eps_scaled=())`` takes float64 tensors (TypeError otherwise);
    those whose index is in ``eps_scaled`` are multiplied by the dtype's ``eps`` (1e-18
    in float32, 1e-150 in float64: a "zero" whose square is still a normal number).
    It is a :class:`~nudge._consts.ConstCache` of the casts: made outside inference mode
    (an SDF first queried inside ``torch.inference_mode()`` still composes with autograd
    later), CPU float32 and float64 filled eagerly, so compiled CPU code never takes the
    miss path; ``get(dtype, device)`` (a ``torch.device``) returns them. ``k`` is
    ``None`` for one shape's parameters, ``K`` for :meth:`stack`'s.
    """

    __slots__ = ("k", "_master", "_eps_scaled")

    def __init__(
        self, *tensors: torch.Tensor, eps_scaled: Sequence[int] = (), k: int | None = None
    ) -> None:
        if any(t.dtype != _F64 for t in tensors):
            raise TypeError("ParamCache masters must be float64 (no silent float32 rounding)")
        self.k = k
        self._master = tuple(t.contiguous() for t in tensors)
        self._eps_scaled = frozenset(eps_scaled)
        super().__init__(functools.partial(_cast, self._master, self._eps_scaled))

    get = ConstCache.__call__  # the casts for (dtype, device), one dict lookup

    @classmethod
    def stack(cls, caches: Sequence[ParamCache], rows: Sequence[bool]) -> ParamCache:
        """The ``K = len(caches)`` same-layout caches as one: master ``i`` is
        concatenated along dim 0 where ``rows[i]`` (``addmm`` operands: ``[m, 3]`` ->
        ``[K m, 3]``), else stacked on a new leading dim (``[3, 1]`` -> ``[K, 3, 1]``)."""
        masters = [
            torch.cat(ts) if r else torch.stack(ts)
            for ts, r in zip(zip(*(c._master for c in caches)), rows, strict=True)
        ]
        return cls(*masters, eps_scaled=caches[0]._eps_scaled, k=len(caches))


def _cast(
    master: tuple[torch.Tensor, ...], eps_scaled: frozenset[int], dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, ...]:
    """``ParamCache``'s casts: each master in ``dtype`` on ``device``, times ``eps`` if scaled."""
    return tuple(
        (t * _EPS[dtype] if i in eps_scaled else t).to(device, dtype, copy=True)
        for i, t in enumerate(master)
    )


def affine(c: torch.Tensor, M: torch.Tensor, P: torch.Tensor, k: int | None) -> torch.Tensor:
    """``M P + c`` for columns ``P [3, N]``, one ``addmm``: ``[m, N]`` for one shape
    (``M [m, 3]``), viewed as ``[K, m, N]`` for ``K`` stacked ones (``M [K m, 3]``)."""
    X = torch.addmm(c, M, P)
    return X if k is None else X.view(k, X.shape[0] // k, X.shape[1])


class RigidPose:
    """Pose ``T_world_local = (R, t)`` shared by Sphere, Box, Cylinder and ``Transform``.

    ``RigidPose(R [3, 3], t [3])``, both float64 (``R`` a rotation, ``R_world_local``;
    ``t`` the local origin in the world).

    Internally points travel as columns ``P [3, N]`` (the per-point math is then
    contiguous along ``N``: several times faster on CPU than ``[N, 3]`` rows) and
    gradients as ``G [3, N]``. ``to_local(P) = R^T (P - t) = R^T P + c``, ``c = -R^T t``,
    is one ``addmm`` (which also turns a transposed ``[N, 3]`` view into columns).
    Rigid motions preserve distance, ``phi_world(p) = phi_local(R^T (p - t))``, so by
    the chain rule ``grad_world = R grad_local`` (``to_world``; as ``[N, 3]`` rows
    ``G^T R^T`` when ``rows``). A :meth:`stack` of K poses maps to ``[K, 3, N]``
    (``to_world`` then takes ``[K, 3, N]`` columns and is one ``bmm``).
    """

    def __init__(self, R: torch.Tensor, t: torch.Tensor) -> None:
        self.rotated = not torch.equal(R, torch.eye(3, dtype=_F64))
        # "+ 0.0" maps -0.0 to +0.0: exact cancellations then give +0.0 coordinates, so
        # the documented sign(0) = + rule holds.
        c = (-(R.T @ t) + 0.0).reshape(3, 1)
        self._p = ParamCache(R.T, c, R)

    @classmethod
    def stack(cls, poses: Sequence[RigidPose]) -> RigidPose:
        pose = cls.__new__(cls)
        pose.rotated = any(p.rotated for p in poses)
        pose._p = ParamCache.stack([p._p for p in poses], rows=(True, True, False))
        return pose

    def to_local(self, P: torch.Tensor) -> torch.Tensor:
        RT, c, _ = self._p.get(P.dtype, P.device)
        return affine(c, RT, P, self._p.k)

    def to_world(self, G: torch.Tensor, rows: bool) -> torch.Tensor:
        RT, _, R = self._p.get(G.dtype, G.device)
        if rows:  # one pose only
            return torch.mm(G.T, RT)
        if not self.rotated:
            return G
        return torch.mm(R, G) if self._p.k is None else torch.bmm(R, G)


IDENTITY = RigidPose(torch.eye(3, dtype=_F64), torch.zeros(3, dtype=_F64))


def columns_to_rows(G: torch.Tensor) -> torch.Tensor:
    """``G [3, N]`` -> contiguous ``[N, 3]`` (an identity ``mm``: faster than a copy)."""
    return IDENTITY.to_world(G, rows=True)


def length(V: torch.Tensor) -> torch.Tensor:
    """Column norms ``[..., m, N] -> [..., 1, N]`` (``linalg.vector_norm`` is ~40x slower)."""
    return (V * V).sum(-2, keepdim=True).sqrt()


def indicator(compare, a: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
    """``compare(a, b)`` (``torch.gt``, ...) as 1.0 / 0.0 in ``a``'s dtype and shape, written
    straight into a float tensor: ~3x faster on CPU than a bool result (bool tensors are
    slow) and exact as a ``torch.lerp`` weight. Non-differentiable, like any comparison."""
    return compare(a, b, out=torch.empty_like(a))


def box_core(Q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Box SDF in slack coordinates ``Q = |p_local| - h`` (``[..., m, N]``, m = 2 or 3)
    -> ``(dist [..., 1, N], grad w.r.t. |p| [..., m, N])``.

    Outside (``max_i Q_i > eps``): ``dist = |max(Q, 0)|``, gradient w.r.t. ``|p|``
    ``max(Q, 0) / |max(Q, 0)|``, with ``max(Q, 0)`` clamped at ``1e18`` (float32; 1e150 in
    float64) so the squares of far points stay finite (the same op as the ``max``). Inside or on the surface: ``dist = max_i Q_i``, gradient
    ``e_k`` for ``k = argmax Q``; where several ``Q_i`` tie for the max, their normalised
    sum ``sum e_k / sqrt(#ties)`` (``Q_i >= max`` is the tie indicator). The branch is
    a ``lerp`` with a 0 / 1 weight (exact: ``lerp`` returns ``end`` at weight 1), which
    is ~2x faster on CPU than ``torch.where``.
    """
    qmax = Q.amax(-2, keepdim=True)
    out = indicator(torch.gt, qmax, _EPS[Q.dtype])
    V = torch.lerp(indicator(torch.ge, Q, qmax), Q.clamp(0, _BIG[Q.dtype]), out)  # clamp: far points
    nv = length(V)
    return torch.lerp(qmax, nv, out), V / nv


class Batch:
    """``K >= 2`` primitives of one class evaluated as one.

    The class provides ``evaluate(P, pose, params) -> (dist [..., 1, N], G [..., 3, N])``
    (``G`` in the frame of ``pose``), ``stack_rows`` (``ParamCache.stack``'s ``rows``) and
    each member its ``pose`` and ``params`` (the :class:`~nudge.world.Primitive` contract);
    :meth:`query` returns ``dist [K, 1, N]`` and world gradient columns ``G [K, 3, N]``,
    row ``i`` being ``members[i]``'s.
    """

    def __init__(self, members: Sequence[object]) -> None:
        self.kind = type(members[0])
        self.k = len(members)
        self.pose = RigidPose.stack([m.pose for m in members])  # type: ignore[attr-defined]
        caches = [m.params for m in members]  # type: ignore[attr-defined]
        self.params = ParamCache.stack(caches, self.kind.stack_rows)  # type: ignore[attr-defined]

    def query(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dist, G = self.kind.evaluate(P, self.pose, self.params)  # type: ignore[attr-defined]
        return dist, self.pose.to_world(G, False)


def select_min(
    rows: Iterable[tuple[torch.Tensor, torch.Tensor, bool]],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-point minimum over ``rows`` ``(dist [1, N], G [3, N], finite)`` -> the minimum
    and the gradient of the first row that attains it (a later row wins only where
    strictly closer; ``+inf`` never beats ``+inf``).

    A running ``minimum`` and per row a 0 / 1 ``lerp`` of the gradients (~7 us at
    N = 3050 in float32 on one CPU thread; ``torch.where`` ~12 us, ``torch.min(dim=0)``
    with indices plus a ``gather`` ~50 us for 5 rows, ``argmin`` over a leading dim
    ~350 us). ``lerp`` would spread a NaN / Inf from the losing side, so rows not
    flagged ``finite`` (fields other than the analytic primitives), and every row after
    one, use ``torch.where``.
    """
    it = iter(rows)
    dist, G, clean = next(it)
    for d, g, finite in it:
        clean = clean and finite
        if clean:
            G = torch.lerp(G, g, indicator(torch.lt, d, dist))
        else:
            G = torch.where(d < dist, g, G)
        dist = torch.minimum(d, dist)
    return dist, G
