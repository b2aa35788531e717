"""NUDGE + verifier (nudge.NudgeVerifier): the guided chunk, checked, with a fallback only where it fails."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.safety import SafetyFilter
from nudge.decoders import JointDelta
from nudge.samplers import flow_sample
from nudge.world import Box, Union

Q0 = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78], dtype=torch.float64)
BOX = Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))
H = 16


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda", spheres="arm_hand")


def _sweep_target(B):
    """Normalized joint-delta chunks (scale 0.1 rad) that swing joint 1 through the box."""
    A = torch.zeros(B, H, 7, dtype=torch.float64)
    A[..., 0] = 0.75  # 0.075 rad per step, 1.2 rad in all
    return A


def _denoiser(target):
    def v(x, t, cond):  # exact flow velocity of a point mass at target
        return (x - target) / t.double()[:, None, None].clamp_min(1e-6)
    return v


def test_guided_chunks_pass_and_only_failures_fall_back(robot):
    dec = JointDelta(robot, action_scale=0.1)
    cost = nudge.CollisionCost(robot, BOX, d_safe=0.03)
    guide = nudge.Guide(cost, dec, w=1e3, step_rule=nudge.GaussNewtonStep(gain=2.0, iters=3))
    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, BOX, margin=0.01))
    q_t = Q0.expand(2, 7).contiguous()
    target = _sweep_target(2)
    noise = torch.zeros_like(target)
    bare = flow_sample(_denoiser(target), None, q_t, None, 10, noise=noise)
    guided = flow_sample(_denoiser(target), None, q_t, nv.guide, 10, noise=noise)
    # unguided: the check refuses it and the robot holds; guided: it passes and runs as planned
    out_b, verdict_b = nv(bare, q_t)
    assert not bool(verdict_b.safe.any()) and torch.equal(out_b, Q0.expand(2, H, 7))
    out_g, verdict_g = nv(guided, q_t)
    assert bool(verdict_g.safe.all()) and not bool(verdict_g.fallback.any())
    assert torch.equal(out_g, dec(guided, q_t)[0]) and torch.equal(verdict_g.path, out_g)
    # mixed rows: the fallback only where the guided chunk fails
    mixed = torch.stack([guided[0], bare[1]])
    out, verdict = nv(mixed, q_t)
    assert verdict.safe.tolist() == [True, False]
    assert torch.equal(out[0], out_g[0]) and torch.equal(out[1], Q0.expand(H, 7))


def test_backup_is_explicit_state(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX, d_safe=0.03), dec, w=0.0)  # guidance off: failures stay
    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, BOX, margin=0.01))
    safe = torch.zeros(1, H, 7, dtype=torch.float64)
    safe[..., 6] = 0.1  # wrist roll, far from the box
    out1, v1 = nv(safe, Q0[None])
    assert bool(v1.safe.all())
    q_now = out1[:, 7]
    out2, v2 = nv(_sweep_target(1), q_now, executed=8, backup=v1.backup)
    assert not bool(v2.safe.any()) and torch.equal(out2[:, :8], out1[:, 8:])   # the verified tail
    out3, _ = nv(_sweep_target(1), q_now, executed=8)                             # no backup given: hold
    assert torch.equal(out3, q_now[:, None].expand(1, H, 7))
    again, _ = nv(_sweep_target(1), q_now, executed=8, backup=v1.backup)
    assert torch.equal(again, out2), "the result depends on the arguments only"


def test_world_agnostic_with_a_ground_truth_checker_and_velocity_limit(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, Union([]), d_safe=0.03), dec, w=1.0)  # an empty map
    checker = nudge.CollisionCost(robot, BOX, d_safe=0.0, substeps=2)

    def ground_truth(q_path, q_t):
        return checker(q_path, q_t)[0] <= 0

    nv = nudge.NudgeVerifier(guide, SafetyFilter(robot, checker=ground_truth, max_step=0.05))
    out, verdict = nv(_sweep_target(1), Q0[None])
    assert not bool(verdict.safe.any()) and torch.equal(out[0], Q0.expand(H, 7))
    assert float(verdict.path.diff(dim=1).abs().max()) <= 0.05 + 1e-12  # what was checked is the executed path


def test_bad_pieces_are_named(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX), dec, w=1.0)
    with pytest.raises(ValueError, match="SafetyFilter"):
        nudge.NudgeVerifier(guide, object())
    with pytest.raises(ValueError, match="nudge.Guide"):
        nudge.NudgeVerifier(object(), SafetyFilter(robot, BOX))
    ur5 = nudge.load_robot("ur5e")
    with pytest.raises(ValueError, match="joints"):
        nudge.NudgeVerifier(guide, SafetyFilter(ur5, BOX))


# ---- issue 23: the verifier fails closed; checker results; executed
def test_a_nan_path_is_never_safe_with_a_checker(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX), dec, w=0.0)
    anything_goes = SafetyFilter(robot, checker=lambda q, q0: torch.ones(q.shape[0], dtype=torch.bool))
    nv = nudge.NudgeVerifier(guide, anything_goes)
    q = Q0 + torch.zeros(2, H, 7, dtype=torch.float64)
    q[1, 3, 0] = float("nan")
    out, verdict = nv.verify_path(q, Q0.expand(2, 7))
    assert verdict.safe.tolist() == [True, False] and "non-finite" in verdict.reason
    assert bool(torch.isfinite(out).all()) and torch.equal(out[1], Q0.expand(H, 7))


def test_checker_none_per_step_results_and_executed_true(robot):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, BOX), dec, w=0.0)
    q = Q0 + torch.zeros(2, H, 7, dtype=torch.float64)
    q[1, :, 6] = torch.linspace(0.8, 1.4, H, dtype=torch.float64)
    with pytest.raises(TypeError, match="checker returned None: it must return a bool tensor"):
        nudge.NudgeVerifier(guide, SafetyFilter(robot, checker=lambda p, q0: None)).verify_path(q, Q0.expand(2, 7))
    per_step = nudge.NudgeVerifier(guide, SafetyFilter(robot, checker=lambda p, q0: p[..., 6] < 1.0))  # [B, H]
    out, verdict = per_step.verify_path(q, Q0.expand(2, 7))
    assert verdict.safe.tolist() == [True, False] and torch.equal(out[1], Q0.expand(H, 7))
    with pytest.raises(ValueError, match="executed must be an int"):
        per_step.verify_path(q, Q0.expand(2, 7), executed=True)


zmq = pytest.importorskip("zmq")


def _box_map(stamp=None):
    """The box as a live map: a voxel ESDF of points filling it."""
    from nudge.world import VoxelESDF

    axes = [torch.arange(c - h, c + h + 1e-9, 0.01, dtype=torch.float64) for c, h in zip(BOX_C, BOX_H)]
    pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return VoxelESDF.from_points(pts, (0.1, -0.5, 0.0), extent=(0.9, 1.0, 0.9), voxel_size=0.02, stamp=stamp)


BOX_C, BOX_H = (0.5, 0.0, 0.42), (0.05, 0.08, 0.05)


def _free_address() -> str:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{sock.getsockname()[1]}"


def _until(live, pred, publish=None, timeout=3.0):
    import time

    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if publish is not None:
            publish()
        s = live.refresh()
        if pred(s):
            return s
        time.sleep(0.01)
    raise AssertionError(f"condition not met within {timeout} s; last: {s.reason}")


def _live_verifier(robot, live):
    dec = JointDelta(robot, action_scale=0.1)
    guide = nudge.Guide(nudge.CollisionCost(robot, live, d_safe=0.03), dec, w=1.0)
    return nudge.NudgeVerifier(guide, SafetyFilter(robot, live, margin=0.01))


def test_the_verifier_fails_closed_when_its_live_map_is_gone(robot):
    import time

    from nudge.world.service import EsdfClient, EsdfServer, LiveWorld

    q_t = Q0[None]
    sweep, safe = _sweep_target(1), torch.zeros(1, H, 7, dtype=torch.float64)
    safe[..., 6] = 0.1
    # no server at all: refused, and the verdict says why; guidance still reads "no guidance"
    nobody = LiveWorld(EsdfClient(_free_address(), timeout_s=0.02))
    nobody.refresh()
    nv = _live_verifier(robot, nobody)
    out, verdict = nv(sweep, q_t)
    assert not bool(verdict.safe.any()) and torch.equal(out, Q0.expand(1, H, 7))
    assert verdict.reason.startswith("no map: ") and "no ESDF snapshot" in verdict.reason
    A = torch.rand(1, H, 7, dtype=torch.float64)
    assert nv.guide(A, q_t, step=1, num_steps=10)[1].reason == "empty world"
    # the live map beside a known table (a Union) or moved into the robot's frame (a Transform):
    # still refused (was: safe=True, the composite world reading as one that has its map)
    table = nudge.world.Box(center=(0.5, 0.0, -0.05), half_extents=(0.4, 0.4, 0.05))
    for world in (nudge.world.Union([nobody, table]), nudge.world.Transform(nobody, torch.eye(4)),
                  nudge.world.Union([table, nudge.world.Transform(nobody, torch.eye(4))])):
        out, verdict = _live_verifier(robot, world)(sweep, q_t)
        assert not bool(verdict.safe.any()) and "no ESDF snapshot" in verdict.reason, type(world).__name__
    nobody.client.close()
    # a real server with the box: the sweep is refused for its clearance, the safe chunk runs
    server = EsdfServer("tcp://127.0.0.1:*", "tcp://127.0.0.1:*", (0.1, -0.5, 0.0), extent=(0.9, 1.0, 0.9)).start()
    try:
        live = LiveWorld(EsdfClient(server.snapshots_address, timeout_s=0.02, max_age_s=0.3))
        _until(live, lambda s: s.ok, publish=lambda: server.publish(_box_map(time.time())))
        nv = _live_verifier(robot, live)
        assert not bool(nv(sweep, q_t)[1].safe.any()) and "clearance" in nv(sweep, q_t)[1].reason
        out, verdict = nv(safe, q_t)
        assert bool(verdict.safe.all()) and verdict.reason == ""
        # the loop stops refreshing: the pinned map ages past max_age_s and is refused
        time.sleep(0.35)
        out, verdict = nv(safe, q_t)
        assert not bool(verdict.safe.any()) and "stale" in verdict.reason and "pinned" in verdict.reason
        # a map stale on arrival (captured 10 s ago) is refused too
        _until(live, lambda s: "stale" in s.reason, publish=lambda: server.publish(_box_map(time.time() - 10)))
        assert "stale" in nv(safe, q_t)[1].reason and not bool(nv(safe, q_t)[1].safe.any())
        _until(live, lambda s: s.ok, publish=lambda: server.publish(_box_map(time.time())))
        assert bool(nv(safe, q_t)[1].safe.all())
    finally:
        server.stop()
    # the server went away: once the last map is older than max_age_s, every chunk is refused
    s = _until(live, lambda s: not s.ok)
    out, verdict = nv(safe, q_t)
    assert not bool(verdict.safe.any()) and verdict.reason == f"no map: {s.reason}" and "stale" in s.reason
    live.client.close()


def test_fuzz_the_verifier_with_a_live_world(robot):
    """Seeded: the server up, stale or down, then gone; random chunks, both fallbacks. A
    chunk through the box is never passed without a map, nor through its core with one."""
    import time

    from nudge.safety import SafetyCheck
    from nudge.world.service import EsdfClient, EsdfServer, LiveWorld

    core = SafetyCheck(robot, Box(center=BOX_C, half_extents=tuple(h - 0.02 for h in BOX_H)), margin=0.0)
    touches = SafetyCheck(robot, BOX, margin=0.0)
    gen = torch.Generator().manual_seed(23)
    dec = JointDelta(robot, action_scale=0.1)
    server = EsdfServer("tcp://127.0.0.1:*", "tcp://127.0.0.1:*", (0.1, -0.5, 0.0), extent=(0.9, 1.0, 0.9)).start()
    up = LiveWorld(EsdfClient(server.snapshots_address, timeout_s=0.02, max_age_s=0.5))
    down = LiveWorld(EsdfClient(_free_address(), timeout_s=0.0))
    seen = {"blind_through": 0, "passed_with_map": 0}
    running = True
    try:
        for i in range(30):
            state = "gone" if i >= 24 else ["up", "stale", "down"][int(torch.randint(3, (1,), generator=gen))]
            if i == 24:
                server.stop()
                running = False
            if state == "up":
                live = up
                _until(up, lambda s: s.ok, publish=lambda: server.publish(_box_map(time.time())))
            elif state == "stale":
                live = up
                _until(up, lambda s: "stale" in s.reason, publish=lambda: server.publish(_box_map(time.time() - 5)))
            elif state == "down":
                live = down
                live.refresh()
            else:
                live = up
                _until(up, lambda s: not s.ok)
            mode = ["backup", "prefix"][int(torch.randint(2, (1,), generator=gen))]
            nv = nudge.NudgeVerifier(nudge.Guide(nudge.CollisionCost(robot, live), dec, w=0.0),
                                     SafetyFilter(robot, live, margin=0.01, fallback=mode, relative=bool(i % 2)))
            A = 0.3 * torch.randn(3, H, 7, generator=gen, dtype=torch.float64)
            A[..., 0] += torch.rand(3, 1, generator=gen, dtype=torch.float64) * 2.0 - 0.5
            q_t = (Q0 + 0.05 * torch.randn(3, 7, generator=gen, dtype=torch.float64))
            out, verdict = nv(A, q_t)
            assert bool(torch.isfinite(out).all())
            through = ~touches.is_safe(verdict.path, q_t)
            if state == "up":
                assert bool(core.is_safe(verdict.path[verdict.safe], q_t[verdict.safe]).all()), f"round {i}"
                seen["passed_with_map"] += int(verdict.safe.sum())
            else:
                assert not bool(verdict.safe.any()) and verdict.reason.startswith("no map: "), f"round {i} ({state})"
                assert torch.equal(out, q_t[:, None].expand(3, H, 7))  # no backup yet: every row holds
                seen["blind_through"] += int(through.sum())
    finally:
        if running:
            server.stop()
        up.client.close()
        down.client.close()
    assert seen["blind_through"] > 0 and seen["passed_with_map"] > 0, seen
