"""Synthetic depth cameras: depth images of any SDF by sphere tracing, and a look-at pose.

Use them to drive the ESDF pipeline (``VoxelESDF.from_depth``, ``nudge serve-esdf``)
from a scene of analytic primitives before a real camera is connected, in examples and
in tests of your own setup. Conventions are those of :mod:`nudge.perception.depth`:
OpenCV camera (x right, y down, z forward), depth = camera z in metres, 0 = no return.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from nudge.perception.depth import PinholeIntrinsics, _check_T

__all__ = ["look_at", "render_depth"]


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> torch.Tensor:
    """``T_world_camera [4, 4]`` (float64) of an OpenCV camera at ``eye`` looking at ``target``.

    The image's x axis is horizontal (perpendicular to ``up``) and its y axis points
    down; if the view is parallel to ``up``, world y stands in for it.
    """
    eye_t, target_t = torch.as_tensor(eye, dtype=torch.float64), torch.as_tensor(target, dtype=torch.float64)
    z = target_t - eye_t
    if float(z.norm()) == 0.0:
        raise ValueError(f"eye and target must differ, both are {tuple(eye_t.tolist())}")
    z = z / z.norm()
    x = torch.linalg.cross(z, torch.as_tensor(up, dtype=torch.float64))
    if float(x.norm()) < 1e-6:
        x = torch.linalg.cross(z, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    x = x / x.norm()
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.stack((x, torch.linalg.cross(z, x), z), 1)
    T[:3, 3] = eye_t
    return T


def render_depth(sdf, intrinsics: PinholeIntrinsics, T_world_camera: torch.Tensor, *, max_depth: float = 10.0,
                 tol: float = 1e-6, max_steps: int = 256) -> torch.Tensor:
    """Depth image ``[H, W]`` (float32, metres; 0 where nothing is hit) of ``sdf``.

    Sphere tracing in float64: each pixel's ray advances by the field's distance until
    it is within ``tol`` of a surface (a hit, refined by one Newton step along the ray
    with the field's gradient, so the depth is exact to float32 rounding), passes ``max_depth`` or runs out of
    ``max_steps`` (no return -- the grazing rays at silhouettes, as on real sensors; rays
    skimming a large surface, like a floor seen at a shallow angle far away, may need more
    than the default 256 steps).
    ``sdf`` is anything with the SDF protocol whose ``dist`` never exceeds the true
    distance (every analytic primitive and ``Union``; a truncated ``VoxelESDF`` too).
    A camera inside an obstacle sees nothing (0).
    """
    K = intrinsics
    T = _check_T(T_world_camera)
    if not (max_depth > 0 and tol > 0 and max_steps >= 1):
        raise ValueError(f"need max_depth > 0, tol > 0, max_steps >= 1, got {max_depth}, {tol}, {max_steps}")
    v, u = torch.meshgrid(torch.arange(K.height, dtype=torch.float64), torch.arange(K.width, dtype=torch.float64),
                          indexing="ij")
    rays = torch.stack(((u - K.cx) / K.fx, (v - K.cy) / K.fy, torch.ones_like(u)), -1).reshape(-1, 3)
    length = rays.norm(dim=-1)  # ray length per unit of depth
    d = (rays / length[:, None]) @ T[:3, :3].T  # unit world directions
    o = T[:3, 3]
    t = torch.zeros(d.shape[0], dtype=torch.float64)
    depth = torch.zeros_like(t)
    active = torch.arange(d.shape[0])
    t_max = max_depth * length
    with torch.inference_mode():
        for _ in range(max_steps):
            if active.numel() == 0:
                break
            phi, grad = sdf.distance(o + t[active, None] * d[active])
            started = t[active] > 0  # a camera on or inside a surface sees nothing
            hit = started & (phi < tol)
            # One Newton step along the ray (d phi / d t = grad . d) lands on the surface.
            cos = -(grad[hit] * d[active[hit]]).sum(-1)
            t_hit = t[active[hit]] + torch.where(cos > 1e-3, phi[hit] / cos.clamp_min(1e-3), phi[hit])
            depth[active[hit]] = t_hit.clamp_min(0.0) / length[active[hit]]
            t[active] += phi.clamp_min(0.0)
            keep = ~hit & (started | (phi >= tol)) & (t[active] <= t_max[active])
            active = active[keep]
    return depth.reshape(K.height, K.width).to(torch.float32)
