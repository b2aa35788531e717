"""Shared SDF cases for the world tests: every field the contract test must pass.

Each case builds an SDF and carries an independent float64 numpy inside-test (written
from the geometric definition, not from the SDF formulas) used to check the sign.
Primitives also carry a dense sampler of their exact surface (grid spacing ``STEP``)
for the brute-force distance check. Rotations come from scipy (``xyzw`` quaternions),
so the wxyz handling is checked too. Tests get all of this through the fixtures
(``case``, ``primitive_case``), never by importing this file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nudge.world import SDF, Box, Capsule, Cylinder, HalfSpace, Sphere, Transform, Union

ROT = Rotation.from_rotvec([0.4, -0.7, 0.3])
ROT2 = Rotation.from_rotvec([-1.1, 0.2, 0.5])


def wxyz(rot: Rotation) -> list[float]:
    x, y, z, w = rot.as_quat()
    return [w, x, y, z]


def T_of(rot: Rotation, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = t
    return T


def in_sphere(p, c, r):
    return np.linalg.norm(p - np.asarray(c), axis=-1) < r


def in_box(p, c, h, R=np.eye(3)):
    local = (p - np.asarray(c)) @ R  # rows: R^T (p - c)
    return np.all(np.abs(local) < np.asarray(h), axis=-1)


def in_capsule(p, a, b, r):
    # Brute force over 2001 segment samples (independent of the clamp formula).
    a, b = np.asarray(a), np.asarray(b)
    s = np.linspace(0.0, 1.0, 2001)
    seg = a + s[:, None] * (b - a)
    d = np.linalg.norm(p[:, None, :] - seg[None], axis=-1).min(axis=1)
    return d < r


def in_cylinder(p, c, r, hh, axis):
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    v = p - np.asarray(c)
    radial = np.linalg.norm(np.cross(v, u), axis=-1)
    return (radial < r) & (np.abs(v @ u) < hh)


STEP = 3e-3  # surface sampling resolution (m)


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (3 - math.sqrt(5)) * i
    rxy = np.sqrt(1 - z * z)
    return np.stack([rxy * np.cos(phi), rxy * np.sin(phi), z], axis=1)


def grid(lo: float, hi: float, step: float) -> np.ndarray:
    return np.linspace(lo, hi, max(2, int(math.ceil((hi - lo) / step)) + 1))


def box_surface(h, step):
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        u, v = np.meshgrid(grid(-h[i], h[i], step), grid(-h[j], h[j], step))
        for s in (-1, 1):
            f = np.zeros((u.size, 3))
            f[:, i], f[:, j], f[:, k] = u.ravel(), v.ravel(), s * h[k]
            faces.append(f)
    return np.concatenate(faces)


def ring_frame(axis):
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    return u, e1, np.cross(u, e1)


def cylinder_surface(c, r, hh, axis, step):
    u, e1, e2 = ring_frame(axis)
    th = np.linspace(0, 2 * math.pi, int(2 * math.pi * r / step) + 1, endpoint=False)
    z = grid(-hh, hh, step)
    side = [(r * np.cos(t) * e1 + r * np.sin(t) * e2) + zz * u for t in th for zz in z]
    caps = []
    for rr in grid(0, r, step):
        for t in np.linspace(0, 2 * math.pi, max(1, int(2 * math.pi * rr / step) + 1), False):
            caps += [rr * (np.cos(t) * e1 + np.sin(t) * e2) + s * hh * u for s in (-1, 1)]
    return np.asarray(c) + np.concatenate([np.array(side), np.array(caps)])


def capsule_surface(a, b, r, step):
    a, b = np.asarray(a), np.asarray(b)
    L = np.linalg.norm(b - a)
    u, e1, e2 = ring_frame(b - a)
    th = np.linspace(0, 2 * math.pi, int(2 * math.pi * r / step) + 1, endpoint=False)
    side = [a + r * (np.cos(t) * e1 + np.sin(t) * e2) + s * u for t in th for s in grid(0, L, step)]
    sph = r * fibonacci_sphere(int(4 * math.pi * r * r / step**2 * 1.3))
    caps = np.concatenate([a + sph[sph @ u <= 0], b + sph[sph @ u >= 0]])
    return np.concatenate([np.array(side), caps])



@dataclass(frozen=True)
class Case:
    name: str
    make: Callable[[], SDF]
    inside: Callable[[np.ndarray], np.ndarray]
    #: the foot point p - phi * grad lies on the surface inside too (False for unions
    #: of overlapping shapes, where min over children is not the union's exact SDF).
    exact_inside: bool = True
    #: dense samples of the exact surface (primitives only)
    surface: Optional[Callable[[], np.ndarray]] = None
    #: every surface point lies within this distance of a sample
    surface_tol: float = STEP


_CAP = ([-0.2, 0.1, -0.1], [0.3, -0.2, 0.25], 0.15)
_TF = T_of(ROT2, [0.1, -0.2, 0.15])
_TN = _TF @ T_of(ROT, [0.5, 0.0, 0.0])
_SPH = ([0.1, -0.2, 0.3], 0.35)
_BOX = ([0.2, 0.1, -0.1], [0.3, 0.15, 0.45])
_RBOX = ([0.1, 0.0, 0.05], [0.25, 0.4, 0.2])
_CYL = ([0.05, 0.1, -0.05], 0.3, 0.2, [0.3, -0.5, 0.8])
_CYLZ = ([0.0, 0.1, 0.0], 0.25, 0.3)
_HS = ([1.0, 2.0, -2.0], 0.1)
_U = dict(
    sph=([0.5, 0.5, 0.5], 0.3),
    box=([-0.4, 0.2, 0.0], [0.2, 0.3, 0.25]),
    cyl=([0.3, -0.5, -0.2], 0.2, 0.3, [1.0, 0.0, 0.0]),
)


def _union() -> SDF:
    return Union(
        [
            Sphere(*_U["sph"]),
            Box(*_U["box"], rotation=ROT.as_matrix()),
            Cylinder(*_U["cyl"][:3], axis=_U["cyl"][3]),
            HalfSpace([0.0, 0.0, 1.0], -0.8),
        ]
    )


def _in_union(p):
    return (
        in_sphere(p, *_U["sph"])
        | in_box(p, *_U["box"], ROT.as_matrix())
        | in_cylinder(p, *_U["cyl"])
        | (p[:, 2] < -0.8)
    )


def _nested() -> SDF:
    box = Union([Box([0.0, 0.0, 0.0], [0.2, 0.2, 0.2])])
    return Union([box, Transform(Cylinder([0.0, 0.0, 0.0], 0.15, 0.2), _TN)])


def _in_nested(p):
    return in_box(p, [0.0] * 3, [0.2] * 3) | in_cylinder(p, _TN[:3, 3], 0.15, 0.2, _TN[:3, 2])


def in_capsule_union(p, a, b, r):
    # A capsule as the union of a cylinder and two balls (independent of the clamp formula).
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, hh = (a + b) / 2, np.linalg.norm(b - a) / 2
    return in_cylinder(p, c, r, hh, b - a) | in_sphere(p, a, r) | in_sphere(p, b, r)


# Several children of every primitive class, interleaved, so Union's batched path (all
# boxes in one pass, ...) runs the whole contract; one Transform child stays unbatched.
_UB = [
    ("box", ([0.5, 0.4, -0.3], [0.2, 0.1, 0.15], ROT.as_matrix())),
    ("sph", ([-0.4, 0.5, -0.4], 0.2)),
    ("cap", ([-0.1, -0.6, -0.5], [0.2, -0.3, -0.6], 0.1)),
    ("hs", ([0.0, 0.0, 1.0], -0.85)),
    ("cyl", ([0.6, -0.5, -0.4], 0.12, 0.15, [0.3, 0.5, 0.8])),
    ("tf", ([0.1, 0.15, 0.05], T_of(ROT2, [0.0, 0.1, 0.0]))),
    ("box", ([-0.5, -0.5, 0.4], [0.15, 0.2, 0.1], np.eye(3))),
    ("cyl", ([-0.6, 0.0, 0.0], 0.1, 0.2, [0.0, 0.0, 1.0])),
    ("sph", ([0.45, -0.45, 0.45], 0.15)),
    ("cap", ([0.0, 0.6, 0.5], [0.0, 0.6, 0.2], 0.08)),
    ("sph", ([0.35, 0.45, -0.2], 0.25)),  # overlaps the first box
    ("hs", ([1.0, 0.2, 0.0], -0.9)),
]


def _union_batched() -> SDF:
    make = {
        "box": lambda c, h, R: Box(c, h, rotation=R),
        "sph": Sphere,
        "cap": Capsule,
        "hs": HalfSpace,
        "cyl": lambda c, r, hh, ax: Cylinder(c, r, hh, axis=ax),
        "tf": lambda h, T: Transform(Box([0.0, 0.0, 0.0], h), T),
    }
    return Union([make[kind](*args) for kind, args in _UB])


def _in_union_batched(p):
    test = {
        "box": in_box,
        "sph": in_sphere,
        "cap": in_capsule_union,
        "hs": lambda p, n, off: p @ (np.asarray(n) / np.linalg.norm(n)) < off,
        "cyl": in_cylinder,
        "tf": lambda p, h, T: in_box(p, T[:3, 3], h, T[:3, :3]),
    }
    inside = np.zeros(len(p), bool)
    for kind, args in _UB:
        inside |= test[kind](p, *args)
    return inside


_R = ROT.as_matrix()

CASES = [
    Case(
        "sphere",
        lambda: Sphere(*_SPH),
        lambda p: in_sphere(p, *_SPH),
        surface=lambda: np.array(_SPH[0]) + _SPH[1] * fibonacci_sphere(250_000),
    ),
    Case(
        "box",
        lambda: Box(*_BOX),
        lambda p: in_box(p, *_BOX),
        surface=lambda: np.array(_BOX[0]) + box_surface(_BOX[1], STEP),
    ),
    Case(
        "rotated_box",
        lambda: Box(*_RBOX, rotation=wxyz(ROT)),
        lambda p: in_box(p, *_RBOX, _R),
        surface=lambda: np.array(_RBOX[0]) + box_surface(_RBOX[1], STEP) @ _R.T,
    ),
    Case(
        "capsule",
        lambda: Capsule(*_CAP),
        lambda p: in_capsule(p, *_CAP),
        surface=lambda: capsule_surface(*_CAP, STEP),
    ),
    Case(
        "cylinder_z",
        lambda: Cylinder(*_CYLZ),
        lambda p: in_cylinder(p, *_CYLZ, [0, 0, 1]),
        surface=lambda: cylinder_surface(*_CYLZ, [0, 0, 1], STEP),
    ),
    Case(
        "cylinder",
        lambda: Cylinder(*_CYL[:3], axis=_CYL[3]),
        lambda p: in_cylinder(p, *_CYL),
        surface=lambda: cylinder_surface(*_CYL, STEP),
    ),
    Case(
        "halfspace",
        lambda: HalfSpace(*_HS),
        lambda p: p @ (np.array(_HS[0]) / 3.0) < _HS[1],
    ),
    Case(
        "transformed_capsule",
        lambda: Transform(Capsule(*_CAP), _TF),
        lambda p: in_capsule((p - _TF[:3, 3]) @ _TF[:3, :3], *_CAP),
    ),
    Case("union", _union, _in_union, exact_inside=False),
    Case("nested", _nested, _in_nested, exact_inside=False),
    Case("union_batched", _union_batched, _in_union_batched, exact_inside=False),
]
PRIMITIVES = [c for c in CASES if c.surface is not None]


@pytest.fixture(params=CASES, ids=[c.name for c in CASES])
def case(request) -> Case:
    """Every SDF the contract must hold for."""
    return request.param


@pytest.fixture(params=PRIMITIVES, ids=[c.name for c in PRIMITIVES])
def primitive_case(request) -> Case:
    """The primitives that carry a surface sampler."""
    return request.param


@pytest.fixture
def server():
    """A started ESDF server on loopback ports (the service tests, ``test_service_*.py``)."""
    from _service import GRID, LOOPBACK

    from nudge.world.service import EsdfServer

    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, **GRID).start()
    yield srv
    srv.stop()
