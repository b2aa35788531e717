"""The hinge-squared collision cost: values, analytic gradients, diagnostics, bad input.

References are independent of the code under test (``tests/_reference.py``): sphere
centres from a torch float64 URDF chain (checked against MuJoCo), distances from the
closed-form sphere / box formulas, gradients from ``torch.autograd`` through that chain
and checked in turn against float64 central differences.
"""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.world import Box, Sphere, Union
from tests._reference import ReferenceRobot, box_sdf, hinge_cost_per_step, sphere_sdf
from tests.conftest import READY, central_fd, cuda

# Obstacles placed where a Panda near its ready pose reaches.
BOX = dict(center=(0.45, 0.05, 0.45), half_extents=(0.05, 0.06, 0.04))
BALL = dict(center=(0.3, -0.25, 0.6), radius=0.08)


@pytest.fixture(scope="module")
def ref():
    return ReferenceRobot.builtin("panda")


@pytest.fixture(scope="module")
def world():
    return Union([Box(**BOX), Sphere(**BALL)])


def _ref_sdf(p):
    """The fixture world in closed form: the min of the box and the ball."""
    return torch.minimum(box_sdf(p, BOX["center"], BOX["half_extents"]),
                         sphere_sdf(p, BALL["center"], BALL["radius"]))


def _near_obstacles(gen, n=6):
    """Trajectories around the ready pose that touch the obstacles."""
    return torch.tensor(READY, dtype=torch.float64) + 0.35 * torch.randn(n, 16, 7, generator=gen, dtype=torch.float64)


def _ref_step_cost(ref, sdf, d_safe):
    """Reference per-configuration cost ``q [..., 7] -> [...]`` (SPEC section 3)."""
    return lambda q: hinge_cost_per_step(ref.sphere_centers(q), ref.sphere_radii, sdf, d_safe)


def _ref_value_and_grad(ref, sdf, d_safe, q):
    """Reference trajectory cost ``[...]`` and its autograd gradient ``[..., H, 7]``."""
    x = q.detach().clone().requires_grad_(True)
    value = _ref_step_cost(ref, sdf, d_safe)(x).sum(-1)
    (grad,) = torch.autograd.grad(value.sum(), x)
    return value.detach(), grad


def test_reference_matches_the_package_conventions(panda, ref):
    """Same joint order, same spheres in the same order: per-sphere comparisons are valid."""
    assert panda.joint_names == ref.joint_names
    assert panda.sphere_links == ref.sphere_links
    torch.testing.assert_close(panda.sphere_radii.double(), ref.sphere_radii, rtol=0, atol=0)


def test_reference_gradient_matches_its_finite_differences(ref, gen):
    """The autograd gradient of the reference is itself right (float64 central differences)."""
    q = _near_obstacles(gen, n=3)
    f = _ref_step_cost(ref, _ref_sdf, 0.03)
    value, grad = _ref_value_and_grad(ref, _ref_sdf, 0.03, q)
    assert (value > 0).all()
    fd = central_fd(f, q, batch_dims=q.ndim - 1)  # each step's cost depends on that step only
    assert float((grad - fd).norm() / fd.norm()) < 1e-7


def test_value_matches_independent_reference(panda, ref, world, gen):
    q = _near_obstacles(gen)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    value, grad = cost(q)
    assert value.shape == (6,) and grad.shape == q.shape
    ref_value, _ = _ref_value_and_grad(ref, _ref_sdf, 0.03, q)
    torch.testing.assert_close(value, ref_value, rtol=1e-10, atol=1e-12)
    assert (value > 0).sum() >= 3, "fixture should put most trajectories in contact"


def test_gradient_matches_independent_reference(panda, ref, world, gen):
    q = _near_obstacles(gen)
    _, grad = nudge.CollisionCost(panda, world, d_safe=0.03)(q)
    _, ref_grad = _ref_value_and_grad(ref, _ref_sdf, 0.03, q)
    assert ref_grad.abs().max() > 0.1
    torch.testing.assert_close(grad, ref_grad, rtol=1e-8, atol=1e-10)


def test_gradient_matches_central_differences_of_the_value(panda, world, gen):
    """The analytic gradient against central differences of the package's own value."""
    q = _near_obstacles(gen)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    _, grad = cost(q)
    fd = central_fd(lambda x: cost(x)[0], q, batch_dims=1)  # each trajectory's cost depends on it only
    err = (grad - fd).norm() / fd.norm()
    assert err < 1e-5, err


def test_autograd_through_value_matches_reference_autograd(panda, ref, world, gen):
    """``cost.value`` under autograd against autograd through the pure-torch reference.

    The package's backward returns its saved analytic gradient, so comparing it with
    ``cost(q)[1]`` would be circular; the reference has no custom Function anywhere.
    """
    q = _near_obstacles(gen).requires_grad_(True)
    w = torch.arange(1.0, 7.0, dtype=torch.float64)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    (cost.value(q) * w).sum().backward()
    x = q.detach().clone().requires_grad_(True)
    (_ref_step_cost(ref, _ref_sdf, 0.03)(x).sum(-1) * w).sum().backward()
    assert x.grad.abs().max() > 0.1
    torch.testing.assert_close(q.grad, x.grad, rtol=1e-8, atol=1e-10)


def test_empty_world_gives_exact_zeros(panda, gen):
    q = _near_obstacles(gen)
    value, grad = nudge.CollisionCost(panda, Union([]), d_safe=0.05)(q)
    assert torch.equal(value, torch.zeros(6, dtype=torch.float64))
    assert torch.equal(grad, torch.zeros_like(q))


def test_exactly_at_hinge_is_zero_and_deep_penetration_matches_reference(panda, ref):
    q = torch.tensor([READY], dtype=torch.float64)
    p = ref.sphere_centers(q)[0]
    s = int(torch.argmax(p[:, 2] + ref.sphere_radii))  # the sphere reaching highest
    r = float(ref.sphere_radii[s])
    d_safe = 0.02
    # A box whose bottom face is d_safe + r above that sphere's centre: its hinge is exactly
    # 0 there and every other sphere is farther away.
    top = Box(center=(float(p[s, 0]), float(p[s, 1]), float(p[s, 2]) + r + d_safe + 0.5),
              half_extents=(0.5, 0.5, 0.5))
    value, grad = nudge.CollisionCost(panda, top, d_safe=d_safe)(q[None])
    assert float(value) == pytest.approx(0.0, abs=1e-20)
    assert float(grad.abs().max()) < 1e-8
    # Just below the hinge the same sphere alone pays (delta)^2 and pulls down.
    delta = 1e-3
    lower = Box(center=(float(p[s, 0]), float(p[s, 1]), float(p[s, 2]) + r + d_safe + 0.5 - delta),
                half_extents=(0.5, 0.5, 0.5))
    value = nudge.CollisionCost(panda, lower, d_safe=d_safe)(q[None])[0]
    assert float(value) == pytest.approx(delta**2, rel=1e-9)
    # Deep penetration: a box swallowing the whole arm, against the closed form.
    deep = dict(center=(0.2, 0.0, 0.5), half_extents=(0.8, 0.8, 0.8))
    value, grad = nudge.CollisionCost(panda, Box(**deep), d_safe=d_safe)(q[None])
    ref_value, ref_grad = _ref_value_and_grad(ref, lambda x: box_sdf(x, **deep), d_safe, q[None])
    assert float(value) > 1.0
    torch.testing.assert_close(value, ref_value, rtol=1e-10, atol=0)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-8, atol=1e-10)


def _dense(q, q0, substeps):
    """The trajectory with ``substeps`` linear samples inserted before each waypoint."""
    s = torch.arange(substeps + 1, dtype=q.dtype) / (substeps + 1)
    full = torch.cat([q0[:, None], q], dim=1)
    seg = [full[:, i, None] * (1 - s[:, None]) + full[:, i + 1, None] * s[:, None] for i in range(q.shape[1])]
    return torch.cat(seg + [full[:, -1:]], dim=1)


def test_substeps_match_the_reference_on_the_densified_path(panda, ref, world, gen):
    q = _near_obstacles(gen, n=2)[:, :4]
    q0 = q[:, 0] - 0.1
    plain = nudge.CollisionCost(panda, world, d_safe=0.03)
    swept = nudge.CollisionCost(panda, world, d_safe=0.03, substeps=3)
    # substeps >= 0 only adds configurations, so the cost can only grow.
    assert (swept(q)[0] >= plain(q)[0] - 1e-12).all()
    value, grad = swept(q, q_start=q0)
    # Reference: the densified trajectory (q_start, 3 samples, q_1, ..., q_H) through the
    # reference cost; autograd through the interpolation gives dC/dq (q_start held fixed).
    x = q.clone().requires_grad_(True)
    ref_value = _ref_step_cost(ref, _ref_sdf, 0.03)(_dense(x, q0, 3)).sum(-1)
    (ref_grad,) = torch.autograd.grad(ref_value.sum(), x)
    assert _dense(q, q0, 3).shape[1] == 1 + 4 * 4
    assert float(value.min()) > 0 and float(ref_grad.abs().max()) > 0.1
    torch.testing.assert_close(value, ref_value.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-8, atol=1e-10)


def test_diagnostics_report_min_clearance_and_violating_links(panda, ref, world, gen):
    q = _near_obstacles(gen)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    diag = cost.diagnostics(q)
    ref_clear = _ref_sdf(ref.sphere_centers(q)) - ref.sphere_radii
    torch.testing.assert_close(diag.clearance, ref_clear, rtol=0, atol=1e-12)
    torch.testing.assert_close(diag.min_clearance, ref_clear.min(-1).values, rtol=0, atol=1e-12)
    # Violating spheres: clearance below d_safe, named by the links the sphere file gives.
    violating = ref_clear < 0.03
    assert torch.equal(diag.violating, violating)
    ref_links = {ref.sphere_links[j] for j in violating.nonzero()[:, -1].tolist()}
    assert set(diag.violating_links()) == ref_links and ref_links
    assert set(diag.violating_spheres()) == set(violating.nonzero()[:, -1].tolist())
    # A step is free of violations exactly when its minimum clearance reaches d_safe.
    assert torch.equal(diag.violating.any(-1), diag.min_clearance < 0.03)


def test_payload_adds_its_own_hinge_term(panda, ref):
    q = torch.tensor([[READY]], dtype=torch.float64)
    offset = torch.tensor([0.0, 0.0, 0.17], dtype=torch.float64)
    held = panda.with_payload(nudge.Payload(link="panda_hand", offset=tuple(offset.tolist()), radius=0.07))
    T_hand = ref.forward_kinematics(q[0, 0])["panda_hand"]
    payload = T_hand[:3, :3] @ offset + T_hand[:3, 3]
    ball = payload + torch.tensor([0.0, 0.0, -0.1], dtype=torch.float64)  # 0.1 m from the payload centre
    obstacle = Sphere(center=tuple(ball.tolist()), radius=0.05)
    bare = nudge.CollisionCost(panda, obstacle, d_safe=0.0)(q)[0]
    loaded = nudge.CollisionCost(held, obstacle, d_safe=0.0)(q)[0]
    assert held.n_spheres == panda.n_spheres + 1
    # The payload sphere's own term: [0 - (0.1 - 0.05) + 0.07]_+^2 = 0.02^2.
    torch.testing.assert_close(loaded - bare, torch.tensor([0.02**2], dtype=torch.float64), rtol=1e-9, atol=0)
    ref_bare, _ = _ref_value_and_grad(ref, lambda x: sphere_sdf(x, ball, 0.05), 0.0, q)
    torch.testing.assert_close(bare, ref_bare, rtol=1e-10, atol=1e-14)


def test_float32_inference_mode(panda, world, gen):
    q = _near_obstacles(gen)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    with torch.inference_mode():
        v32, g32 = cost(q.float())
    v64, g64 = cost(q)
    assert v32.dtype == torch.float32
    torch.testing.assert_close(v32.double(), v64, atol=1e-4, rtol=1e-3)
    torch.testing.assert_close(g32.double(), g64, atol=1e-3, rtol=1e-3)


@cuda
def test_cuda_matches_cpu(panda, world, gen):
    q = _near_obstacles(gen)
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    v, g = cost(q.cuda())
    v_ref, g_ref = cost(q)
    torch.testing.assert_close(v.cpu(), v_ref)
    torch.testing.assert_close(g.cpu(), g_ref)


def test_bad_input_raises(panda, world):
    cost = nudge.CollisionCost(panda, world)
    q = torch.zeros(2, 16, 7)
    q[1, 3, 2] = float("nan")
    with pytest.raises(ValueError, match="q_traj contains"):
        cost(q)
    with pytest.raises(ValueError, match=r"q_traj must have shape \[\.\.\., H, 7\]"):
        cost(torch.zeros(16, 6))
    with pytest.raises(ValueError, match=r"q_traj must have shape"):
        cost(torch.zeros(7))
    with pytest.raises(ValueError, match="q_start must have shape"):
        nudge.CollisionCost(panda, world, substeps=1)(torch.zeros(2, 16, 7), q_start=torch.zeros(3, 7))
    with pytest.raises(ValueError, match="d_safe"):
        nudge.CollisionCost(panda, world, d_safe=-0.01)
    with pytest.raises(ValueError, match="SDF protocol"):
        nudge.CollisionCost(panda, object())


@pytest.mark.parametrize("d_safe", [float("inf"), float("nan"), 1e39, 1e20, True, "0.02"])
def test_d_safe_must_be_a_finite_bounded_number(panda, world, d_safe):
    with pytest.raises(ValueError, match="d_safe"):
        nudge.CollisionCost(panda, world, d_safe=d_safe)


def test_q_start_device_and_dtype_are_checked_before_values(panda, world):
    cost = nudge.CollisionCost(panda, world, substeps=2)
    q = torch.zeros(2, 4, 7)
    with pytest.raises(ValueError, match="device"):
        cost(q, torch.zeros(2, 7, device="meta"))
    with pytest.raises(ValueError, match="dtype|float64"):
        cost(q, torch.zeros(2, 7, dtype=torch.float64))
    with pytest.raises(ValueError, match="float16"):
        cost(q.half())


@pytest.mark.parametrize("shape", [(0, 16, 7), (3, 0, 7), (0, 0, 7)])
@pytest.mark.parametrize("substeps", [0, 2])
def test_empty_trajectories_give_empty_results(panda, world, shape, substeps):
    cost = nudge.CollisionCost(panda, world, substeps=substeps)
    q = torch.zeros(shape)
    value, grad = cost(q, torch.zeros(shape[0], 7))
    assert value.shape == shape[:1] and grad.shape == shape
    assert cost.diagnostics(q).clearance.shape == (*shape[:2], panda.n_spheres)


def test_a_band_narrower_than_d_safe_plus_radius_is_reported():
    """Beyond a voxel map's band every sphere reads clearance band - r: a d_safe above that
    would push spheres far from anything; the cost says so when it is built."""
    import warnings

    from nudge.world import VoxelESDF

    panda = nudge.load_robot("panda")
    r_max = max(s.radius for s in panda.spheres)
    esdf = VoxelESDF(torch.full((4, 4, 4), 0.1), (0.0, 0.0, 0.0), 0.05, 0.1)
    with pytest.warns(UserWarning, match="band"):
        nudge.CollisionCost(panda, esdf, d_safe=0.1 - r_max + 0.005)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nudge.CollisionCost(panda, esdf, d_safe=0.1 - r_max - 0.005)
        nudge.CollisionCost(panda, nudge.world.Sphere((0, 0, 0), 0.1), d_safe=0.5)  # analytic: no band
