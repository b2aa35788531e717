"""Drawable surfaces of world models: what a figure needs to show an obstacle.

Every analytic primitive describes its own surface with ``patches() -> list[Patch]``
(world frame, metres, float64), and the composites (``Union``, ``Transform``) combine
their children's, so :func:`nudge.viz.draw_world` draws any of them -- a new primitive
included -- without knowing its class. A :class:`Patch` is either flat polygons
(``kind = "faces"``, ``points [F, k, 3]``) or a parametric surface sampled on a grid
(``kind = "grid"``, ``points [U, V, 3]``, drawn as a mesh between neighbouring samples).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

__all__ = ["Patch", "box_faces", "patches_of", "segment_spheres", "sphere_grid"]

_F64 = torch.float64


class Patch(NamedTuple):
    """One drawable piece of a surface (module doc).

    Attributes:
        kind: ``"faces"`` (``points [F, k, 3]``: F flat polygons of k corners) or
            ``"grid"`` (``points [U, V, 3]``: a surface sampled on a U x V grid).
        points: float64, world frame (metres).
        opacity: multiplies the figure's alpha (e.g. 0.5 for overlapping pieces).
    """

    kind: str
    points: torch.Tensor
    opacity: float = 1.0

    def moved(self, T_world_local: torch.Tensor) -> Patch:
        """The patch with its points mapped by a rigid ``T_world_local [4, 4]`` (float64)."""
        R, t = T_world_local[:3, :3], T_world_local[:3, 3]
        return self._replace(points=self.points @ R.T + t)


def sphere_grid(center: torch.Tensor, radius: float, n: int = 16) -> torch.Tensor:
    """Points ``[n // 2 + 1, n, 3]`` of the sphere ``|p - center| = radius``: ``n``
    longitudes (``0..2 pi``) by ``n // 2 + 1`` latitudes (``0..pi``, pole to pole)."""
    u = torch.linspace(0.0, 2 * math.pi, n, dtype=_F64)
    v = torch.linspace(0.0, math.pi, n // 2 + 1, dtype=_F64)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    unit = torch.stack((torch.cos(uu) * torch.sin(vv), torch.sin(uu) * torch.sin(vv), torch.cos(vv)), -1)
    return center.to(_F64) + radius * unit


def box_faces(center: torch.Tensor, half_extents: torch.Tensor, R_world_box: torch.Tensor) -> torch.Tensor:
    """The 6 faces ``[6, 4, 3]`` (corners in order around each face) of an oriented box."""
    signs = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=_F64)
    corners = (signs * half_extents) @ R_world_box.T + center
    faces = torch.tensor([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]])
    return corners[faces]


def segment_spheres(a: torch.Tensor, b: torch.Tensor, radius: float, count: int = 8, n: int = 12) -> list[Patch]:
    """A round body along the segment ``a -> b`` (capsule, cylinder) drawn as ``count``
    overlapping spheres of ``radius`` (half opacity each)."""
    return [Patch("grid", sphere_grid(a + s * (b - a), radius, n), 0.5)
            for s in torch.linspace(0.0, 1.0, count, dtype=_F64)]


def patches_of(sdf: object) -> list[Patch]:
    """``sdf.patches()``, or ValueError naming the class when it cannot describe its surface."""
    patches = getattr(sdf, "patches", None)
    if patches is None:
        raise ValueError(f"cannot draw {type(sdf).__name__}: it has no patches() method "
                         f"(analytic primitives, Union and Transform have one)")
    return list(patches())
