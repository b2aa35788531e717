"""No hidden state (ARCHITECTURE habit 14): a guided run depends on its arguments only.

For every decoder and every sampler: a traced run returns exactly what an untraced one
does, and two runs in a row from the same inputs are bit-identical. The EEF decoders'
IK warm start is explicit state, threaded through one run, never kept on the decoder.
Also: the guided step's host synchronisations, counted; the segment from ``q_t`` to the
chunk's first step under sub-steps; the public hooks a user's decoder and the baselines
use.
"""

from __future__ import annotations

import copy

import pytest
import torch

import nudge
from nudge import rotations
from nudge.decoders import EEFDelta, EEFPose, JointDelta, JointPose, Normalizer
from nudge.samplers import ddim_sample, ddpm_sample, flow_sample
from nudge.world import Box, Union
from tests._syncs import CountSyncs
from tests.conftest import READY, seeded

diffusers = pytest.importorskip("diffusers")

B, H, K = 2, 8, 6


@pytest.fixture(scope="module")
def scene():
    robot = nudge.load_robot("panda")
    world = Union([Box(center=(0.56, 0.0, 0.41), half_extents=(0.03, 0.08, 0.06))])  # in the hand's way along +x
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    g = seeded(0)
    q_t = torch.tensor(READY).expand(B, 7) + 0.02 * torch.randn(B, 7, generator=g)
    return robot, cost, q_t


def _decoder_and_target(robot, kind, q_t):
    """A decoder and a clean chunk ``[B, H, d]`` (normalized) that drives the hand into the box."""
    steps = torch.arange(1, H + 1, dtype=torch.float32)[:, None]  # [H, 1]
    if kind == "joint_pose":
        q_path = q_t[:, None, :] + 0.0  # hold the posture: the hand sits at the box's face
        return JointPose(robot, action_scale=1.0), q_path / 2.0 * 2.0
    if kind == "joint_delta":
        dq = torch.zeros(B, H, 7)
        dq[..., 1] = 0.02  # shoulder forward: the hand moves toward +x and down
        return JointDelta(robot, action_scale=0.05), dq / 0.05
    T_t = robot.ee_pose(q_t)
    if kind == "eef_pose":
        p = T_t[:, None, :3, 3] + 0.015 * steps * torch.tensor([1.0, 0.0, 0.0])
        quat = rotations.matrix_to_quaternion(T_t[:, :3, :3])[:, None].expand(B, H, 4)
        phys = torch.cat([p, quat], dim=-1)
        lo, hi = phys.amin((0, 1)) - 0.5, phys.amax((0, 1)) + 0.5
        norm = Normalizer.from_stats({"min": lo.tolist(), "max": hi.tolist()}, "min_max")
        return EEFPose(robot, rotation="quaternion", normalizer=norm), norm.normalize(phys)
    frame = kind.split("_")[-1]
    d = torch.zeros(B, H, 6)
    d[..., 0] = 0.3 if frame == "base" else 0.0  # +x in the base frame: 1.5 cm a step
    d[..., 2] = 0.0 if frame == "base" else -0.3  # the TCP points down: -z of the EE frame is +z of the base
    d[..., 1] = 0.05
    return EEFDelta(robot, frame=frame, action_scale=(0.05, 0.05, 0.05, 0.5, 0.5, 0.5)), d


class TowardTarget:
    """A denoiser whose clean estimate tends to a fixed chunk (the policy's 'intent')."""

    def __init__(self, target: torch.Tensor, kind: str):
        self.target, self.kind = target, kind

    def __call__(self, x, t, cond):
        if self.kind == "flow":  # velocity v with x - t v = 0.8 target + 0.2 x
            tt = t.to(x.dtype).reshape(-1, 1, 1)
            return (x - (0.8 * self.target + 0.2 * x)) / tt.clamp_min(1e-3)
        return 0.8 * self.target + 0.2 * x  # prediction_type="sample"


def _run(sampler, decoder, target, cost, q_t, trace: bool):
    guide = nudge.Guide(cost, decoder, w=0.05)
    noise = torch.randn(B, H, target.shape[-1], generator=seeded(3))
    if sampler == "flow":
        return flow_sample(TowardTarget(target, "flow"), None, q_t, guide, K, noise=noise, return_trace=trace)
    sched = diffusers.DDIMScheduler(num_train_timesteps=100, prediction_type="sample", clip_sample=False)
    if sampler in ("ddim", "ddpm"):
        fn = ddim_sample if sampler == "ddim" else ddpm_sample
        if sampler == "ddpm":
            sched = diffusers.DDPMScheduler(num_train_timesteps=100, prediction_type="sample", clip_sample=False)
        return fn(TowardTarget(target, "diffusion"), None, q_t, guide, K, schedule=sched, noise=noise,
                  generator=seeded(4), return_trace=trace)
    from nudge.integrations.diffusers import GuidedScheduler

    guided = GuidedScheduler(sched, guide, q_t)
    guided.set_timesteps(K)
    x, den = noise.clone(), TowardTarget(target, "diffusion")
    for t in guided.timesteps:
        x = guided.step(den(x, t.expand(B), None), t, x).prev_sample
    return (x, guided.infos) if trace else x


DECODERS = ["joint_pose", "joint_delta", "eef_pose", "eef_delta_base", "eef_delta_ee"]
SAMPLERS = ["ddim", "ddpm", "flow", "diffusers"]


@pytest.mark.parametrize("sampler", SAMPLERS)
@pytest.mark.parametrize("kind", DECODERS)
def test_traced_and_repeated_runs_are_bit_identical(scene, kind, sampler):
    robot, cost, q_t = scene
    decoder, target = _decoder_and_target(robot, kind, q_t)
    before = copy.deepcopy(vars(decoder))
    plain = _run(sampler, decoder, target, cost, q_t, trace=False)
    traced, trace = _run(sampler, decoder, target, cost, q_t, trace=True)
    again = _run(sampler, decoder, target, cost, q_t, trace=False)
    costs = trace.cost if sampler != "diffusers" else [i.cost_before for i in trace]
    assert any(c is not None and bool((c > 0).any()) for c in costs), "guidance must act in this scene"
    assert torch.equal(plain, traced), "asking for a trace changed the result"
    assert torch.equal(plain, again), "a second run from the same inputs differs"
    assert vars(decoder).keys() == before.keys(), "the decoder grew state during a run"


def test_eef_warm_start_is_explicit_state(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "eef_delta_base", q_t)
    guide = nudge.Guide(cost, decoder, w=0.05)
    out1, info1 = guide(A, q_t, 3, K)
    assert isinstance(info1.state, torch.Tensor) and info1.state.shape == (B, H, 7)
    # the same call again is the same: nothing was kept
    out1b, info1b = guide(A, q_t, 3, K)
    assert torch.equal(out1, out1b) and torch.equal(info1.state, info1b.state)
    # the state goes in explicitly, and the cold start differs from a warm one seeded elsewhere
    q_far = info1.state + 0.3
    out_far, _ = guide(A, q_t, 2, K, state=q_far)
    out_cold, _ = guide(A, q_t, 2, K)
    out_cold_again, _ = guide(A, q_t, 2, K, state=None)
    assert torch.equal(out_cold, out_cold_again)
    assert not torch.equal(out_far, out_cold), "the state must seed the IK"
    # off-schedule steps pass the state through untouched
    last1 = nudge.Guide(cost, decoder, w=0.05, schedule=("last", 1))
    _, info_off = last1(A, q_t, 4, K, state=info1.state)
    assert not info_off.active and info_off.state is info1.state
    # without warm starts there is no state
    cold = EEFDelta(robot, action_scale=decoder.action_scale, reuse_solution=False)
    assert nudge.Guide(cost, cold, w=0.05)(A, q_t, 3, K)[1].state is None


def test_guide_info_is_frozen(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "joint_delta", q_t)
    _, info = nudge.Guide(cost, decoder, w=0.05)(A, q_t, 1, K)
    with pytest.raises(AttributeError):
        info.cost_before = None
    assert not any(isinstance(v, nudge.Guide) for v in vars(info).values())


@pytest.mark.parametrize("kind, expected", [("joint_delta", 1), ("joint_pose", 1), ("eef_delta_base", 3),
                                            ("eef_pose", 3)])
def test_host_syncs_per_guided_step(scene, kind, expected):
    """The design's syncs: one finiteness check of the chunk and q_t together at the
    boundary; for IK, one early-exit test per solver iteration and one repair test.
    Here the EEF chunk holds still, so IK converges at its seed (one loop test)."""
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, kind, q_t)
    if kind.startswith("eef_delta"):
        A = torch.zeros_like(A)  # the targets are the current pose: IK converges at once
    elif kind == "eef_pose":
        A = decoder.normalizer.normalize(torch.cat([robot.ee_pose(q_t)[:, None, :3, 3].expand(B, H, 3),
                                                    rotations.matrix_to_quaternion(robot.ee_pose(q_t)[:, None, :3, :3])
                                                    .expand(B, H, 4)], -1))
    guide = nudge.Guide(cost, decoder, w=0.05)
    with torch.inference_mode():
        guide(A, q_t, 1, K)  # warm the constant caches
        with CountSyncs() as c:
            out, info = guide(A, q_t, 1, K)
    assert info.active and bool((info.cost_before > 0).any())
    assert c.count == expected, c.ops


def test_eef_syncs_grow_only_with_ik_iterations(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "eef_delta_base", q_t)
    guide = nudge.Guide(cost, decoder, w=0.05)
    with torch.inference_mode():
        with CountSyncs() as c:
            _, info = guide(A, q_t, 1, K)
        q, ctx = decoder(A, q_t)
    loop_tests = int(ctx.ik.iterations.max()) + 1  # one per iteration until all converged
    assert bool(ctx.ik.converged.all())
    assert c.count == 1 + loop_tests + 1, c.ops


def test_substeps_check_the_segment_from_q_t(scene):
    """With sub-steps, the motion q_t -> q_1 is checked too: a box that only the first
    segment sweeps through gives cost and a gradient on the first action."""
    robot, _, _ = scene
    q0 = torch.tensor([READY], dtype=torch.float64)
    dq = torch.zeros(1, 3, 7, dtype=torch.float64)
    dq[0, 0, 0] = 0.8  # the first action swings the base joint by 0.8 rad; then hold
    q_path = q0[:, None] + dq.cumsum(1)
    # a small box on the TCP's arc halfway through the swing, clear of both end postures
    mid = robot.ee_pose(q0 + torch.tensor([[0.4, 0, 0, 0, 0, 0, 0]], dtype=torch.float64))[0, :3, 3]
    world = Union([Box(center=tuple(mid.tolist()), half_extents=(0.02, 0.02, 0.02))])
    plain = nudge.CollisionCost(robot, world, d_safe=0.0)
    swept = nudge.CollisionCost(robot, world, d_safe=0.0, substeps=4)
    assert float(plain(q_path)[0]) == 0.0 and float(swept(q_path)[0]) == 0.0, "end postures are clear"
    assert float(swept(q_path, q0)[0]) > 0.0, "the segment from q_t sweeps through the box"
    dec = JointDelta(robot)
    _, info = nudge.Guide(swept, dec, w=1.0)(dq, q0, 1, 10)
    assert info.active and float(info.cost_before) > 0 and float(info.grad[0, 0].abs().max()) > 0
    _, info0 = nudge.Guide(plain, dec, w=1.0)(dq, q0, 1, 10)
    assert float(info0.cost_before) == 0.0


class MinimalDecoder:
    """A user's own decoder, not an ActionDecoder: joint targets ``q = A`` (the protocol only)."""

    def __init__(self, robot):
        self.robot, self.action_dim = robot, robot.n_q
        self.checked = 0

    def check(self, A, q_t, state=None):
        self.checked += 1
        return A, q_t

    def decode_unchecked(self, A, q_t, state=None):
        return A, None

    def __call__(self, A, q_t, state=None):
        return self.decode_unchecked(*self.check(A, q_t, state), state)

    def pullback(self, ctx, grad_q):
        return grad_q

    def next_state(self, ctx):
        return None


def test_a_users_decoder_gets_the_fast_path(scene):
    robot, cost, q_t = scene
    mine = MinimalDecoder(robot)
    ref = JointPose(robot)
    A = q_t[:, None].expand(B, H, 7).clone()
    a, info_a = nudge.Guide(cost, mine, w=0.05)(A, q_t, 1, K)
    b, info_b = nudge.Guide(cost, ref, w=0.05)(A, q_t, 1, K)
    assert mine.checked == 1, "the guide checks once at its boundary"
    assert torch.equal(a, b) and info_a.active
    assert isinstance(mine, nudge.decoders.Decoder)
    with pytest.raises(ValueError, match="does not implement the nudge.decoders.Decoder protocol"):
        nudge.Guide(cost, object.__new__(type("Bare", (), {"robot": robot, "action_dim": 7})), w=1.0)


def test_step_direction_is_the_public_hook(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "joint_delta", q_t)

    class Halved(nudge.Guide):
        def step_direction(self, grad_A):
            return 0.5 * grad_A

    a, info = Halved(cost, decoder, w=0.1)(A, q_t, 1, K)
    b, _ = nudge.Guide(cost, decoder, w=0.05)(A, q_t, 1, K)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    assert torch.equal(A - 0.1 * (0.5 * info.grad), a)


def test_guided_scheduler_takes_q_t_as_an_argument(scene):
    from nudge.integrations.diffusers import GuidedScheduler

    robot, cost, q_t = scene
    decoder, _ = _decoder_and_target(robot, "joint_delta", q_t)
    guided = GuidedScheduler(diffusers.DDIMScheduler(num_train_timesteps=100), nudge.Guide(cost, decoder, w=0.05),
                             q_t)
    with pytest.raises(AttributeError, match="q_t is an argument"):
        guided.q_t = q_t
    nxt = guided.with_q_t(q_t + 0.1)
    assert nxt.inner is guided.inner and torch.equal(nxt.q_t, q_t + 0.1) and torch.equal(guided.q_t, q_t)


@pytest.mark.parametrize("kind", ["joint_delta", "eef_delta_base"])
def test_a_guide_pickles_for_worker_processes(scene, kind):
    import pickle

    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, kind, q_t)
    guide = nudge.Guide(nudge.CollisionCost(robot, cost.world, d_safe=0.03, substeps=2), decoder, w=0.05)
    out, info = guide(A, q_t, 1, K)
    copy_out, copy_info = pickle.loads(pickle.dumps(guide))(A, q_t, 1, K)
    assert info.active and torch.equal(out, copy_out)


def test_a_bad_state_is_rejected_at_the_boundary(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "eef_delta_base", q_t)
    guide = nudge.Guide(cost, decoder, w=0.05)
    _, info = guide(A, q_t, 3, K)
    bad = info.state.clone()
    bad[0, 2, 3] = float("nan")
    with pytest.raises(ValueError, match="state contains"):
        guide(A, q_t, 2, K, state=bad)
    with pytest.raises(ValueError, match="state must be the previous step's IK solution"):
        guide(A, q_t, 2, K, state=info.state[:, :3])
    with pytest.raises(ValueError, match="state must be the previous step's IK solution"):
        guide(A, q_t, 2, K, state="warm")
    with pytest.raises(ValueError, match="must match A0_hat"):
        guide(A, q_t, 2, K, state=info.state.double())
    joint, Aj = _decoder_and_target(robot, "joint_delta", q_t)
    with pytest.raises(ValueError, match="keeps no warm start"):
        nudge.Guide(cost, joint, w=0.05)(Aj, q_t, 2, K, state=info.state)


@pytest.mark.slow  # compiling the IK loop; the joint-space guide's compile test is in the fast loop
def test_a_fresh_eef_guide_compiles_under_inference_mode(scene):
    robot, cost, q_t = scene
    decoder, A = _decoder_and_target(robot, "eef_delta_base", q_t)
    guide = nudge.Guide(cost, decoder, w=0.05)
    torch._dynamo.reset()
    step = torch.compile(lambda a, q: guide(a, q, 1, K)[0], dynamic=False)
    with torch.inference_mode():
        eager = guide(A, q_t, 1, K)[0]
        compiled = step(A, q_t)
    torch.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-6)
    assert not torch.equal(eager, A)
