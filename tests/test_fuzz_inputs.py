"""Seeded fuzzing of the public inputs: weights, costs, primitives, files.

Property for every input: it either raises ``ValueError`` whose message names the input,
or the result is finite (weights, costs and gradients, distances with unit gradients,
loaded spheres and kinematic trees). A few hundred inputs per category, each category
well under ten seconds.
"""

from __future__ import annotations

import math
import random
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import nudge
from nudge.decoders import JointDelta
from nudge.robot.description import parse_urdf
from nudge.robot.spheres import load_spheres
from nudge.world import Box, Capsule, Cylinder, HalfSpace, Sphere, Transform, Union
from tests.conftest import READY, seeded

F32_MAX = float(torch.finfo(torch.float32).max)
PANDA_URDF = Path(nudge.__file__).parent / "robot" / "assets" / "panda" / "panda.urdf"
SPECIAL = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e-45, 1e-300, 1e15, 1e16, 1e20, 1e38,
           3.4e38, 3.5e38, 1e39, 1e300, -1.0, -1e-9]


def _extreme(rng: random.Random) -> float:
    """A number from the special values, or a random sign times ``10^U(-45, 45)``."""
    if rng.random() < 0.4:
        return rng.choice(SPECIAL)
    return rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-45, 45)


def _ordinary(rng: random.Random, scale: float = 1.0) -> float:
    return rng.uniform(-scale, scale)


@pytest.fixture(scope="module")
def scene():
    robot = nudge.load_robot("panda")
    world = Union([Box((0.45, 0.0, 0.45), (0.06, 0.08, 0.06)), Sphere((0.3, 0.2, 0.6), 0.08)])
    g = seeded(0)
    q_t = torch.tensor(READY).expand(8, 7) + 0.3 * torch.randn(8, 7, generator=g)
    return robot, world, q_t


def _raises_naming(exc: ValueError, *names: str) -> bool:
    return any(n in str(exc) for n in names)


# ------------------------------------------------------------------ weights
def test_fuzz_weights(scene):
    robot, world, q_t = scene
    cost = nudge.CollisionCost(robot, world, d_safe=0.05)
    dec = JointDelta(robot)
    A = torch.zeros(8, 16, 7)
    rng = random.Random(1)
    stepped = 0
    for i in range(300):
        kind = rng.choice(["w", "w_list", "rho"])
        if kind == "w":
            kw = dict(w=_extreme(rng))
        elif kind == "w_list":
            kw = dict(w=[_extreme(rng) if rng.random() < 0.3 else abs(_ordinary(rng)) for _ in range(3)])
        else:
            rho = rng.choice([_extreme(rng), rng.random(), 1 - 10.0 ** -rng.uniform(1, 17)])
            kw = dict(rho=rho, kappa=_extreme(rng) if rng.random() < 0.7 else 10.0 ** rng.uniform(-3, 3))
        try:
            guide = nudge.Guide(cost, dec, **kw)
        except ValueError as exc:
            assert _raises_naming(exc, "w", "rho", "kappa"), (kw, exc)
            continue
        ws = guide.weights if isinstance(guide.weights, list) else [guide.weights]
        assert all(math.isfinite(w) and 0 <= w <= F32_MAX for w in ws), kw
        if max(ws) <= 1e6 and stepped < 40:  # a guided step on a float32 chunk near obstacles
            stepped += 1
            K = len(ws)
            out, info = guide(A, q_t, step=1, num_steps=K)
            assert torch.isfinite(out).all(), kw
    assert stepped >= 10


# ------------------------------------------------------------------ costs
def test_fuzz_costs(scene):
    robot, world, q_t = scene
    rng = random.Random(2)
    g = seeded(2)
    q = q_t[:, None, :] + 0.2 * torch.randn(8, 6, 7, generator=g)
    deep = Union([Sphere((0.0, 0.0, 0.5), 1e15), world])  # the robot deep inside a huge ball
    for i in range(200):
        d_safe = rng.choice([_extreme(rng), abs(_ordinary(rng, 0.2)), rng.choice([True, "0.02", None])])
        w = world if i % 2 else deep
        try:
            cost = nudge.CollisionCost(robot, w, d_safe=d_safe, substeps=rng.choice([0, 2]))
        except ValueError as exc:
            assert "d_safe" in str(exc), (d_safe, exc)
            continue
        dtype = rng.choice([torch.float32, torch.float64])
        value, grad = cost(q.to(dtype), q_t.to(dtype))
        assert torch.isfinite(value).all() and torch.isfinite(grad).all(), (d_safe, w)


# ------------------------------------------------------------------ primitives
def _vec(rng: random.Random, n: int, p_bad: float = 0.3) -> list[float]:
    return [_extreme(rng) if rng.random() < p_bad else _ordinary(rng) for _ in range(n)]


def _primitive(rng: random.Random):
    kind = rng.choice(["sphere", "box", "capsule", "cylinder", "halfspace", "transform"])
    if kind == "sphere":
        return Sphere(_vec(rng, 3), _extreme(rng) if rng.random() < 0.5 else rng.random())
    if kind == "box":
        return Box(_vec(rng, 3), [abs(v) for v in _vec(rng, 3)], rotation=_vec(rng, 4, 0.1))
    if kind == "capsule":
        a = _vec(rng, 3)
        b = a if rng.random() < 0.1 else [x + 10.0 ** -rng.uniform(0, 45) for x in a] if rng.random() < 0.2 \
            else _vec(rng, 3)
        return Capsule(a, b, abs(_extreme(rng)) if rng.random() < 0.3 else rng.random())
    if kind == "cylinder":
        return Cylinder(_vec(rng, 3), abs(_ordinary(rng)) + 1e-3, abs(_extreme(rng)), axis=_vec(rng, 3, 0.2))
    if kind == "halfspace":
        return HalfSpace(_vec(rng, 3, 0.2), _extreme(rng))
    T = np.eye(4)
    T[:3, 3] = _vec(rng, 3)
    return Transform(Sphere((0, 0, 0), 0.1), T)


PARAM_NAMES = ("center", "radius", "half_extents", "rotation", "a", "b", "half_height", "axis", "normal",
               "offset", "T_world_local")


def test_fuzz_primitives():
    rng = random.Random(3)
    built = []
    for i in range(400):
        try:
            sdf = _primitive(rng)
        except ValueError as exc:
            assert _raises_naming(exc, *PARAM_NAMES), exc
            continue
        built.append(sdf)
    assert len(built) >= 40
    g = seeded(3)
    dirs = torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1)
    scales = 10.0 ** torch.empty(64, 1, dtype=torch.float64).uniform_(-3, 30, generator=g)
    P = dirs * scales
    P[:4] = 0.0
    sets = [[s] for s in built] + [rng.sample(built, 5) for _ in range(30)]
    for members in sets:
        sdf = members[0] if len(members) == 1 else Union(members)
        for dtype in (torch.float32, torch.float64):
            dist, grad = sdf.distance(P.to(dtype))
            assert torch.isfinite(dist).all() and torch.isfinite(grad).all(), sdf
            n = grad.double().norm(dim=-1)
            assert ((n - 1).abs() < 1e-3).all(), (sdf, n.min(), n.max())


# ------------------------------------------------------------------ files
def _mutate_number(rng: random.Random) -> str:
    return rng.choice([".inf", "-.inf", ".nan", "1e39", "-1e39", "nan", "'x'", "[]", "1e15", "0.01", "-1"])


def test_fuzz_sphere_files(tmp_path):
    rng = random.Random(4)
    loaded = 0
    for i in range(200):
        path = tmp_path / f"s{i}.yml"
        mode = rng.choice(["number", "bytes", "layout"])
        if mode == "number":
            c = [rng.choice([_mutate_number(rng), "0.0"]) for _ in range(3)]
            text = f"collision_spheres:\n  panda_link1:\n    - center: [{', '.join(c)}]\n      radius: " \
                   f"{rng.choice([_mutate_number(rng), '0.05'])}\n"
            path.write_text(text)
        elif mode == "bytes":
            base = bytearray(b"collision_spheres:\n  panda_link1:\n    - center: [0, 0, 0]\n      radius: 0.05\n")
            for _ in range(rng.randint(1, 4)):
                base[rng.randrange(len(base))] = rng.randrange(256)
            path.write_bytes(bytes(base))
        else:
            path.write_text(rng.choice(["[1, 2]", "collision_spheres: 3", "collision_spheres:\n  l: 5\n",
                                        "collision_spheres:\n  l: [{center: 1, radius: 2}]\n", "", "~"]))
        try:
            spheres = load_spheres(path)
        except ValueError as exc:
            assert str(path) in str(exc), exc
            continue
        for s in spheres:
            assert all(math.isfinite(v) for v in s.center) and math.isfinite(s.radius) and s.radius > 0
        loaded += 1
    assert 10 <= loaded <= 190


def test_fuzz_urdf_numbers(tmp_path):
    rng = random.Random(5)
    text = PANDA_URDF.read_text()
    spots = [m for m in re.finditer(r'(xyz|rpy|lower|upper|velocity|effort)="([^"]*)"', text)]
    ref = parse_urdf(PANDA_URDF)
    loaded = 0
    for i in range(120):
        m = rng.choice(spots)
        vals = m.group(2).split()
        k = rng.randrange(len(vals))
        vals[k] = rng.choice(["nan", "inf", "-inf", "1e400", "x", "", "0.1", "1e-3"])
        mutated = text[: m.start(2)] + " ".join(v for v in vals if v) + text[m.end(2):]
        path = tmp_path / f"u{i}.urdf"
        path.write_text(mutated)
        try:
            tree = parse_urdf(path)
        except ValueError as exc:
            assert str(path) in str(exc) and m.group(1) in str(exc), exc
            continue
        for arr in (tree.T_parent_joint, tree.T_frame_link, tree.frame_axis):
            assert np.isfinite(arr).all()
        assert tree.n_q == ref.n_q
        loaded += 1
    assert 10 <= loaded <= 110
