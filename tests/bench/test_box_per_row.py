"""BoxPerRow: one axis-aligned box per batch row, against Box (closed form) and finite differences."""

import pytest
import torch

import nudge
from nudge.bench.sphere.box_per_row import BoxPerRow
from tests.conftest import central_fd


def _boxes(gen, E=4):
    c = torch.rand(E, 3, generator=gen, dtype=torch.float64) - 0.5
    h = 0.03 + 0.1 * torch.rand(E, 3, generator=gen, dtype=torch.float64)
    return c, h


def test_each_row_sees_only_its_own_box(gen):
    c, h = _boxes(gen)
    w = BoxPerRow(c, h)
    p = torch.rand(4, 6, 5, 3, generator=gen, dtype=torch.float64) - 0.5
    d, g = w.distance(p)
    assert d.shape == (4, 6, 5) and g.shape == (4, 6, 5, 3)
    for e in range(4):
        box = nudge.world.Box(center=c[e].tolist(), half_extents=h[e].tolist())
        d2, g2 = box.distance(p[e])
        torch.testing.assert_close(d[e], d2, atol=1e-12, rtol=0)
        torch.testing.assert_close(g[e], g2, atol=1e-12, rtol=0)


def test_gradient_matches_finite_differences(gen):
    c, h = _boxes(gen, 3)
    w = BoxPerRow(c, h)
    p = c[:, None] + 0.3 * (torch.rand(3, 8, 3, generator=gen, dtype=torch.float64) - 0.5)  # inside and outside
    _, g = w.distance(p)
    fd = central_fd(lambda x: w.distance(x)[0], p, eps=1e-7, batch_dims=2)
    torch.testing.assert_close(g, fd, atol=1e-6, rtol=0)


def test_float32_and_guidance_cost(gen):
    c, h = _boxes(gen, 2)
    w = BoxPerRow(c, h)
    d32, _ = w.distance(torch.zeros(2, 3, 3))
    assert d32.dtype == torch.float32
    robot = nudge.load_robot("panda")
    cost = nudge.CollisionCost(robot, BoxPerRow([[0.45, 0, 0.3], [5.0, 5.0, 5.0]], [[0.1] * 3] * 2))
    q = torch.tensor([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.78]).expand(2, 4, 7)
    value, _ = cost(q)
    assert value[0] > 0 and value[1] == 0  # row 1's box is far away


@pytest.mark.parametrize("center,half,match", [
    ([0, 0, 0], [[0.1] * 3], r"\[E, 3\]"),
    ([[0, 0, 0]], [[0.1, 0.1]], r"\[E, 3\]"),
    ([[0, 0, 0]], [[0.1, 0.0, 0.1]], "> 0"),
    ([[0, 0, float("nan")]], [[0.1] * 3], "NaN|finite"),
])
def test_bad_boxes_raise(center, half, match):
    with pytest.raises(ValueError, match=match):
        BoxPerRow(center, half)


def test_points_must_have_one_row_per_box():
    w = BoxPerRow([[0, 0, 0]] * 2, [[0.1] * 3] * 2)
    with pytest.raises(ValueError, match="one row per box"):
        w.distance(torch.zeros(3, 5, 3))
