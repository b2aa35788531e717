"""Baselines (SPEC section 6) on the same cost / decoder pieces as the guide."""

import pytest
import torch

import nudge
from nudge.baselines import PostProjection, ProbeGuide, SafetyFilter, omniguide_style, probe_robot
from nudge.decoders import JointDelta, Normalizer

Q0 = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78], dtype=torch.float64)
BOX = nudge.world.Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda", spheres="arm_hand")


def _sweep(B=3, H=16):
    """Chunks that sweep the hand through the box (joint 1), float64."""
    delta = torch.zeros(B, H, 7, dtype=torch.float64)
    delta[..., 0] = 1.2 / H
    return Q0 + torch.cumsum(delta, dim=-2), delta


def test_post_projection_clears_the_cost_and_stays_in_limits(robot):
    cost = nudge.CollisionCost(robot, BOX, d_safe=0.02)
    q, _ = _sweep()
    assert bool((cost(q)[0] > 0).all())
    out = PostProjection(cost, steps=300, lr=2.0).project(q)
    assert float(cost(out)[0].max()) < 1e-4 * float(cost(q)[0].min())
    assert bool((out >= robot.lower_limits).all() and (out <= robot.upper_limits).all())
    # a chunk already clear is returned unchanged
    far = nudge.CollisionCost(robot, nudge.world.Box(center=(5, 5, 5), half_extents=(0.1, 0.1, 0.1)))
    assert torch.equal(PostProjection(far).project(q), q)
    with pytest.raises(ValueError):
        PostProjection(cost, lr=0.0)


def test_probes_activate_at_their_thresholds(robot):
    probes = probe_robot(robot, eef_threshold=0.2, wrist_threshold=0.1, d_safe=0.05)
    assert probes.n_spheres == 5 and set(probes.sphere_links) == {robot.ee_link}
    T = robot.ee_pose(Q0)
    tcp = T[:3, 3]
    # a ball on the TCP's approach axis, its surface `gap` beyond the TCP
    for gap, active in ((0.195, True), (0.205, False)):
        world = nudge.world.Sphere(center=(tcp + T[:3, 2] * (gap + 0.05)).tolist(), radius=0.05)
        cost = nudge.CollisionCost(probes, world, d_safe=0.05)
        d = world.distance(probes.sphere_centers(Q0))[0]
        value, _ = cost(Q0[None])
        eef_hinge = max(0.0, 0.2 - float(d[0]))
        wrist_hinge = torch.clamp(0.1 - d[1:], min=0)
        assert float(value) == pytest.approx(eef_hinge ** 2 + float((wrist_hinge ** 2).sum()), abs=1e-12)
        assert (float(d[0]) < 0.2) is active


def test_probe_guide_clips_the_gradient_norm(robot):
    norm = Normalizer.from_stats({"min": [-0.1] * 7, "max": [0.1] * 7}, "min_max")
    dec = JointDelta(robot, normalizer=norm)
    _, delta = _sweep(2)
    A = norm.normalize(delta)
    guide = omniguide_style(robot, BOX, dec, scale=0.4, grad_clip=1e-3)
    A_t, info = guide(A, Q0.expand(2, 7), step=1, num_steps=10)
    step = (A - A_t).flatten(1).norm(dim=1)
    assert torch.allclose(step, torch.full((2,), 0.4e-3, dtype=torch.float64))
    # a huge clip leaves the raw gradient step
    big = omniguide_style(robot, BOX, dec, scale=0.4, grad_clip=1e9)
    _, g = big.gradient(A, Q0.expand(2, 7))
    torch.testing.assert_close(big(A, Q0.expand(2, 7), 1, 10)[0], A - 0.4 * g)
    zero = ProbeGuide(big.cost, dec, w=0.0)
    assert zero(A, Q0.expand(2, 7), 1, 10)[0] is A
    with pytest.raises(ValueError):
        ProbeGuide(big.cost, dec, w=0.4, grad_clip=0.0)
    with pytest.raises(ValueError, match="exceed"):
        probe_robot(robot, eef_threshold=0.04, d_safe=0.05)


def test_safety_filter_passes_safe_chunks_and_replaces_unsafe_ones(robot):
    filt = SafetyFilter(robot, BOX, margin=0.01)
    q_hit, _ = _sweep(1)
    safe_chunk = Q0 + torch.zeros(1, 16, 7, dtype=torch.float64)
    safe_chunk[..., 6] += torch.linspace(0, 0.3, 16, dtype=torch.float64)  # wrist roll, far from the box
    out, ok = filt.filter(safe_chunk, Q0[None], executed=0)
    assert bool(ok.all()) and torch.equal(out, safe_chunk)
    # after executing 8 steps, an unsafe chunk is replaced by the verified tail, then held
    q_now = safe_chunk[:, 7]
    bad = q_now[:, None] + (q_hit - Q0)
    out, ok = filt.filter(bad, q_now, executed=8)
    assert not bool(ok.any())
    assert torch.equal(out[:, :8], safe_chunk[:, 8:])
    assert torch.equal(out[:, 8:], safe_chunk[:, -1:].expand(1, 8, 7))
    # the tail is used up: the next unsafe chunk holds still
    q_now = out[:, 7]
    out, ok = filt.filter(q_now[:, None] + (q_hit - Q0), q_now, executed=16)
    assert torch.equal(out, q_now[:, None].expand(1, 16, 7))
    filt.reset()
    out, _ = filt.filter(bad, q_now, executed=8)
    assert torch.equal(out, q_now[:, None].expand(1, 16, 7))
    assert filt.is_safe(out, q_now).all()


def test_wrist_probes_sit_behind_the_tcp_around_its_axis(robot):
    probes = probe_robot(robot, wrist_back=0.10, wrist_offset=0.06)
    T = robot.ee_pose(Q0)
    local = (probes.sphere_centers(Q0) - T[:3, 3]) @ T[:3, :3]      # probe positions in the EE frame
    torch.testing.assert_close(local[0], torch.zeros(3, dtype=torch.float64), atol=1e-12, rtol=0)
    expect = torch.tensor([[0.06, 0, -0.1], [-0.06, 0, -0.1], [0, 0.06, -0.1], [0, -0.06, -0.1]], dtype=torch.float64)
    torch.testing.assert_close(local[1:], expect, atol=1e-12, rtol=0)
    # behind the TCP = toward the hand: closer to the flange than the TCP is
    flange = robot.link_pose(Q0, "panda_link8")[:3, 3]
    assert float((probes.sphere_centers(Q0)[1:] - flange).norm(dim=-1).max()) < float((T[:3, 3] - flange).norm())


def test_safety_filter_rows_are_independent_and_backups_only_run_from_their_start(robot):
    filt = SafetyFilter(robot, BOX, margin=0.01)
    q_hit, _ = _sweep(1)
    safe = Q0 + torch.zeros(1, 16, 7, dtype=torch.float64)
    safe[..., 6] += torch.linspace(0, 0.3, 16, dtype=torch.float64)
    chunks = torch.cat([safe, q_hit])                                  # row 0 safe, row 1 unsafe
    out, ok = filt.filter(chunks, Q0.expand(2, 7), executed=0)
    assert ok.tolist() == [True, False]
    assert torch.equal(out[0], safe[0]) and torch.equal(out[1], Q0.expand(16, 7))  # no plan yet: hold
    # row 0's robot followed its plan; row 1's was moved elsewhere: only row 0 may use its tail
    q_now = torch.stack([safe[0, 7], Q0 + 0.05])
    out, ok = filt.filter(q_now[:, None] + (q_hit - Q0), q_now, executed=8)
    assert not bool(ok.any())
    assert torch.equal(out[0, :8], safe[0, 8:]) and torch.equal(out[1], q_now[1].expand(16, 7))
    # a stale plan is not replayed from a different start (executed = 0: compared with the plan's start)
    filt.reset()
    filt.filter(safe, Q0[None], executed=0)
    out, _ = filt.filter(q_hit, (Q0 + 0.05)[None], executed=0)
    assert torch.equal(out[0], (Q0 + 0.05).expand(16, 7))
    with pytest.raises(ValueError, match="executed"):
        filt.filter(safe, Q0[None], executed=-1)
    with pytest.raises(ValueError, match="reset"):
        filt.filter(chunks, Q0.expand(2, 7), executed=8)


def test_safety_filter_verifies_the_clipped_chunk(robot):
    filt = SafetyFilter(robot, BOX, margin=0.01)
    beyond = Q0 + torch.zeros(1, 16, 7, dtype=torch.float64)
    beyond[..., 6] = torch.linspace(0.78, 4.0, 16, dtype=torch.float64)   # joint 7 past its limit (2.9)
    out, ok = filt.filter(beyond, Q0[None], executed=0)
    assert bool(ok.all()) and float(out[..., 6].max()) == pytest.approx(float(robot.upper_limits[6]))
