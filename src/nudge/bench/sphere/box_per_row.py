"""One obstacle per batch row: the sphere benchmark's episodes evaluated in one pass.

The sphere benchmark rolls out ``E`` episodes together, each with its own box; the
guide then sees chunks ``[E, H, n_q]`` whose sphere centres ``[E, H, S, 3]`` must each
be measured against *their own* episode's box. :class:`BoxPerRow` holds ``E``
axis-aligned boxes and answers ``distance(points [E, ..., 3])`` row by row in one
vectorised pass (the box math is :func:`nudge.world.batched.box_core`, shared with
:class:`~nudge.world.Box`). It is not a world model: its points must lead with the
episode dimension, which the SDF protocol (any ``[..., 3]``) does not ask, so it lives
with the benchmark, not in :mod:`nudge.world`."""

from __future__ import annotations

import torch

from nudge._checks import check_tensor
from nudge.world.batched import box_core

__all__ = ["BoxPerRow"]


class BoxPerRow:
    """``E`` axis-aligned boxes, box ``e`` seen only by points of batch row ``e``.

    Args:
        center: ``[E, 3]`` box centres (metres).
        half_extents: ``[E, 3]`` half side lengths, all > 0.

    ``distance(points [E, ..., 3]) -> (dist [E, ...], grad [E, ..., 3])``. On a symmetry
    plane of a box (``p_i = c_i``) the gradient's component ``i`` is 0 (``sign(0)``).
    """

    def __init__(self, center, half_extents) -> None:
        c = check_tensor(torch.as_tensor(center, dtype=torch.float64), "center", last_dims=(3,), min_ndim=2,
                         expected="[E, 3]")
        h = check_tensor(torch.as_tensor(half_extents, dtype=torch.float64), "half_extents", last_dims=(3,),
                         min_ndim=2, expected="[E, 3]")
        if c.ndim != 2 or h.shape != c.shape:
            raise ValueError(f"center and half_extents must both be [E, 3], got {tuple(c.shape)} and {tuple(h.shape)}")
        if not bool((h > 0).all()):
            raise ValueError("half_extents must all be > 0")
        self.center, self.half = c, h

    @property
    def is_empty(self) -> bool:
        return self.center.shape[0] == 0

    def __len__(self) -> int:
        return int(self.center.shape[0])

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        E = len(self)
        if points.ndim < 2 or points.shape[0] != E or points.shape[-1] != 3:
            raise ValueError(f"points must be [E={E}, ..., 3] (one row per box), got {tuple(points.shape)}")
        view = (E,) + (1,) * (points.ndim - 2) + (3,)
        rel = points - self.center.to(points).view(view)
        Q = rel.abs() - self.half.to(points).view(view)
        dist, g = box_core(Q.unsqueeze(-1))                  # [..., 1, 1], [..., 3, 1]
        return dist[..., 0, 0], g[..., 0] * torch.sign(rel)

    distance_unchecked = distance  # no value checks to skip
