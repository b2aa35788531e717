"""Analytic SDFs: the shared SDF contract (every case in conftest.CASES), each primitive
against a brute-force surface sampling, and the SPEC section 9 faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from nudge.world import SDF, Box, Capsule, Cylinder, HalfSpace, Sphere, Transform, Union

F64 = torch.float64
ROT = Rotation.from_rotvec([0.4, -0.7, 0.3])
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def query(sdf, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d, g = sdf.distance(torch.as_tensor(p, dtype=F64))
    return d.numpy(), g.numpy()


def random_points(n: int, seed: int, half: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-half, half, size=(n, 3))


# --------------------------------------------------------------------------- contract


def test_is_sdf(case):
    sdf = case.make()
    assert isinstance(sdf, SDF)
    assert sdf.is_empty is False


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("lead", [(), (7,), (2, 5, 4)], ids=["0d", "N", "BHS"])
def test_shapes_and_dtypes(case, dtype, lead):
    sdf = case.make()
    p = torch.as_tensor(random_points(int(np.prod(lead, dtype=int)), 0), dtype=dtype)
    p = p.reshape(*lead, 3)
    d, g = sdf.distance(p)
    assert d.shape == lead and g.shape == (*lead, 3)
    assert d.dtype == dtype and g.dtype == dtype and d.device == p.device
    d_flat, g_flat = sdf.distance(p.reshape(-1, 3))  # batching does not change values
    torch.testing.assert_close(d.reshape(-1), d_flat)
    torch.testing.assert_close(g.reshape(-1, 3), g_flat)


def test_empty_batch(case):
    d, g = case.make().distance(torch.zeros(0, 3))
    assert d.shape == (0,) and g.shape == (0, 3)


def test_inference_mode_and_noncontiguous(case):
    sdf = case.make()
    p = torch.as_tensor(random_points(300, 1), dtype=F64)
    d, g = sdf.distance(p)
    with torch.inference_mode():
        d_i, g_i = sdf.distance(p)
    torch.testing.assert_close(d_i, d, rtol=0, atol=0)
    torch.testing.assert_close(g_i, g, rtol=0, atol=0)
    p_strided = torch.cat([p, p], dim=-1)[:, 1:4]  # non-contiguous view
    d_s, _ = sdf.distance(p_strided)
    torch.testing.assert_close(d_s, sdf.distance(p_strided.contiguous())[0])


def test_gradient_matches_finite_differences(case):
    """float64 central differences, h = 1e-6, at random points; points whose analytic
    gradient jumps within the stencil (a medial set or tie is that close) are skipped."""
    sdf, h = case.make(), 1e-6
    p = random_points(600, 2)
    offsets = np.concatenate([np.eye(3), -np.eye(3)]) * h
    d_pm, g_pm = query(sdf, p[None] + offsets[:, None])  # [6, N], [6, N, 3]
    _, g = query(sdf, p)
    fd = (d_pm[:3] - d_pm[3:]).T / (2 * h)
    smooth = np.abs(g_pm - g[None]).max(axis=(0, 2)) < 1e-4
    assert smooth.mean() > 0.9, f"only {smooth.mean():.2%} of points away from kinks"
    err = np.abs(g - fd)[smooth].max()
    assert err < 1e-5, f"max |grad - finite difference| = {err:.2e}"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradient_unit_norm(case, dtype):
    p = torch.as_tensor(random_points(2000, 3, half=1.5), dtype=dtype)
    _, g = case.make().distance(p)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.isfinite(g).all()
    assert (g.norm(dim=-1) - 1).abs().max() < tol


def test_sign_convention(case):
    p = random_points(3000, 4)
    d, _ = query(case.make(), p)
    inside = case.inside(p)
    clear = np.abs(d) > 1e-9
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(d[clear] < 0, inside[clear])


def test_foot_point_on_surface(case):
    """For an exact SDF, p - phi(p) grad(p) is the nearest surface point: phi there is 0."""
    sdf = case.make()
    p = random_points(2000, 5)
    d, g = query(sdf, p)
    keep = np.ones(len(p), bool) if case.exact_inside else d > 0
    foot = p[keep] - d[keep, None] * g[keep]
    assert np.abs(query(sdf, foot)[0]).max() < 1e-9


def test_float32_matches_float64(case):
    sdf = case.make()
    p = random_points(1000, 6)
    d64, g64 = query(sdf, p)
    d32, g32 = sdf.distance(torch.as_tensor(p, dtype=torch.float32))
    assert np.abs(d32.numpy() - d64).max() < 1e-5
    assert np.median(np.abs(g32.numpy() - g64).max(axis=1)) < 1e-5


def test_compile_matches_eager(case):
    """Graph capture without breaks (fullgraph) gives the eager numbers. The cheap
    aot_eager backend keeps the suite fast; inductor is covered by the benchmarks."""
    torch._dynamo.reset()
    sdf = case.make()
    p = torch.as_tensor(random_points(20, 7), dtype=torch.float32).reshape(4, 5, 3)
    d_c, g_c = torch.compile(sdf.distance, backend="aot_eager", fullgraph=True)(p)
    d, g = sdf.distance(p)
    torch.testing.assert_close(d_c, d)
    torch.testing.assert_close(g_c, g)


@pytest.mark.parametrize("made_in_inference", [False, True])
def test_composes_with_autograd(case, made_in_inference):
    """The fields are plain torch ops: autograd of dist reproduces the analytic grad, also
    for fields built (and first queried) under inference mode."""
    if made_in_inference:
        with torch.inference_mode():
            sdf = case.make()
            sdf.distance(torch.zeros(1, 3, dtype=F64))
    else:
        sdf = case.make()
    p = torch.as_tensor(random_points(200, 13), dtype=F64).requires_grad_(True)
    d, g = sdf.distance(p)
    (d_grad,) = torch.autograd.grad(d.sum(), p)
    torch.testing.assert_close(d_grad, g.detach(), rtol=0, atol=1e-12)


@needs_cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cuda_matches_cpu(case, dtype):
    sdf = case.make()
    p = torch.as_tensor(random_points(2000, 8), dtype=dtype)
    d, g = sdf.distance(p)
    d_c, g_c = sdf.distance(p.cuda())
    assert d_c.is_cuda and g_c.is_cuda and d_c.dtype == dtype
    torch.testing.assert_close(d_c.cpu(), d, rtol=1e-5, atol=1e-5)
    assert (g_c.cpu() - g).abs().max(dim=-1).values.median() < 1e-5


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_points_raise(case, bad):
    p = torch.zeros(4, 3)
    p[2, 1] = bad
    with pytest.raises(ValueError, match="points"):
        case.make().distance(p)


@pytest.mark.parametrize(
    "p",
    [torch.zeros(5, 2), torch.zeros(5, 4), torch.zeros(()), torch.zeros(5, 3, dtype=torch.int64),
     torch.zeros(5, 3, dtype=torch.float16), [[0.0, 0.0, 0.0]]],
    ids=["last2", "last4", "scalar", "int", "half", "list"],
)
def test_bad_points_raise(case, p):
    with pytest.raises(ValueError, match="points"):
        case.make().distance(p)


# ------------------------------------------------------------------ brute force


def test_against_surface_samples(primitive_case):
    """|phi| equals the distance to dense exact surface samples (exactly a lower bound,
    within the sampling resolution above), the sign matches an independent inside test,
    and the foot point p - phi * grad lies on the sampled surface."""
    sdf, S, inside = primitive_case.make(), primitive_case.surface(), primitive_case.inside
    tol = primitive_case.surface_tol
    tree = cKDTree(S)
    rng = np.random.default_rng(9)
    near = S[rng.integers(len(S), size=1500)] + rng.normal(scale=0.02, size=(1500, 3))
    p = np.concatenate([near, S.mean(0) + random_points(1500, 10, half=0.8)])
    d, g = query(sdf, p)
    kd = tree.query(p)[0]
    assert np.all(np.abs(d) <= kd + 1e-12)
    assert np.all(kd <= np.abs(d) + tol), f"max gap {np.max(kd - np.abs(d)):.2e}"
    clear = kd > 1e-6
    np.testing.assert_array_equal((d < 0)[clear], inside(p[clear]))
    assert tree.query(p - d[:, None] * g)[0].max() <= tol


def test_halfspace_closed_form():
    hs = HalfSpace([0.0, 3.0, 4.0], 0.1)  # normalised to (0, 0.6, 0.8)
    p = random_points(100, 11)
    d, g = query(hs, p)
    n = np.array([0.0, 0.6, 0.8])
    np.testing.assert_allclose(d, p @ n - 0.1, atol=1e-14)
    np.testing.assert_allclose(g, np.broadcast_to(n, p.shape), atol=1e-15)


def test_quaternion_and_matrix_rotation_agree():
    x, y, z, w = ROT.as_quat()
    p = torch.as_tensor(random_points(200, 12), dtype=F64)
    b_q = Box([0.1, 0.2, 0.3], [0.2, 0.3, 0.1], rotation=[2 * w, 2 * x, 2 * y, 2 * z])
    b_m = Box([0.1, 0.2, 0.3], [0.2, 0.3, 0.1], rotation=torch.as_tensor(ROT.as_matrix()))
    for a, b in zip(b_q.distance(p), b_m.distance(p)):
        torch.testing.assert_close(a, b)


# ------------------------------------------------------- SPEC 9: undefined gradients


def _at(sdf, pts, dtype=F64):
    return sdf.distance(torch.tensor(pts, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_documented_gradients_where_undefined(dtype):
    s3 = 1 / math.sqrt(3)
    cases = [  # (sdf, point, expected dist, expected grad)
        (Sphere([0.1, 0.2, 0.3], 0.5), [0.1, 0.2, 0.3], -0.5, [0, 0, 1]),
        (Box([0.0, 0.0, 0.0], [0.2, 0.2, 0.2]), [0, 0, 0], -0.2, [s3, s3, s3]),
        (Box([0.0, 0.0, 0.0], [0.2, 0.2, 0.2]), [-0.0, -0.0, -0.0], -0.2, [s3, s3, s3]),
        (Box([1.0, 2.0, 3.0], [0.3, 0.1, 0.2]), [1.0, 2.0, 3.0], -0.1, [0, 1, 0]),
        (Box([1.0, 2.0, 3.0], [0.3, 0.1, 0.2]), [1.0, 2.05, 3.0], -0.05, [0, 1, 0]),
        (Capsule([0, 0, 0], [0, 0, 1], 0.1), [0, 0, 0.5], -0.1, [1, 0, 0]),
        (Capsule([0, 0, 0], [0, 0, 1], 0.1), [0, 0, 1.0], -0.1, [1, 0, 0]),
        (Capsule([0, 0, 0], [0, 0, 0], 0.1), [0, 0, 0], -0.1, [0, 0, 1]),
        (Cylinder([0, 0, 0], 0.1, 0.5), [0, 0, 0], -0.1, [1, 0, 0]),
        (Cylinder([0, 0, 0], 0.5, 0.1), [0, 0, 0], -0.1, [0, 0, 1]),
        (Cylinder([0, 0, 0], 0.5, 0.1), [0, 0, -0.05], -0.05, [0, 0, -1]),
        (Cylinder([0, 0, 0], 0.1, 0.5), [0, 0, 0.7], 0.2, [0, 0, 1]),
        (Cylinder([0, 0, 0], 0.2, 0.2), [0, 0, 0], -0.2, [2**-0.5, 0, 2**-0.5]),
    ]
    for sdf, p, d_want, g_want in cases:
        d, g = _at(sdf, [p], dtype)
        assert torch.isfinite(g).all(), sdf
        torch.testing.assert_close(d, torch.tensor([d_want], dtype=dtype), msg=repr(sdf))
        torch.testing.assert_close(g, torch.tensor([g_want], dtype=dtype), msg=repr(sdf))


def test_capsule_and_cylinder_axis_fallback_is_perpendicular():
    # Dyadic numbers keep "on the segment" exact: u = (0.5, 0.5, 0), |u|^2 = 0.5.
    cap = Capsule([0.125, 0.25, 0.375], [0.625, 0.75, 0.375], 0.05)
    d, g = _at(cap, [[0.375, 0.5, 0.375], [0.125, 0.25, 0.375]])
    torch.testing.assert_close(g, torch.tensor([[0.0, 0, 1], [0, 0, 1]], dtype=F64))
    torch.testing.assert_close(d, torch.tensor([-0.05, -0.05], dtype=F64))
    # Tilted cylinder: the radial fallback is orthogonal to the axis whatever rounding
    # leaves of the local xy coordinates.
    u = torch.tensor([0.4, -0.3, 0.4], dtype=F64)
    cyl = Cylinder([0.1, 0.2, 0.3], 0.2, 0.5, axis=u)
    d, g = _at(cyl, [[0.1, 0.2, 0.3]])
    assert abs(float(g[0].norm()) - 1) < 1e-12 and abs(float(g[0] @ u)) < 1e-12
    torch.testing.assert_close(d, torch.tensor([-0.2], dtype=F64))


def test_surface_edges_corners_and_deep_penetration():
    box = Box([0.0, 0.0, 0.0], [5.0, 4.0, 3.0], rotation=ROT.as_matrix())
    R = torch.as_tensor(ROT.as_matrix())
    local = torch.tensor([[5.0, 0, 0], [5, 4, 0], [5, 4, 3], [-5, -4, 3], [4.9, 3.9, 2.9],
                          [0.01, 0.0, 0.0], [0, 0, 0]], dtype=F64)
    d, g = box.distance(local @ R.T)
    assert torch.isfinite(g).all() and ((g.norm(dim=-1) - 1).abs() < 1e-12).all()
    torch.testing.assert_close(d, torch.tensor([0, 0, 0, 0, -0.1, -3, -3], dtype=F64))
    big = Sphere([0, 0, 0], 100.0)
    d, g = _at(big, [[1e-3, 0, 0], [50.0, 50.0, 0.0]])
    torch.testing.assert_close(d, torch.tensor([-100 + 1e-3, 50 * 2**0.5 - 100], dtype=F64))
    assert torch.isfinite(g).all()


@pytest.mark.parametrize("delta", [1e-7, 1e-4, 1e-2, 0.3])
def test_just_outside_edges_and_corners(delta):
    """Closed forms near the non-smooth parts of the surface (rounded outside)."""
    c, h = np.array([0.1, -0.2, 0.3]), np.array([0.3, 0.2, 0.1])
    box = Box(c, h, rotation=ROT.as_matrix())
    R = ROT.as_matrix()
    corner = np.array([1.0, -1.0, 1.0]) / math.sqrt(3)
    edge = np.array([0.0, 3.0, 4.0]) / 5.0  # off the edge x-free, y = +h, z = +h
    local = np.stack([h * [1, -1, 1] + delta * corner, [0.05, h[1], h[2]] + delta * edge])
    d, g = query(box, c + local @ R.T)
    np.testing.assert_allclose(d, [delta, delta], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(g, np.stack([corner, edge]) @ R.T, atol=1e-9)
    cyl = Cylinder([0, 0, 0], 0.2, 0.4)
    rim = np.array([0.6, 0.0, 0.8])  # outward from the rim (rho = 0.2, z = 0.4)
    d, g = query(cyl, np.array([[0.2, 0, 0.4]]) + delta * rim)
    np.testing.assert_allclose(d, [delta], rtol=1e-9)
    np.testing.assert_allclose(g, [rim], atol=1e-9)


@pytest.mark.parametrize(
    "make",
    [
        lambda: Sphere([0, 0, 0], 0.0),
        lambda: Sphere([0, 0, 0], -1.0),
        lambda: Sphere([0, 0, float("nan")], 1.0),
        lambda: Sphere([0, 0], 1.0),
        lambda: Sphere([0, 0, 0], float("inf")),
        lambda: Box([0, 0, 0], [0.1, 0.0, 0.1]),
        lambda: Box([0, 0, 0], [0.1, 0.1]),
        lambda: Box([0, 0, 0], [0.1, 0.1, 0.1], rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
        lambda: Box([0, 0, 0], [0.1, 0.1, 0.1], rotation=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
        lambda: Box([0, 0, 0], [0.1, 0.1, 0.1], rotation=[0, 0, 0, 0]),
        lambda: Box([0, 0, 0], [0.1, 0.1, 0.1], rotation=[1, 0, 0]),
        lambda: Capsule([0, 0, 0], [0, 0, 1], 0.0),
        lambda: Capsule([0, 0, 0], [0, 0, float("inf")], 0.1),
        lambda: Cylinder([0, 0, 0], 0.1, 0.0),
        lambda: Cylinder([0, 0, 0], -0.1, 0.2),
        lambda: Cylinder([0, 0, 0], 0.1, 0.2, axis=[0, 0, 0]),
        lambda: HalfSpace([0, 0, 0], 0.0),
        lambda: HalfSpace([0, 0, 1], float("nan")),
        lambda: Sphere("abc", 1.0),
    ],
)
def test_bad_constructor_params_raise(make):
    with pytest.raises(ValueError):
        make()


def test_error_names_the_parameter():
    with pytest.raises(ValueError, match="radius"):
        Capsule([0, 0, 0], [1, 0, 0], -0.1)
    with pytest.raises(ValueError, match="half_extents"):
        Box([0, 0, 0], [0.1, float("nan"), 0.1])
    with pytest.raises(ValueError, match="rotation"):
        Box([0, 0, 0], [0.1, 0.1, 0.1], rotation=np.diag([1.0, 1.0, -1.0]))


def test_unit_quaternion_is_normalised():
    b = Box([0, 0, 0], [0.1, 0.2, 0.3], rotation=[3.0, 0.0, 0.0, 0.0])
    torch.testing.assert_close(b.rotation, torch.eye(3, dtype=F64))
    assert "Box(" in repr(b) and "Transform(" in repr(Transform(b, np.eye(4)))
    assert "Union(" in repr(Union([b]))


# ------------------------------------------------------------------ extreme input (issue 13)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("scale", [1e10, 1e20, 1e29])
def test_far_points_get_a_large_finite_distance_and_a_unit_gradient(case, dtype, scale):
    dirs = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [0.6, -0.8, 0], [-0.48, 0.6, 0.64]], dtype=dtype)
    sdf = case.make()
    dist, grad = sdf.distance(scale * dirs)
    assert torch.isfinite(dist).all() and torch.isfinite(grad).all()
    torch.testing.assert_close(grad.norm(dim=-1), torch.ones(len(dirs), dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("scale", [1e20, 1e29])
def test_far_points_are_far_from_every_bounded_primitive(dtype, scale):
    p = scale * torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0.48, 0.6, -0.64]], dtype=dtype)
    for sdf in (Sphere((0.1, 0, 0), 0.2), Box((0, 0.1, 0), (0.1, 0.2, 0.3), rotation=ROT.as_matrix()),
                Capsule((0, 0, 0), (0.1, 0.2, 0.3), 0.1), Cylinder((0, 0, 0.1), 0.1, 0.2, axis=(1.0, 1.0, 0.0))):
        dist, grad = sdf.distance(p)
        assert (dist > min(scale, 1e18) * 0.5).all(), sdf
        torch.testing.assert_close(grad.norm(dim=-1), torch.ones(3, dtype=dtype))


def test_far_box_alone_and_in_a_union_is_finite_in_float32():
    p = torch.tensor([[1e20, 0.0, 0.0]])
    box = Box((0, 0, 0), (0.1,) * 3)
    for sdf in (box, Union([box]), Union([box, Box((1, 0, 0), (0.1,) * 3)]), Union([box, Sphere((0, 0, 0), 0.1)])):
        dist, grad = sdf.distance(p)
        assert torch.isfinite(dist).all() and dist.item() > 1e17, sdf
        assert torch.equal(grad, torch.tensor([[1.0, 0.0, 0.0]])), sdf


def test_ordinary_points_are_unchanged_by_the_far_point_guard(case):
    p = torch.as_tensor(random_points(200, 3, half=2.0), dtype=torch.float32)
    sdf = case.make()
    d, g = sdf.distance(p)
    d2, g2 = sdf.distance(p.double())
    torch.testing.assert_close(d.double(), d2, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("make, match", [
    (lambda: Sphere((0, 0, 0), 1e39), "radius"),
    (lambda: Sphere((1e39, 0, 0), 0.1), "center"),
    (lambda: Box((1e39, 0, 0), (0.1,) * 3), "center"),
    (lambda: Box((0, 0, 0), (1e39, 0.1, 0.1)), "half_extents"),
    (lambda: Capsule((-1e38, 0, 0), (1e38, 0, 0), 0.1), "a"),
    (lambda: Cylinder((0, 0, 0), 0.1, 1e39), "half_height"),
    (lambda: HalfSpace((0, 0, 1), 1e39), "offset"),
    (lambda: HalfSpace((0, 0, 1), 1e20), "offset"),
    (lambda: Sphere((0, 0, 0), 1e20), "radius"),
    (lambda: Transform(Sphere((0, 0, 0), 0.1), [[1, 0, 0, 1e39], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     "T_world_local"),
], ids=["sphere-r", "sphere-c", "box-c", "box-h", "capsule-ab", "cyl-hh", "half-1e39", "half-1e20",
        "sphere-1e20", "transform"])
def test_parameters_that_overflow_float32_raise_at_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_points_too_large_for_the_arithmetic_raise(case):
    sdf = case.make()
    with pytest.raises(ValueError, match="points"):
        sdf.distance(torch.tensor([[3e38, 3e38, 0.0]]))
    with pytest.raises(ValueError, match="points"):
        sdf.distance(torch.tensor([[1e31, 0.0, 0.0]], dtype=F64))
