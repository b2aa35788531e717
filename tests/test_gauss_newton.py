"""The Gauss-Newton (Polyak) guided step (nudge.GaussNewtonStep) beside the paper's update.

Its step length against its derivation, finite differences in float64, the identities
(w = 0, empty world, no contact), the trust region, the iterations, bad options, host
syncs and every sampler and decoder. torch.compile: tests/test_guidance.py; distribution
preservation with the exact Gaussian-mixture denoiser: tests/samplers/test_distribution.py
(both run for the paper's step and this one).
"""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.decoders import EEFDelta, JointDelta, JointPose
from nudge.samplers import DiffusionSchedule, ddim_sample, ddpm_sample, flow_sample
from nudge.world import Box, Union
from tests._syncs import CountSyncs
from tests.conftest import READY, central_fd, seeded
from tests.test_guidance import setup  # noqa: F401  (the guide tests' scene, a pytest fixture)

GN = nudge.GaussNewtonStep


def test_step_is_the_polyak_length_capped_by_w(setup):
    _, cost, dec, A, q_t = setup
    for w in (1e-4, 10.0):
        out, info = nudge.Guide(cost, dec, w=w, step_rule=GN())(A, q_t, step=3, num_steps=10)
        C, g = info.cost_before, info.grad
        assert bool((C > 0).sum() >= 2), "fixture must put chunks in contact"
        gg = g.flatten(1).pow(2).sum(-1)
        s = torch.where(gg > 0, 2 * C / gg, torch.zeros_like(C)).clamp_max(w)
        torch.testing.assert_close(info.step_size, s, rtol=1e-12, atol=0)
        torch.testing.assert_close(out, A - s[:, None, None] * g, rtol=1e-12, atol=1e-15)
        assert torch.equal(out[C == 0], A[C == 0]), "chunks without contact are untouched"
    # the paper's step (the default) is unchanged: exactly A - w dC/dA, no step_size
    out, info = nudge.Guide(cost, dec, w=1e-3)(A, q_t, step=3, num_steps=10)
    assert torch.equal(out, A - 1e-3 * info.grad) and info.step_size is None


def test_gradient_and_step_against_finite_differences_float64(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=10.0, step_rule=GN())
    _, info = guide(A, q_t, step=2, num_steps=10)
    hit = info.cost_before > 0
    g = seeded(3)
    directions = [torch.randn(A.shape, generator=g, dtype=torch.float64) for _ in range(3)]
    directions.append(-info.step_size[:, None, None] * info.grad)  # along the step itself
    for d in directions:
        d = d.clone()
        d[..., 7] = 0.0  # the gripper dimension passes through with zero gradient
        fd = central_fd(lambda t: guide.evaluate(A + t * d, q_t).cost, torch.zeros((), dtype=torch.float64))
        an = (info.grad * d).flatten(1).sum(-1)
        torch.testing.assert_close(fd[hit], an[hit], rtol=1e-5, atol=1e-9)
    # along the step the first-order decrease is 2C: the Polyak step predicts the residual norm's zero
    step = directions[-1]
    pred = (info.grad * step).flatten(1).sum(-1)
    torch.testing.assert_close(pred[hit], -2 * info.cost_before[hit], rtol=1e-10, atol=0)


def test_one_violated_sphere_lands_on_the_margin_to_first_order():
    """One sphere at depth delta inside the margin: after the step its clearance is d_safe + O(delta^2)."""
    robot = nudge.load_robot("panda", spheres="arm_hand")
    dec = JointPose(robot)
    q = torch.tensor([READY], dtype=torch.float64)[:, None]          # [1, 1, 7]
    p = robot.sphere_centers(q[0, 0])                                   # [S, 3]
    j = int(torch.argmax(p[:, 2] + robot.sphere_radii))                 # the sphere reaching highest
    r = float(robot.sphere_radii[j])
    errors = []
    for depth in (1.6e-3, 0.8e-3, 0.4e-3):  # the next sphere's top is 2.1 mm lower: only j violates
        # a thin column above sphere j only: its clearance is d_safe - depth
        top = float(p[j, 2]) + r + 0.02 - depth
        world = Box(center=(float(p[j, 0]), float(p[j, 1]), top + 0.5), half_extents=(0.01, 0.01, 0.5))
        cost = nudge.CollisionCost(robot, world, d_safe=0.02)
        out, info = nudge.Guide(cost, dec, w=1e6, step_rule=GN())(q, q[:, 0], step=2, num_steps=10)
        assert float(info.cost_before.sqrt()) == pytest.approx(depth, rel=1e-6)
        clearance = cost.diagnostics(dec(out, q[:, 0])[0]).clearance[0, 0, j]
        errors.append(abs(float(clearance) - 0.02))
    # second order: halving the depth divides the miss by about 4 (and it is far below the depth)
    assert errors[0] < 0.1 * 1.6e-3, errors
    assert errors[1] / errors[0] < 0.35 and errors[2] / errors[1] < 0.35, errors


def test_iterations_on_the_last_step_converge_and_only_there(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=100.0, step_rule=GN(iters=5))
    one = nudge.Guide(cost, dec, w=100.0, step_rule=GN())
    out_mid, _ = guide(A, q_t, step=2, num_steps=10)
    assert torch.equal(out_mid, one(A, q_t, step=2, num_steps=10)[0]), "iters only act at k = 1"
    out, info = guide(A, q_t, step=1, num_steps=10)
    hit = info.cost_before > 0
    after1 = one.evaluate(one(A, q_t, step=1, num_steps=10)[0], q_t).cost
    after5 = guide.evaluate(out, q_t).cost
    assert (after5[hit] < 0.1 * after1[hit]).all() and (after5[hit] < 1e-2 * info.cost_before[hit]).all()


@pytest.mark.parametrize("iters", [1, 3])
def test_trust_region_bounds_the_total_move(setup, iters):
    _, cost, dec, A, q_t = setup
    tr = 0.05
    out, info = nudge.Guide(cost, dec, w=100.0, step_rule=GN(trust_region=tr, iters=iters))(A, q_t, step=1, num_steps=10)
    move = (out - A).flatten(1).abs().amax(-1)
    assert float(move.max()) <= tr * (1 + 1e-12)
    free = nudge.Guide(cost, dec, w=100.0, step_rule=GN(iters=iters))(A, q_t, step=1, num_steps=10)[0]
    assert float((free - A).flatten(1).abs().amax(-1).max()) > tr, "the bound must bind in this test"


def test_weight_zero_empty_world_and_no_contact_are_the_identity(setup):
    robot, cost, dec, A, q_t = setup
    out, info = nudge.Guide(cost, dec, w=0.0, step_rule=GN(iters=3))(A, q_t, step=1, num_steps=10)
    assert out is A and info.reason == "weight 0"
    out, info = nudge.Guide(nudge.CollisionCost(robot, Union([])), dec, w=10.0, step_rule=GN())(A, q_t, 1, 10)
    assert out is A and info.reason == "empty world"
    far = nudge.CollisionCost(robot, Box(center=(5.0, 5.0, 5.0), half_extents=(0.1, 0.1, 0.1)))
    out, info = nudge.Guide(far, dec, w=10.0, step_rule=GN(iters=3))(A, q_t, 1, 10)
    assert torch.equal(out, A) and bool((info.step_size == 0).all())
    out, info = nudge.Guide(cost, dec, rho=0.5, kappa=1.0, step_rule=GN(), schedule=("last", 2))(A, q_t, 5, 10)
    assert out is A and not info.active


@pytest.mark.parametrize("sampler", ["ddim", "ddpm", "flow"])
def test_weight_zero_reproduces_the_unguided_samplers_exactly(setup, sampler):
    robot, cost, _, _, _ = setup
    dec = JointDelta(robot, action_scale=0.05)
    q_t = torch.tensor(READY).expand(3, 7).contiguous()
    noise = torch.randn(3, 8, 7, generator=seeded(5))

    def denoiser(x, t, cond):
        return 0.3 * x + 0.1

    def run(guide):
        if sampler == "flow":
            return flow_sample(denoiser, None, q_t, guide, 6, noise=noise)
        sched = DiffusionSchedule.from_betas(100, clip_sample=True)
        fn = ddim_sample if sampler == "ddim" else ddpm_sample
        kw = {} if sampler == "ddim" else {"generator": seeded(1)}
        return fn(denoiser, None, q_t, guide, 6, schedule=sched, noise=noise, **kw)

    bare = run(None)
    assert torch.equal(run(nudge.Guide(cost, dec, w=0.0, step_rule=GN(iters=2))), bare)
    assert torch.equal(run(nudge.Guide(nudge.CollisionCost(robot, Union([])), dec, w=1.0, step_rule=GN())), bare)


@pytest.mark.parametrize("kind", ["joint_pose", "joint_delta", "eef_delta"])
@pytest.mark.parametrize("sampler", ["ddim", "flow"])
def test_it_lowers_the_cost_through_every_sampler_and_decoder(kind, sampler):
    robot = nudge.load_robot("panda")
    q_t = torch.tensor(READY, dtype=torch.float64).expand(4, 7).contiguous()
    p = robot.ee_pose(q_t[0])[:3, 3]
    world = Box(center=(float(p[0]) + 0.06, float(p[1]), float(p[2])), half_extents=(0.03, 0.08, 0.06))
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    H = 6
    if kind == "joint_pose":
        dec, target = JointPose(robot), q_t[:, None].expand(4, H, 7)
    elif kind == "joint_delta":
        dec, target = JointDelta(robot, action_scale=0.05), torch.zeros(4, H, 7, dtype=torch.float64)
        target[..., 0, 1] = 0.4  # shoulder forward, into the box
    else:
        dec, target = EEFDelta(robot, frame="base"), torch.zeros(4, H, 6, dtype=torch.float64)
        target[..., 0] = 0.01  # 1 cm per step along +x, towards the box

    def denoiser(x, t, cond):  # an exact denoiser of the point mass at `target`
        if sampler == "flow":
            return (x - target) / t.double()[:, None, None].clamp_min(1e-6)  # v = (x_t - A0) / t
        a = sched.alphas_cumprod.double()[t][:, None, None]
        return (x - a.sqrt() * target) / (1 - a).sqrt()

    sched = DiffusionSchedule.from_betas(100, clip_sample=False)
    noise = torch.randn(target.shape, generator=seeded(2), dtype=torch.float64)
    guide = nudge.Guide(cost, dec, w=1e3, step_rule=GN(gain=1.5, iters=2))

    def run(g):
        if sampler == "flow":
            return flow_sample(denoiser, None, q_t, g, 10, noise=noise)
        return ddim_sample(denoiser, None, q_t, g, 10, schedule=sched, noise=noise)

    bare, guided = run(None), run(guide)
    c_bare, c_guided = guide.evaluate(bare, q_t).cost, guide.evaluate(guided, q_t).cost
    assert bool((c_bare > 0).all()), "the unguided chunk must reach into the box"
    assert bool((c_guided < 0.05 * c_bare).all()), (c_bare, c_guided)


def test_no_host_syncs_beyond_the_boundary_check(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=10.0, step_rule=GN(trust_region=0.3, iters=3))
    with torch.inference_mode():
        guide(A, q_t, 1, 10)  # warm the constant caches
        with CountSyncs() as c:
            _, info = guide(A, q_t, 1, 10)
    assert info.active and c.count == 1, c.ops  # the paper's step has the same one


@pytest.mark.parametrize("bad, match", [
    (dict(gain=0.0), "gain"), (dict(gain=float("nan")), "gain"), (dict(gain=float("inf")), "gain"),
    (dict(trust_region=0.0), "trust_region"), (dict(trust_region=float("nan")), "trust_region"),
    (dict(iters=0), "iters"), (dict(iters=1.5), "iters"), (dict(iters=True), "iters"),
])
def test_bad_options_say_what_to_give(bad, match):
    with pytest.raises(ValueError, match=match):
        GN(**bad)


def test_step_rule_must_be_a_step_rule(setup):
    _, cost, dec, _, _ = setup
    with pytest.raises(ValueError, match="step_rule must be None .*GaussNewtonStep"):
        nudge.Guide(cost, dec, w=1.0, step_rule="gauss-newton")
