"""Test helpers: an exact ray caster of spheres and (axis-aligned) boxes producing depth
images, plus the scene and cameras the ESDF tests share. Its own tests check the depth
against the analytic SDF (every hit point lies on the surface)."""

from __future__ import annotations

import math

import numpy as np
import torch

from nudge.world import Box, Sphere, Union
from nudge.perception import DepthFrame, PinholeIntrinsics

# Scene: a thick table slab (top at z = 0) and three floating obstacles.
SPHERES = [((0.55, 0.15, 0.30), 0.08), ((0.35, -0.25, 0.20), 0.06)]
BOXES = [((0.50, -0.10, 0.35), (0.06, 0.05, 0.12)), ((0.5, 0.0, -0.25), (0.8, 0.8, 0.25))]


def scene_sdf() -> Union:
    return Union([Sphere(center=c, radius=r) for c, r in SPHERES]
                 + [Box(center=c, half_extents=h) for c, h in BOXES])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack((x, y, z), 1)
    T[:3, 3] = eye
    return T


def ray_cast(K: PinholeIntrinsics, T_world_camera: np.ndarray, spheres=SPHERES, boxes=BOXES) -> np.ndarray:
    """Exact depth image ``[H, W]`` (metres, z in the camera frame; 0 where no hit)."""
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d_cam = np.stack(((u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)), -1)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = d_cam @ R.T  # world directions, parameter t gives camera depth t directly (d_cam.z = 1)
    t_best = np.full(d.shape[:2], np.inf)
    for c, r in spheres:
        oc = o - np.asarray(c)
        a = (d * d).sum(-1)
        b = 2 * (d @ oc)
        cc = oc @ oc - r * r
        disc = b * b - 4 * a * cc
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        t = np.where((disc >= 0) & (t > 0), t, np.inf)
        t_best = np.minimum(t_best, t)
    for c, h in boxes:
        lo, hi = np.asarray(c) - h, np.asarray(c) + h
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / d, (hi - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), -1)
        tmax = np.nanmin(np.maximum(t1, t2), -1)
        t = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
        t_best = np.minimum(t_best, t)
    return np.where(np.isfinite(t_best), t_best, 0.0)


INTR = PinholeIntrinsics(fx=320.0, fy=320.0, cx=159.5, cy=119.5, width=320, height=240)
EYES = [(1.5, 0.0, 0.8), (-0.4, 0.1, 0.9), (0.5, 1.2, 0.7), (0.5, -1.3, 0.6), (0.45, 0.0, 1.6),
        (1.3, 1.0, 0.25), (-0.3, -0.9, 0.3)]
TARGET = (0.5, 0.0, 0.2)


def frames(eyes=EYES, K=INTR, stamp=0.0) -> list[DepthFrame]:
    out = []
    for i, eye in enumerate(eyes):
        T = look_at(eye, TARGET)
        out.append(DepthFrame(torch.from_numpy(ray_cast(K, T)).float(), K, torch.from_numpy(T),
                              stamp=stamp, camera_id=f"cam{i}"))
    return out


def test_ray_cast_hits_lie_on_the_surface():
    T = look_at(EYES[0], TARGET)
    z = ray_cast(INTR, T)
    v, u = np.nonzero(z > 0)
    assert len(v) > 0.5 * z.size
    p_cam = np.stack(((u - INTR.cx) / INTR.fx * z[v, u], (v - INTR.cy) / INTR.fy * z[v, u], z[v, u]), -1)
    p = p_cam @ T[:3, :3].T + T[:3, 3]
    dist, _ = scene_sdf().distance(torch.from_numpy(p))
    assert float(dist.abs().max()) < 1e-9


def test_look_at_is_a_rotation_looking_at_the_target():
    T = look_at((1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    assert math.isclose(np.linalg.det(T[:3, :3]), 1.0)
    assert np.allclose(T[:3, 2], -np.array([1.0, 2.0, 3.0]) / math.sqrt(14))
