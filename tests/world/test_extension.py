"""A primitive defined outside the package: it batches in a Union by its own ``batchable``
flag and draws through its own ``patches()``, with no registry to edit; a subclass that
does not declare ``batchable`` is queried on its own. Also the empty world."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nudge.world import SDF, Box, EmptyWorld, ParamCache, Patch, Primitive, RigidPose, Sphere, Transform, Union
from nudge.world.batched import Batch, length
from nudge.world.surface import sphere_grid


class Ellipsoid(Primitive):
    """A user's primitive: the axis-aligned ellipsoid bound ``phi = (|D / a| - 1) min(a)``
    with ``D = p - c`` (a lower bound of the distance that is exact for a ball), written
    once for one shape or K stacked shapes."""

    batchable = True
    stack_rows = (False, False)

    def __init__(self, center, semi_axes) -> None:
        self.center = torch.as_tensor(center, dtype=torch.float64)
        self.semi_axes = torch.as_tensor(semi_axes, dtype=torch.float64)
        self.pose = RigidPose(torch.eye(3, dtype=torch.float64), self.center)
        inv = (1.0 / self.semi_axes).reshape(3, 1)
        self.params = ParamCache(inv, self.semi_axes.min().reshape(1, 1))

    @staticmethod
    def evaluate(P, pose, params):
        inv, amin = params.get(P.dtype, P.device)
        D = pose.to_local(P)
        S = D * inv
        n = length(S)
        G = S * inv
        return (n - 1) * amin, G / length(G)

    def patches(self) -> list[Patch]:
        grid = sphere_grid(torch.zeros(3, dtype=torch.float64), 1.0, 12)
        return [Patch("grid", grid * self.semi_axes + self.center)]


class RoundBox(Box):
    """A subclass that changes the math: it must not be batched with the Boxes."""

    def _query(self, P, rows):
        dist, grad = super()._query(P, rows)
        return dist - 0.01, grad


def _closed_form(p: np.ndarray, c, a) -> np.ndarray:
    s = (p - np.asarray(c)) / np.asarray(a)
    return (np.linalg.norm(s, axis=-1) - 1) * min(a)


def _points(n=400, seed=0) -> torch.Tensor:
    return torch.as_tensor(np.random.default_rng(seed).uniform(-1, 1, (n, 3)))


ELLIPSOIDS = [([0.3, 0.2, 0.1], [0.2, 0.1, 0.15]), ([-0.4, 0.1, 0.0], [0.1, 0.25, 0.1]),
              ([0.0, -0.5, 0.3], [0.15, 0.15, 0.3])]


def test_a_user_primitive_batches_in_a_union_without_a_registry():
    kids = [Ellipsoid(c, a) for c, a in ELLIPSOIDS]
    union = Union([kids[0], Sphere([0.6, 0.6, 0.6], 0.1), kids[1], kids[2]])
    batches = list({id(src): src for src, _, _ in union._entries if isinstance(src, Batch)}.values())
    assert len(batches) == 1 and batches[0].kind is Ellipsoid and batches[0].k == 3
    p = _points()
    d, g = union.distance(p)
    ref = np.min([_closed_form(p.numpy(), c, a) for c, a in ELLIPSOIDS]
                 + [np.linalg.norm(p.numpy() - 0.6, axis=-1) - 0.1], axis=0)
    np.testing.assert_allclose(d.numpy(), ref, rtol=0, atol=1e-12)
    for kid in kids:  # batched rows equal each child's own evaluation where it wins
        dk, gk = kid.distance(p)
        win = (dk == d)
        assert win.any()
        torch.testing.assert_close(g[win], gk[win], rtol=0, atol=1e-12)
    assert torch.allclose(g.norm(dim=-1), torch.ones(len(p), dtype=torch.float64))


def test_batchable_is_never_inherited():
    assert Box.batchable and Sphere.batchable and Ellipsoid.batchable
    assert not RoundBox.batchable and not Primitive.batchable
    union = Union([Box([0, 0, 0], [0.1] * 3), RoundBox([0.5, 0, 0], [0.1] * 3), Box([0, 0.5, 0], [0.1] * 3)])
    batched = list({id(src): src for src, _, _ in union._entries if isinstance(src, Batch)}.values())
    assert len(batched) == 1 and batched[0].kind is Box and batched[0].k == 2
    p = torch.tensor([[0.5, 0.0, 0.3]], dtype=torch.float64)  # above the round box: 0.2 - 0.01
    assert float(union.distance(p)[0]) == pytest.approx(0.19, abs=1e-12)


def test_a_user_primitive_draws_through_its_patches():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from nudge.viz import draw_world

    T = np.eye(4)
    T[:3, 3] = [1.0, 0.0, 0.0]
    world = Union([Ellipsoid(*ELLIPSOIDS[0]), Transform(Box([0, 0, 0], [0.1, 0.2, 0.3]), T)])
    patches = world.patches()
    assert [p.kind for p in patches] == ["grid", "faces"]
    corners = patches[1].points.reshape(-1, 3)
    assert torch.allclose(corners.amin(0), torch.tensor([0.9, -0.2, -0.3], dtype=torch.float64))
    assert torch.allclose(corners.amax(0), torch.tensor([1.1, 0.2, 0.3], dtype=torch.float64))
    # The ellipsoid's surface points are on its closed-form surface (phi = 0).
    pts = patches[0].points.reshape(-1, 3).numpy()
    np.testing.assert_allclose(_closed_form(pts, *ELLIPSOIDS[0]), 0.0, atol=1e-12)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    draw_world(ax, world)
    assert len(ax.collections) == 2 and any(isinstance(c, Poly3DCollection) for c in ax.collections)
    with pytest.raises(ValueError, match="EmptyWorld"):
        draw_world(ax, Union([EmptyWorld()]))
    plt.close(fig)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_empty_world(dtype):
    world = EmptyWorld("no map yet")
    assert isinstance(world, SDF) and world.is_empty and world.reason == "no map yet"
    p = _points().to(dtype).reshape(4, 100, 3)
    d, g = world.distance(p)
    assert d.shape == (4, 100) and g.shape == (4, 100, 3) and d.dtype == g.dtype == dtype
    assert torch.isposinf(d).all() and (g == 0).all()
    assert repr(world) == "EmptyWorld('no map yet')"
    assert Union([world]).is_empty and math.isinf(float(Union([world, world]).distance(p[0, :1])[0][0]))
