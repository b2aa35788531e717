"""VoxelESDF: agreement with the analytic SDF of a ray-cast scene, the query's gradient,
the SDF-protocol contract (CollisionCost / Guide take it unchanged), construction
errors, out-of-bounds policy, save/load."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_voxel_raycast import BOXES, SPHERES, frames, scene_sdf

import nudge
from nudge.world import Box, VoxelESDF
from nudge.world.voxel import grid_shape

ORIGIN, EXTENT, VS, BAND = (-0.2, -0.6, -0.1), (1.4, 1.2, 0.8), 0.02, 0.10


@pytest.fixture(scope="module")
def views():
    return frames()


@pytest.fixture(scope="module", params=["edt", "splat"])
def esdf(request, views):
    return VoxelESDF.from_depth(views, ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND, method=request.param)


def test_in_band_voxels_agree_with_the_analytic_sdf(esdf):
    X = esdf.centers().reshape(-1, 3)
    phi = esdf.values.reshape(-1).double()
    true = scene_sdf().distance(X)[0]
    band = true.abs() < BAND - VS  # in-band by the ground truth, one voxel of slack for the band edge
    assert int(band.sum()) > 20000
    err = (phi - true)[band].abs()
    assert float((err < VS).double().mean()) >= 0.998
    inside = band & (true < -VS)
    assert float((phi[inside] < 0).double().mean()) > 0.99  # signed: negative inside obstacles
    far = true > BAND + 2 * VS
    assert bool((phi[far] > BAND - 1e-6).all())  # beyond the band: the band value


def _away_from_medial_axes(sdf, P, g, step=0.04, max_deg=10.0):
    ok = torch.ones(P.shape[0], dtype=torch.bool)
    for d in torch.eye(3, dtype=P.dtype):
        for s in (-1.0, 1.0):
            ok &= (sdf.distance(P + s * step * d)[1] * g).sum(-1) > math.cos(math.radians(max_deg))
    return ok


def test_gradients_within_15_degrees_away_from_medial_axes(esdf):
    g = torch.Generator().manual_seed(0)
    lo = torch.tensor(ORIGIN, dtype=torch.float64) + BAND
    P = torch.rand(100000, 3, generator=g, dtype=torch.float64) * (torch.tensor(EXTENT) - 2 * BAND) + lo
    sdf = scene_sdf()
    true, gt = sdf.distance(P)
    sel = (true.abs() < BAND - 2 * VS) & (true.abs() > VS)
    sel &= _away_from_medial_axes(sdf, P, gt)
    P, gt = P[sel], gt[sel]
    assert P.shape[0] > 5000
    _, grad = esdf.distance(P)
    cos = (grad * gt).sum(-1) / grad.norm(dim=-1).clamp_min(1e-12)
    assert float((cos > math.cos(math.radians(15))).double().mean()) >= 0.995


def test_gradient_is_the_derivative_of_the_interpolant():
    g = torch.Generator().manual_seed(1)
    vals = torch.rand(6, 5, 7, generator=g, dtype=torch.float64) * 0.1 - 0.05
    e = VoxelESDF(vals, (0.1, -0.2, 0.3), 0.05, band=0.1)
    P = torch.rand(200, 3, generator=g, dtype=torch.float64) * torch.tensor([0.2, 0.15, 0.25]) + torch.tensor(
        [0.13, -0.17, 0.33])
    d, grad = e.distance(P)
    h = 1e-7
    for a in range(3):
        dp = torch.zeros(3, dtype=torch.float64)
        dp[a] = h
        fd = (e.distance(P + dp)[0] - e.distance(P - dp)[0]) / (2 * h)
        assert torch.allclose(grad[:, a], fd, atol=1e-6)
    # At voxel centres the interpolant returns the stored values exactly.
    C = e.centers()
    assert torch.allclose(e.distance(C)[0], vals, atol=1e-12)


def _scene_closed_form(p: np.ndarray) -> np.ndarray:
    """The ray-cast scene's exact SDF at ``p [..., 3]`` (numpy float64, from the geometric
    definitions of a ball and an axis-aligned box, independent of nudge.world)."""
    d = [np.linalg.norm(p - np.asarray(c), axis=-1) - r for c, r in SPHERES]
    for c, h in BOXES:
        q = np.abs(p - np.asarray(c)) - np.asarray(h)
        d.append(np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0))
    return np.min(d, axis=0)


def test_collision_cost_and_guide_take_it_unchanged(esdf):
    robot = nudge.load_robot("panda")
    q = torch.zeros(2, 4, robot.n_q)
    q[..., 1], q[..., 3], q[..., 5] = 0.3, -1.8, 2.0
    q[1, :, 0] = torch.linspace(-0.5, 0.5, 4)  # the second trajectory sweeps the base joint
    d_safe = 0.02
    cost_v, grad_v = nudge.CollisionCost(robot, esdf, d_safe=d_safe)(q)
    cost_a, _ = nudge.CollisionCost(robot, scene_sdf(), d_safe=d_safe)(q)
    assert torch.isfinite(cost_v).all() and torch.isfinite(grad_v).all()
    assert cost_v.shape == cost_a.shape == (2,)
    # Reference: the hinge-squared cost of SPEC section 3 written out in numpy on the
    # scene's closed-form SDF at the spheres' centres.
    c = robot.sphere_centers(q.double()).numpy()
    r = robot.sphere_radii.double().numpy()
    phi = _scene_closed_form(c)
    h = np.maximum(d_safe - phi + r, 0.0)
    ref = (h**2).sum((-1, -2))
    assert (ref > 1e-3).all()  # the base spheres sit on the table: a non-trivial cost
    np.testing.assert_allclose(cost_a.double().numpy(), ref, rtol=1e-5)
    # The ESDF is exact to the occupied voxel centres / sites: |phi_esdf - phi| < VS in
    # the band, so each hinge moves by at most VS and its square by VS (2 h + VS).
    phi_v = esdf.distance(torch.as_tensor(c))[0].numpy()
    in_band = np.abs(phi) < BAND - VS
    assert in_band.sum() > 50 and np.abs(phi_v - phi)[in_band].max() < VS
    active = d_safe - phi + r > -VS  # spheres whose hinge can be positive on the ESDF
    bound = (VS * (2 * h + VS) * active).sum((-1, -2))
    assert (np.abs(cost_v.double().numpy() - ref) <= bound).all()
    with torch.inference_mode():
        value, grad = esdf.distance(robot.sphere_centers(q))
    assert value.shape == (2, 4, robot.n_spheres) and grad.shape == (2, 4, robot.n_spheres, 3)


def test_prepare_builds_the_query_tables_once():
    e = VoxelESDF(torch.linspace(-0.1, 0.1, 6 * 5 * 7).reshape(6, 5, 7), (0.1, -0.2, 0.3), 0.05, band=0.1)
    P = torch.rand(50, 3, generator=torch.Generator().manual_seed(2)) * 0.3 + torch.tensor([0.1, -0.2, 0.3])
    before = e.distance(P)
    for dtype in (torch.float32, torch.float64):
        e.prepare(dtype, "cpu")
        tables = e._tables(dtype, torch.device("cpu"))
        e.prepare(dtype)  # the values' device by default; built once
        assert e._tables(dtype, torch.device("cpu")) is tables
    for x, y in zip(before, e.distance(P)):
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="dtype"):
        e.prepare(torch.int32)


def test_empty_cloud_is_an_empty_world_and_guidance_is_the_identity():
    e = VoxelESDF.from_points(torch.zeros(0, 3), (0, 0, 0), (10, 10, 10))
    assert e.is_empty
    d, g = e.distance(torch.rand(5, 3) * 0.2)
    assert torch.all(d == 0.1) and torch.all(g == 0)
    robot = nudge.load_robot("panda")
    cost = nudge.CollisionCost(robot, e)
    guide = nudge.Guide(cost, nudge.decoders.JointPose(robot), w=1.0)
    A = torch.rand(3, robot.n_q)
    out, info = guide(A, torch.zeros(robot.n_q), step=1, num_steps=10)
    assert out is A and "empty" in info.reason


@pytest.mark.parametrize("method", ["edt", "splat"])
def test_from_points_is_the_distance_to_the_sample(method):
    pts = torch.tensor([[0.51, 0.49, 0.50]])
    e = VoxelESDF.from_points(pts, (0.0, 0.0, 0.0), (50, 50, 50), voxel_size=0.02, method=method)
    X = e.centers().reshape(-1, 3)
    d = (X - pts.double()).norm(dim=-1)
    inb = d < 0.1 - 1e-6
    assert torch.allclose(e.values.reshape(-1)[inb].double(), d[inb], atol=1e-6)  # to the sample itself
    assert bool(((e.values.reshape(-1)[d > 0.1 + 1e-6] - 0.1).abs() < 1e-7).all())
    m = VoxelESDF.from_points(pts, (0.0, 0.0, 0.0), (50, 50, 50), voxel_size=0.02, method=method, margin=0.01)
    assert torch.allclose(m.values.reshape(-1)[inb].double(), d[inb] - 0.01, atol=1e-6)  # the explicit margin


@pytest.mark.parametrize("margin", [-0.01, 0.1, float("nan"), True, "0.01"])
def test_margin_must_be_in_metres_below_the_band(margin):
    with pytest.raises(ValueError, match="margin"):
        VoxelESDF.from_points(torch.zeros(1, 3), (0, 0, 0), (5, 5, 5), margin=margin)


@pytest.mark.parametrize("vs", [0.0, -0.02, float("nan"), float("inf"), 1e-40, 5e-6])
def test_voxel_size_must_be_positive(vs):
    with pytest.raises(ValueError, match="voxel_size"):
        VoxelESDF.from_points(torch.zeros(1, 3), (0, 0, 0), (10, 10, 10), voxel_size=vs)
    with pytest.raises(ValueError, match="voxel_size"):
        VoxelESDF(torch.full((4, 4, 4), 0.05), (0, 0, 0), vs)


def test_memory_budget_and_rounding():
    with pytest.raises(ValueError, match="memory budget"):
        VoxelESDF.from_points(torch.zeros(1, 3), (0, 0, 0), extent=(10.0, 10.0, 10.0), voxel_size=0.02)
    with pytest.raises(ValueError, match="1,000,000 voxels"):
        grid_shape((100, 100, 100), None, 0.02, max_voxels=999_999)
    assert grid_shape(None, (1.61, 1.6, 1.2), 0.02) == (81, 80, 60)  # rounded up, never truncated
    assert grid_shape(None, (0.041, 0.04, 0.04), 0.02) == (3, 2, 2)
    with pytest.raises(ValueError, match="at least 2"):
        grid_shape((1, 5, 5), None, 0.02)


def test_bad_points_raise_naming_the_tensor():
    with pytest.raises(ValueError, match="points"):
        VoxelESDF.from_points(torch.tensor([[0.0, float("nan"), 0.0]]), (0, 0, 0), (4, 4, 4))
    with pytest.raises(ValueError, match="points"):
        VoxelESDF.from_points(torch.zeros(3, 2), (0, 0, 0), (4, 4, 4))
    e = VoxelESDF.from_points(torch.full((1, 3), 0.05), (0, 0, 0), (4, 4, 4))
    with pytest.raises(ValueError, match="points"):
        e.distance(torch.tensor([[float("inf"), 0.0, 0.0]]))


def test_queries_outside_the_grid_are_free_and_never_read_out_of_bounds():
    e = VoxelESDF.from_points(torch.tensor([[0.0, 0.0, 0.0]]), (-0.1, -0.1, -0.1), (10, 10, 10))
    far = torch.tensor([[1e6, 0, 0], [-1e6, -1e6, 1e6], [0.0, 0.0, 0.5], [0.0, -0.3, 0.0]])
    d, g = e.distance(far)
    assert torch.all(d == e.band) and torch.all(g == 0)
    # Continuous across the face: just outside the face the field is between the edge value and band.
    d_in = e.distance(torch.tensor([[0.0, 0.0, 0.099]]))[0]
    d_out = e.distance(torch.tensor([[0.0, 0.0, 0.101]]))[0]
    assert abs(float(d_in - d_out)) < 0.01
    strict = VoxelESDF(e.values, e.origin, e.voxel_size, e.band, oob="raise")
    with pytest.raises(ValueError, match="outside the ESDF grid"):
        strict.distance(far)
    assert strict.distance(torch.zeros(1, 3))[0].shape == (1,)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_long_axes_clamp_inside_the_padding(dtype):
    # 40,000 voxels along z: ``n + 3`` is above 2**15, where float32 spacing is 2**-8.
    e = VoxelESDF(torch.full((2, 2, 40000), 0.05), (0, 0, 0), 0.02)
    P = torch.tensor([[0.02, 0.02, 805.0], [0.02, 0.02, 800.04], [0.02, 0.02, -5.0]], dtype=dtype)
    d, g = e.distance(P)
    assert torch.all(d == e.band) and torch.all(g == 0)  # beyond the grid: free, no out-of-bounds read


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_query_matches_eager(dtype):
    g = torch.Generator().manual_seed(4)
    e = VoxelESDF(torch.rand(9, 7, 8, generator=g) * 0.1 - 0.05, (0.1, -0.2, 0.0), 0.03)
    # Inside, on the faces, in the free padding and far outside; with a batch shape.
    P = (torch.rand(2, 300, 3, generator=g, dtype=torch.float64) * 0.5 - 0.1).to(dtype)
    P[0, :3] = torch.tensor([[1e3, 0, 0], [-1e3, 1e3, -1e3], [0.1, -0.2, 0.0]], dtype=dtype)
    compiled = torch.compile(lambda p: e.distance(p), dynamic=False)
    with torch.inference_mode():
        d_c, g_c = compiled(P)
        d_e, g_e = e.distance(P)
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(d_c, d_e, **tol)
    torch.testing.assert_close(g_c, g_e, **tol)


def test_autograd_after_an_inference_mode_query_eager_and_compiled():
    e = VoxelESDF(torch.rand(20, 20, 20, generator=torch.Generator().manual_seed(5)) * 0.2 - 0.1, (0, 0, 0), 0.05)
    P = torch.rand(100, 3, generator=torch.Generator().manual_seed(6))
    with torch.inference_mode():
        _, g_ref = e.distance(P)  # the guide's usual first query builds the tables here
    for fn in (e.distance, torch.compile(lambda p: e.distance(p), dynamic=False)):
        Pg = P.clone().requires_grad_()
        d, g = fn(Pg)
        (back,) = torch.autograd.grad(d.sum(), Pg)
        torch.testing.assert_close(back, g_ref, rtol=1e-5, atol=1e-6)
        assert not g.requires_grad


def test_points_that_require_grad_get_the_analytic_gradient():
    g = torch.Generator().manual_seed(3)
    e = VoxelESDF(torch.rand(6, 5, 7, generator=g, dtype=torch.float64) * 0.1 - 0.05, (0, 0, 0), 0.05)
    P = (torch.rand(30, 3, generator=g, dtype=torch.float64) * 0.25).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: e.distance(p)[0], (P,))
    d, grad = e.distance(P)
    (back,) = torch.autograd.grad(d.sum(), P)
    assert torch.equal(back, grad) and not grad.requires_grad  # grad itself is not differentiated


def test_dtype_batch_shape_and_inference_mode():
    e = VoxelESDF.from_points(torch.tensor([[0.0, 0.0, 0.0]]), (-0.1, -0.1, -0.1), (10, 10, 10))
    P = torch.rand(2, 3, 5, 3, dtype=torch.float64) * 0.2 - 0.1
    d, g = e.distance(P)
    assert d.shape == (2, 3, 5) and g.shape == (2, 3, 5, 3) and d.dtype == torch.float64
    with torch.inference_mode():
        d32, _ = e.distance(P.float())
    assert d32.dtype == torch.float32 and torch.allclose(d32.double(), d, atol=1e-6)


def test_save_load_round_trip(tmp_path, esdf):
    e = esdf
    e.save(tmp_path / "map.pt")
    e2 = VoxelESDF.load(tmp_path / "map.pt")
    assert torch.equal(e.values, e2.values) and e2.origin == e.origin and e2.stamp == e.stamp
    torch.save({"x": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a nudge VoxelESDF"):
        VoxelESDF.load(tmp_path / "bad.pt")


def test_rebuild_from_the_latest_frame_forgets_removed_obstacles():
    from test_voxel_raycast import BOXES, INTR, look_at, ray_cast

    from nudge.perception import DepthFrame

    T = look_at((1.5, 0.0, 0.8), (0.5, 0.0, 0.2))
    with_box = DepthFrame(torch.from_numpy(ray_cast(INTR, T)).float(), INTR, torch.from_numpy(T), stamp=1.0)
    without = DepthFrame(torch.from_numpy(ray_cast(INTR, T, spheres=[], boxes=BOXES[1:])).float(), INTR,
                         torch.from_numpy(T), stamp=2.0)
    p = torch.tensor([[0.50, -0.10, 0.35]])  # centre of the removed box
    assert float(VoxelESDF.from_depth(with_box, ORIGIN, extent=EXTENT).distance(p)[0]) < 0
    e = VoxelESDF.from_depth(without, ORIGIN, extent=EXTENT)
    assert float(e.distance(p)[0]) == pytest.approx(BAND) and e.stamp == 2.0


def test_analytic_box_cross_check_from_points():
    # Dense samples of a box surface: the map reads the true distance outside the box,
    # without the bias of measuring to voxel centres.
    box = Box(center=(0.3, 0.3, 0.3), half_extents=(0.1, 0.08, 0.06))
    g = torch.Generator().manual_seed(2)
    P = torch.rand(200000, 3, generator=g, dtype=torch.float64) * 0.4 + 0.1
    d, gr = box.distance(P)
    surf = P - d[:, None] * gr  # project onto the surface
    e = VoxelESDF.from_points(surf.float(), (0, 0, 0), (30, 30, 30), voxel_size=0.02)
    X = e.centers().reshape(-1, 3)
    true = box.distance(X)[0]
    sel = (true > 0) & (true < 0.08)
    err = e.values.reshape(-1).double()[sel] - true[sel]
    assert float(err.min()) > -1e-5  # never nearer than the surface
    assert bool((err < VS).all()) and float(err.median()) < 0.001  # within a voxel; exact on faces


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_build_and_query_match_cpu(views):
    cpu = VoxelESDF.from_depth(views, ORIGIN, extent=EXTENT, method="splat")
    gpu = VoxelESDF.from_depth(views, ORIGIN, extent=EXTENT, device="cuda")
    assert torch.allclose(gpu.values.cpu(), cpu.values, atol=1e-5)
    P = torch.rand(3000, 3, device="cuda") + torch.tensor(ORIGIN, device="cuda")
    d, g = gpu.distance(P)
    d2, g2 = cpu.distance(P.cpu())
    assert torch.allclose(d.cpu(), d2, atol=1e-5) and torch.allclose(g.cpu(), g2, atol=1e-3)


@pytest.mark.parametrize("origin", [(float("nan"), 0, 0), (0, float("inf"), 0), (0, 0, -float("inf")), (0, 0)])
def test_non_finite_origin_raises_instead_of_an_empty_map(origin):
    pts = torch.tensor([[0.1, 0.1, 0.1]])
    with pytest.raises(ValueError, match="origin must be 3 finite numbers"):
        VoxelESDF.from_points(pts, origin, shape=(10, 10, 10))
    from test_voxel_raycast import INTR, look_at

    depth = torch.full((INTR.height, INTR.width), 1.0)
    frame = nudge.perception.DepthFrame(depth, INTR, torch.from_numpy(look_at((1.5, 0, 0.8), (0.5, 0, 0.2))))
    with pytest.raises(ValueError, match="origin must be 3 finite numbers"):
        VoxelESDF.from_depth(frame, origin, extent=(1.0, 1.0, 1.0))


@pytest.mark.parametrize("kw", [dict(extent=(1.0, float("nan"), 1.0)), dict(extent=(1.0, 1.0)),
                                dict(shape=(10, 10, 10), voxel_size=float("nan")),
                                dict(shape=(10, 10, 10), band=float("inf"))])
def test_non_finite_grid_parameters_raise(kw):
    with pytest.raises(ValueError):
        VoxelESDF.from_points(torch.tensor([[0.1, 0.1, 0.1]]), (0, 0, 0), **kw)


def test_load_of_random_bytes_or_a_wrong_file_is_a_value_error_naming_it(tmp_path):
    import pickle

    import numpy as np

    rng = np.random.default_rng(13)
    cases = {"random.pt": rng.bytes(4096), "empty.pt": b"", "text.pt": b"not a map\n"}
    good = VoxelESDF(torch.full((4, 4, 4), 0.05), (0, 0, 0), 0.02, stamp=1.0)
    good.save(tmp_path / "good.pt")
    cases["truncated.pt"] = (tmp_path / "good.pt").read_bytes()[:300]

    class Evil:
        def __reduce__(self):
            return (exec, ("open(%r, 'w').write('ran')" % str(tmp_path / "pwned"),))

    cases["evil.pt"] = pickle.dumps(Evil())
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    torch.save({"format": "nudge.VoxelESDF/1", "values": [1, 2]}, tmp_path / "fields.pt")
    torch.save({"format": "nudge.VoxelESDF/1", "values": torch.zeros(4, 4, 4), "origin": [float("nan")] * 3,
                "voxel_size": 0.02, "band": 0.1, "stamp": None, "oob": "free"}, tmp_path / "nan.pt")
    torch.save({"format": "nudge.VoxelESDF/1", "values": torch.zeros(4, 4, 4, dtype=torch.int32),
                "origin": [0, 0, 0], "voxel_size": 0.02, "band": 0.1, "stamp": None, "oob": "free"},
               tmp_path / "ints.pt")
    for name in [*cases, "fields.pt", "nan.pt", "ints.pt"]:
        with pytest.raises(ValueError) as err:
            VoxelESDF.load(tmp_path / name)
        assert name in str(err.value) and "expected" in str(err.value) or "bad VoxelESDF field" in str(err.value)
    assert not (tmp_path / "pwned").exists()  # nothing in a file is executed
    with pytest.raises(FileNotFoundError):
        VoxelESDF.load(tmp_path / "missing.pt")
    e = VoxelESDF.load(tmp_path / "good.pt")
    assert torch.equal(e.values, good.values) and e.stamp == 1.0 and e.oldest_stamp == 1.0
