"""The signed-distance-field protocol every world model implements, and the empty world.

Convention (SPEC section 2): ``phi(p) > 0`` in free space, ``< 0`` inside an
obstacle, ``|phi|`` is the Euclidean distance to the nearest surface, and the
gradient points away from the nearest obstacle (unit length where phi is smooth).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

__all__ = ["SDF", "EmptyWorld", "distance_kernel", "map_status"]


@runtime_checkable
class SDF(Protocol):
    """A signed distance field queried in batches.

    ``distance(points)`` takes ``points [..., 3]`` (metres, world/base frame) and
    returns ``(dist [...], grad [..., 3])`` in the dtype and on the device of
    ``points``. ``is_empty`` is True when the field holds no obstacle at all (then
    ``dist`` is ``+inf`` and ``grad`` is zero everywhere), which lets guidance
    short-circuit to the identity. The returned tensors may be non-contiguous views
    (the voxel ESDF computes component-major and returns ``grad`` as a transposed
    view): use ``reshape``, not ``view``, on them.

    Optional: ``map_status() -> str``, for a world that can be without a map (the live
    service's ``LiveWorld``, an ``EmptyWorld`` with a reason): '' when its map may be
    used, else why not. A safety check refuses every chunk while it is non-empty; any SDF
    without it always has its map.
    """

    @property
    def is_empty(self) -> bool: ...

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


class EmptyWorld:
    """A world without obstacles (SDF protocol): ``dist = +inf`` and ``grad = 0``
    everywhere, ``is_empty`` True, so a guide returns the identity and reports
    "empty world".

    It is what the live ESDF service hands the policy when it has no usable map
    (nothing received yet, server down or stalled, clock skew, malformed data);
    ``reason`` says why ('' for a world that is simply empty).

    ``distance(points [..., 3]) -> (dist [...] = +inf, grad [..., 3] = 0)`` in the dtype
    and on the device of ``points`` (not validated: nothing is read from them).
    """

    __slots__ = ("reason",)

    def __init__(self, reason: str = "") -> None:
        self.reason = str(reason)

    @property
    def is_empty(self) -> bool:
        return True

    def map_status(self) -> str:
        """'' for a world that is simply empty; else why there is no map (``reason``): a
        safety check refuses every chunk on it (:func:`nudge.safety.map_status`)."""
        return self.reason

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dist = torch.full(points.shape[:-1], float("inf"), dtype=points.dtype, device=points.device)
        return dist, torch.zeros_like(points)

    distance_unchecked = distance

    def __repr__(self) -> str:
        return f"EmptyWorld({self.reason!r})"


def distance_kernel(world: SDF):
    """``world.distance_unchecked`` where the field has one, else its ``distance``."""
    return getattr(world, "distance_unchecked", None) or world.distance


def map_status(world) -> str:
    """Why ``world`` has no usable map now, or '' when it has one.

    The availability protocol: a world that can be without a map (a
    :class:`~nudge.world.service.LiveWorld`, an :class:`EmptyWorld` standing for "no map",
    and a ``Union`` or ``Transform`` holding one) has a method ``map_status() -> str``; any
    other SDF (primitives, a voxel ESDF loaded from a file) always has its map. A safety
    check refuses every chunk on a world without its map (:mod:`nudge.safety`).
    """
    status = getattr(world, "map_status", None)
    return str(status()) if callable(status) else ""
