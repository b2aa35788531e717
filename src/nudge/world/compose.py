"""Composite SDFs: the union of several fields and a rigid transform of any field.

Same conventions as :mod:`nudge.world.primitives`: ``points [..., 3]`` in the world
frame -> ``(dist [...], grad [..., 3])`` in the points' dtype and device, positive in
free space, gradient pointing away from the nearest obstacle.
"""

from __future__ import annotations

from typing import Iterable, Iterator, NamedTuple

import torch

from nudge.world.base import SDF, map_status
from nudge.world.batched import Batch, RigidPose, columns_to_rows, select_min
from nudge.world.primitives import (
    AnalyticSDF,
    Primitive,
    check_rotation,
    param_f64,
    query_columns,
)
from nudge.world.surface import Patch, patches_of

__all__ = ["Union", "Transform"]


def _batchable(sdf: object) -> bool:
    """A primitive whose own class declares ``batchable = True`` (``Primitive`` doc)."""
    return isinstance(sdf, Primitive) and type(sdf).batchable


def _check_sdf(sdf: object, name: str) -> SDF:
    if not isinstance(sdf, SDF):
        raise ValueError(
            f"{name} must implement the SDF protocol (distance(points), is_empty), "
            f"got {type(sdf).__name__}"
        )
    return sdf


def _flatten(sdfs: tuple[SDF, ...]) -> Iterator[SDF]:
    for s in sdfs:
        if type(s) is Union:
            yield from _flatten(s.sdfs)
        else:
            yield s


class _Plan(NamedTuple):
    """What one query evaluates: ``single`` (the only live child) or the ``sources``
    (Batches and unbatched children) and the live children as ``rows``
    ``(source index, row in it, gradient surely finite)`` in ``sdfs`` order."""

    single: object
    sources: tuple[object, ...]
    rows: tuple[tuple[int, int, bool], ...]


class Union(AnalyticSDF):
    """Union of obstacles: ``phi(p) = min_i phi_i(p)``, ``grad = grad_{argmin}(p)``.

    The minimum of exact SDFs is exact outside every obstacle and a lower bound on the
    penetration depth inside overlapping obstacles (it is the depth of the most
    penetrated child), which is what the collision cost needs. The gradient is that of
    the active child (the min is differentiable wherever the argmin is unique). Ties
    (equidistant children) take the first child in ``sdfs`` order.

    Children whose ``is_empty`` is True are skipped at query time (checked on every
    call, so a live map that becomes non-empty is picked up). ``Union([])`` or a union
    of empty fields is empty: ``dist = +inf``, ``grad = 0``, ``is_empty`` True.

    Speed: nested ``Union`` children are inlined (same min, same first-child order),
    and the children of one batchable primitive class (``Sphere``, ``Box``, ..., any
    class whose body says ``batchable = True``, see :class:`~nudge.world.Primitive`;
    not subclasses that do not, not ``Transform``-wrapped ones) are evaluated together,
    one K-stacked pass of the class's own code (``batched.Batch``): a union of several
    boxes costs about one box.
    Their rows then enter the min in ``sdfs`` order, so ties still go to the first
    child in the user's order. A batched child's distance can differ from its own
    ``distance()`` in the last bit (the stacked matrix product may round differently),
    so only children equidistant to within rounding can pick otherwise than a
    child-by-child evaluation; exact ties always take the first child.
    """

    def __init__(self, sdfs: Iterable[SDF]) -> None:
        if isinstance(sdfs, (str, bytes)) or not isinstance(sdfs, Iterable):
            raise ValueError(f"sdfs must be an iterable of SDFs, got {type(sdfs).__name__}")
        self.sdfs: tuple[SDF, ...] = tuple(
            _check_sdf(s, f"sdfs[{i}]") for i, s in enumerate(sdfs)
        )
        flat = tuple(_flatten(self.sdfs))
        members: dict[type, list[SDF]] = {}
        for s in flat:
            if _batchable(s):
                members.setdefault(type(s), []).append(s)
        batches = {kind: Batch(ms) for kind, ms in members.items() if len(ms) > 1}
        # Per flattened child: (source, row in it, may be empty: anything but a primitive).
        self._entries: list[tuple[object, int, bool]] = []
        used = dict.fromkeys(batches, 0)
        for s in flat:
            batch = batches.get(type(s))
            if batch is None:
                self._entries.append((s, 0, not _batchable(s)))
            else:
                self._entries.append((batch, used[type(s)], False))
                used[type(s)] += 1
        self._dynamic = tuple(s for s, _, dynamic in self._entries if dynamic)
        self._plan = self._make_plan((True,) * len(self._dynamic))

    def _make_plan(self, live: tuple[bool, ...]) -> _Plan | None:
        flags = iter(live)
        kept = [(src, row) for src, row, dynamic in self._entries if not dynamic or next(flags)]
        if not kept:
            return None
        if len(kept) == 1:
            return _Plan(kept[0][0], (), ())
        sources = tuple(dict.fromkeys(src for src, _ in kept))
        rows = tuple(
            (sources.index(src), row, isinstance(src, Batch) or _batchable(src))
            for src, row in kept
        )
        return _Plan(None, sources, rows)

    @property
    def is_empty(self) -> bool:
        return all(s.is_empty for s in self.sdfs)

    def map_status(self) -> str:
        """Why a child has no usable map now ('' when every child has its map): a live map
        inside a union (beside a known table, say) still makes a safety check fail closed
        when it is gone (:func:`nudge.safety.map_status`)."""
        return "; ".join(status for status in (map_status(s) for s in self.sdfs) if status)

    def _query(self, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
        plan = self._plan
        if self._dynamic:
            live = tuple(not s.is_empty for s in self._dynamic)
            if not all(live):
                plan = self._make_plan(live)
        if plan is None:
            N = P.shape[1]
            dist = torch.full((N,), float("inf"), dtype=P.dtype, device=P.device)
            shape = (N, 3) if rows else (3, N)
            return dist, torch.zeros(shape, dtype=P.dtype, device=P.device)
        if plan.single is not None:
            return query_columns(plan.single, P, rows)
        out = [_query_source(src, P) for src in plan.sources]
        dist, G = select_min((*out[i][k], finite) for i, k, finite in plan.rows)
        return dist, columns_to_rows(G) if rows else G

    def patches(self) -> list[Patch]:
        """The children's surfaces (``nudge.world.surface``); ValueError if one has none."""
        return [patch for s in self.sdfs for patch in patches_of(s)]

    def __repr__(self) -> str:
        return f"Union([{', '.join(repr(s) for s in self.sdfs)}])"


def _query_source(src: object, P: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per child of ``src`` (a Batch's K, else 1): ``(dist [1, N], G [3, N])``."""
    if isinstance(src, Batch):
        dist, G = src.query(P)
        return list(zip(dist.unbind(0), G.unbind(0)))  # one op for K views
    dist, G = query_columns(src, P, False)
    return [(dist.reshape(1, -1), G)]


class Transform(AnalyticSDF):
    """Any SDF moved rigidly: ``phi_world(p) = phi_local(T_world_local^-1 p)``.

    ``T_world_local [4, 4]`` must be rigid: rotation block orthonormal with det +1
    (tolerance 1e-6), last row ``0 0 0 1``, finite. Rigid motions preserve distances,
    so the field stays exact; with ``p_local = R^T (p - t)`` the chain rule gives
    ``grad_world = R grad_local`` (shared with the posed primitives via ``RigidPose``).
    Undefined gradients follow the wrapped field's rules, rotated by ``R``.
    """

    def __init__(self, sdf: SDF, T_world_local: object) -> None:
        self.sdf = _check_sdf(sdf, "sdf")
        T = param_f64(T_world_local, "T_world_local", (4, 4))
        last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
        if float((T[3] - last).abs().max()) > 1e-9:
            raise ValueError(f"T_world_local last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        check_rotation(T[:3, :3].contiguous(), "T_world_local rotation block")
        self.T_world_local = T
        self._pose = RigidPose(T[:3, :3].contiguous(), T[:3, 3].contiguous())

    @property
    def is_empty(self) -> bool:
        return self.sdf.is_empty

    def map_status(self) -> str:
        """The wrapped field's map status (:func:`nudge.safety.map_status`)."""
        return map_status(self.sdf)

    def _query(self, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
        dist, G_local = query_columns(self.sdf, self._pose.to_local(P), False)
        return dist, self._pose.to_world(G_local, rows)

    def patches(self) -> list[Patch]:
        """The wrapped field's surface moved by ``T_world_local``."""
        return [patch.moved(self.T_world_local) for patch in patches_of(self.sdf)]

    def __repr__(self) -> str:
        return f"Transform({self.sdf!r}, T_world_local={self.T_world_local.tolist()})"
