import numpy as np
"""Baselines (SPEC section 6) on the same cost / decoder pieces as the guide."""

import pytest
import torch

import nudge
from nudge.baselines import PostProjection, ProbeGuide, omniguide_style, probe_robot
from nudge.safety import SafetyFilter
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


def test_probes_follow_a_tool_frame(robot):
    """With ``Robot.with_tool`` the EE frame is the tool: the EEF probe sits at the tool point."""
    c, s = np.cos(0.4), np.sin(0.4)
    T_tool = np.array([[c, -s, 0, 0.01], [s, c, 0, -0.02], [0, 0, 1, 0.12], [0, 0, 0, 1.0]])
    tool = robot.with_tool("panda_hand", T_tool)
    probes = probe_robot(tool, wrist_back=0.10, wrist_offset=0.06)
    T = tool.ee_pose(Q0)
    torch.testing.assert_close(T, robot.link_pose(Q0, "panda_hand") @ torch.as_tensor(T_tool), atol=1e-12, rtol=0)
    local = (probes.sphere_centers(Q0) - T[:3, 3]) @ T[:3, :3]
    expect = torch.tensor([[0, 0, 0], [0.06, 0, -0.1], [-0.06, 0, -0.1], [0, 0.06, -0.1], [0, -0.06, -0.1]],
                          dtype=torch.float64)
    torch.testing.assert_close(local, expect, atol=1e-12, rtol=0)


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


# ---- the execution model, per-step checks, the prefix fallback, the relative margin, checkers
def test_execute_deltas_clips_each_step_and_then_the_limits(robot):
    from nudge.safety import execute_deltas

    lo, hi = robot.lower_limits, robot.upper_limits
    d = torch.zeros(1, 4, 7, dtype=torch.float64)
    d[..., 0] = torch.tensor([0.1, 0.5, -0.5, 0.0], dtype=torch.float64)
    m = torch.full((7,), 0.2, dtype=torch.float64)
    q = execute_deltas(Q0[None], d, lo, hi, m)
    torch.testing.assert_close(q[0, :, 0] - Q0[0], torch.tensor([0.1, 0.3, 0.1, 0.1], dtype=torch.float64))
    assert torch.equal(execute_deltas(Q0[None], d, lo, hi), Q0 + torch.cumsum(d, 1))  # no limit: the plan itself
    far = torch.full((1, 3, 7), 5.0, dtype=torch.float64)
    assert torch.equal(execute_deltas(Q0[None], far, lo, hi)[0, -1], hi)


def test_safety_filter_verifies_and_returns_the_velocity_limited_path(robot):
    filt = SafetyFilter(robot, BOX, margin=0.01, max_step=0.05)
    jump = Q0 + torch.zeros(1, 16, 7, dtype=torch.float64)
    jump[..., 6] += 0.4                                               # one 0.4 rad wrist jump, far from the box
    out, ok = filt.filter(jump, Q0[None], executed=0)
    assert bool(ok.all())
    # the commanded deltas are 0.4, then 0: the first step is clipped to 0.05 and not made up later
    torch.testing.assert_close(out[0, :, 6] - Q0[6], torch.full((16,), 0.05, dtype=torch.float64))
    with pytest.raises(ValueError, match="max_step"):
        SafetyFilter(robot, BOX, max_step=0.0)


def test_prefix_fallback_runs_the_verified_steps_then_holds(robot):
    q_hit, _ = _sweep(1)
    step_ok = SafetyFilter(robot, BOX, margin=0.01).step_safe(q_hit, Q0[None])[0]
    n_ok = int(torch.cumprod(step_ok.long(), 0).sum())
    assert 0 < n_ok < 16, "the sweep must enter the box part-way"
    out, ok = SafetyFilter(robot, BOX, margin=0.01, fallback="prefix").filter(q_hit, Q0[None], executed=0)
    assert not bool(ok.any())
    assert torch.equal(out[0, :n_ok], q_hit[0, :n_ok]) and torch.equal(out[0, n_ok:], q_hit[0, n_ok - 1].expand(16 - n_ok, 7))
    backup, _ = SafetyFilter(robot, BOX, margin=0.01).filter(q_hit, Q0[None], executed=0)
    assert torch.equal(backup[0], Q0.expand(16, 7))                  # the RAIL-style default holds still
    with pytest.raises(ValueError, match="fallback"):
        SafetyFilter(robot, BOX, fallback="stop")


def test_relative_margin_lets_a_robot_inside_the_margin_move_but_not_closer(robot):
    cost = nudge.CollisionCost(robot, BOX, d_safe=0.0)
    q_hit, _ = _sweep(1)
    clearance = cost.diagnostics(q_hit).min_clearance[0]
    i = int(torch.nonzero((clearance > 0.002) & (clearance < 0.01))[0])   # a pose inside the 1 cm margin, not touching
    q_now = q_hit[:, i]
    away = q_now[:, None] + torch.zeros(1, 16, 7, dtype=torch.float64)
    away[..., 0] -= torch.linspace(0.0, 0.3, 16, dtype=torch.float64)     # back out the way it came
    closer = q_hit[:, i:i + 1].expand(1, 16, 7).clone()
    closer[..., 0] += torch.linspace(0.0, 0.2, 16, dtype=torch.float64)   # on into the box
    absolute, relative = SafetyFilter(robot, BOX, margin=0.01), SafetyFilter(robot, BOX, margin=0.01, relative=True)
    assert not bool(absolute.is_safe(away, q_now).any())                  # frozen: even backing out fails
    assert bool(relative.is_safe(away, q_now).all())
    assert not bool(relative.is_safe(closer, q_now).any())
    with pytest.raises(ValueError, match="relative"):
        SafetyFilter(robot, checker=lambda q, q0: torch.ones(q.shape[0], dtype=torch.bool), relative=True)


def test_any_checker_can_verify(robot):
    calls = []

    def no_joint7_over(q_path, q_t):  # a stand-in ground truth: joint 7 must stay below 1.0 rad
        calls.append(q_path.shape)
        return (q_path[..., 6] < 1.0).all(-1)

    filt = SafetyFilter(robot, checker=no_joint7_over)
    ok_chunk = Q0 + torch.zeros(2, 16, 7, dtype=torch.float64)
    ok_chunk[1, :, 6] = torch.linspace(0.8, 1.4, 16, dtype=torch.float64)
    out, safe = filt.filter(ok_chunk, Q0.expand(2, 7), executed=0)
    assert safe.tolist() == [True, False] and calls and torch.equal(out[1], Q0.expand(16, 7))
    per_step = SafetyFilter(robot, checker=lambda q, q0: q[..., 6] < 1.0, fallback="prefix")
    out, safe = per_step.filter(ok_chunk, Q0.expand(2, 7), executed=0)
    n_ok = int((ok_chunk[1, :, 6] < 1.0).sum())
    assert torch.equal(out[1, :n_ok], ok_chunk[1, :n_ok])
    with pytest.raises(ValueError, match="exactly one"):
        SafetyFilter(robot)
    with pytest.raises(ValueError, match="bool tensor"):
        SafetyFilter(robot, checker=lambda q, q0: torch.ones(3)).is_safe(ok_chunk, Q0.expand(2, 7))
