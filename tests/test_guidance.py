"""The NUDGE guide: identity when off, descent when on, weights, schedules, kappa."""

from __future__ import annotations

import statistics

import pytest
import torch

import nudge
from nudge.decoders import JointDelta, Normalizer
from nudge.world import Box, Union
from tests.conftest import READY, cuda, seeded



@pytest.fixture(scope="module")
def setup():
    robot = nudge.load_robot("panda")
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    stats = {"min": [-0.05] * 7 + [0.0], "max": [0.05] * 7 + [1.0]}
    dec = JointDelta(robot, action_dim=8, normalizer=Normalizer.from_stats(stats, "min_max"))
    g = seeded(0)
    A = 0.5 * torch.randn(4, 16, 8, generator=g, dtype=torch.float64)
    q_t = torch.tensor(READY, dtype=torch.float64).expand(4, 7) + 0.2 * torch.randn(4, 7, generator=g,
                                                                                       dtype=torch.float64)
    return robot, cost, dec, A, q_t


def test_weight_zero_and_empty_world_return_the_input_itself(setup):
    robot, cost, dec, A, q_t = setup
    out, info = nudge.Guide(cost, dec, w=0.0)(A, q_t, step=5, num_steps=10)
    assert out is A and not info.active and info.reason == "weight 0"
    empty = nudge.Guide(nudge.CollisionCost(robot, Union([])), dec, w=10.0)
    out, info = empty(A, q_t, step=5, num_steps=10)
    assert out is A and info.reason == "empty world"


def test_small_weight_lowers_the_cost(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1e-3)
    out, info = guide(A, q_t, step=1, num_steps=10)
    hit = info.cost_before > 0
    assert hit.sum() >= 2, "fixture must put chunks in contact"
    after = guide.evaluate(out, q_t)
    assert (after.cost[hit] < info.cost_before[hit]).all()
    torch.testing.assert_close(after.cost[~hit], info.cost_before[~hit])
    assert torch.equal(out[~hit], A[~hit]), "chunks without contact are untouched"
    q, _ = dec(out, q_t)
    torch.testing.assert_close(after.min_clearance, cost.diagnostics(q).min_clearance.amin(-1))
    assert (after.min_clearance[~hit] >= cost.d_safe).all() and (after.min_clearance[hit] < cost.d_safe).all()


def test_rho_and_w_agree_through_the_mapping(setup):
    _, cost, dec, A, q_t = setup
    kappa, rho = 37.5, 0.07
    w = rho / (kappa * (1 - rho))
    a, _ = nudge.Guide(cost, dec, rho=rho, kappa=kappa)(A, q_t, 2, 10)
    b, _ = nudge.Guide(cost, dec, w=w)(A, q_t, 2, 10)
    assert torch.equal(a, b)
    assert nudge.w_to_rho(nudge.rho_to_w(rho, kappa), kappa) == pytest.approx(rho)
    with pytest.raises(ValueError, match="rho must be in"):
        nudge.Guide(cost, dec, rho=1.0, kappa=kappa)
    with pytest.raises(ValueError, match="needs kappa"):
        nudge.Guide(cost, dec, rho=0.1)
    with pytest.raises(ValueError, match="exactly one"):
        nudge.Guide(cost, dec, w=1.0, rho=0.1, kappa=1.0)


def test_schedules(setup):
    _, cost, dec, A, q_t = setup
    last2 = nudge.Guide(cost, dec, w=1e-3, schedule=("last", 2))
    assert [last2.weight(k, 10) for k in range(10, 0, -1)] == [0.0] * 8 + [1e-3] * 2
    assert last2(A, q_t, 3, 10)[0] is A
    assert last2(A, q_t, 2, 10)[1].active
    per_step = nudge.Guide(cost, dec, w=[0.0, 1e-3, 2e-3])
    assert [per_step.weight(k, 3) for k in (3, 2, 1)] == [0.0, 1e-3, 2e-3]
    with pytest.raises(ValueError, match="3 entries but the sampler runs 10"):
        per_step.weight(1, 10)
    with pytest.raises(ValueError, match="step must be"):
        last2.weight(0, 10)
    with pytest.raises(ValueError, match="schedule"):
        nudge.Guide(cost, dec, w=1.0, schedule="first")


def test_clip_to_bounds(setup):
    _, cost, dec, A, q_t = setup
    out, _ = nudge.Guide(cost, dec, w=10.0, clip=(-1.0, 1.0))(A * 3, q_t, 1, 10)
    free, _ = nudge.Guide(cost, dec, w=10.0)(A * 3, q_t, 1, 10)
    assert (free.abs() > 1.0).any(), "the unclipped step must leave the bounds for this test to mean anything"
    assert torch.equal(out, free.clamp(-1.0, 1.0))


def test_inference_mode_float32(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1e-3)
    with torch.inference_mode():
        out32, info = guide(A.float(), q_t.float(), 1, 10)
    out64, _ = guide(A, q_t, 1, 10)
    assert out32.dtype == torch.float32
    torch.testing.assert_close(out32.double(), out64, atol=1e-4, rtol=1e-4)


@cuda
def test_cuda(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1e-3)
    out, _ = guide(A.cuda(), q_t.cuda(), 1, 10)
    torch.testing.assert_close(out.cpu(), guide(A, q_t, 1, 10)[0])


def test_bad_input(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1e-3)
    bad = A.clone()
    bad[1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match="A0_hat contains"):
        guide(bad, q_t, 1, 10)
    with pytest.raises(ValueError, match="q_t must have shape"):
        guide(A, q_t[:2], 1, 10)
    with pytest.raises(ValueError, match="must match A0_hat"):
        guide(A, q_t.float(), 1, 10)


def test_off_schedule_steps_do_not_read_the_chunk(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1e-3, schedule=("last", 2))
    bad = A.clone()
    bad[0, 0, 0] = float("nan")
    out, info = guide(bad, q_t, 5, 10)  # off the schedule: the identity, no check, no host sync
    assert out is bad and not info.active and info.reason == "weight 0"
    with pytest.raises(ValueError, match="A0_hat contains"):
        guide(bad, q_t, 2, 10)  # on the schedule the chunk is checked before any guidance


@pytest.mark.parametrize("step", [None, pytest.param(nudge.GaussNewtonStep(gain=2.0, trust_region=0.5, iters=2),
                                                     marks=pytest.mark.slow)], ids=["paper", "gauss-newton"])
def test_a_fresh_guide_compiles_first_under_inference_mode(step):
    # Nothing evaluated eagerly before compiling: every constant cache must already exist.
    robot = nudge.load_robot("panda")
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    guide = nudge.Guide(nudge.CollisionCost(robot, world, d_safe=0.03), JointDelta(robot, action_scale=0.05), w=1.0,
                        step_rule=step)
    step = torch.compile(lambda a, q: guide(a, q, 1, 10)[0], dynamic=False)
    g = seeded(1)
    A = torch.randn(2, 16, 7, generator=g)
    q_t = torch.tensor(READY).expand(2, 7).contiguous()
    with torch.inference_mode():
        compiled = step(A, q_t)
        eager = guide(A, q_t, 1, 10)[0]
    torch.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-6)
    assert not torch.equal(eager, A)  # the chunk was actually nudged


def test_calibrate_kappa_is_the_median_nonzero_linf_norm(setup, tmp_path):
    _, cost, dec, A, q_t = setup
    cal = nudge.calibrate_kappa(cost, dec, A, q_t, meta={"seed": 0})
    _, grad = nudge.Guide(cost, dec, w=1.0).gradient(A, q_t)
    norms = grad.reshape(4, -1).abs().amax(-1)
    assert cal.kappa == pytest.approx(statistics.median(norms[norms > 0].tolist()), rel=1e-12)
    assert cal.n_chunks == 4 and cal.n_nonzero == int((norms > 0).sum())
    # an even count: the mean of the two middle values, not torch.median's lower one
    hit = torch.nonzero(norms > 0).flatten()[:2]
    assert len(hit) == 2 and float(norms[hit[0]]) != float(norms[hit[1]])
    two = nudge.calibrate_kappa(cost, dec, A[hit], q_t[hit])
    assert two.kappa == pytest.approx(float(norms[hit].mean()), rel=1e-12) and two.n_nonzero == 2
    assert two.kappa != pytest.approx(float(norms[hit].median()), rel=1e-9)
    cal.save(tmp_path / "kappa.json")
    assert nudge.KappaCalibration.load(tmp_path / "kappa.json") == cal
    free = nudge.CollisionCost(cost.robot, Box(center=(5.0, 5.0, 5.0), half_extents=(0.1, 0.1, 0.1)))
    with pytest.raises(ValueError, match="no calibration chunk"):
        nudge.calibrate_kappa(free, dec, A, q_t)
    assert nudge.Guide(cost, dec, rho=0.05, kappa=cal).kappa == cal.kappa


def test_calibrate_kappa_pairs_each_chunk_with_its_own_world(setup):
    """A map per replan: chunk i is scored in worlds[i] alone. Reference in float64: the
    median of the l_inf norms computed chunk by chunk, each in its own world."""
    robot, cost, dec, A, q_t = setup
    A, q_t = A.double(), q_t.double()
    near = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    far = Box(center=(5.0, 5.0, 5.0), half_extents=(0.1, 0.1, 0.1))
    other = Union([Box(center=(0.40, 0.05, 0.50), half_extents=(0.08, 0.08, 0.05))])
    worlds = [near, far, other, near]
    ref = []
    for i, w in enumerate(worlds):
        c = nudge.CollisionCost(robot, w, d_safe=cost.d_safe)
        _, g = nudge.Guide(c, dec, w=1.0).gradient(A[i:i + 1], q_t[i:i + 1])
        ref.append(float(g.abs().max()))
    nz = [v for v in ref if v > 0]
    assert ref[1] == 0.0 and len(nz) >= 2, "fixture: the far world scores nothing, the others something"
    cal = nudge.calibrate_kappa(cost, dec, A, q_t, worlds=worlds, meta={"maps": "per replan"})
    assert cal.kappa == pytest.approx(statistics.median(nz), rel=1e-12)
    assert (cal.n_chunks, cal.n_nonzero, cal.d_safe) == (4, len(nz), cost.d_safe)
    torch.testing.assert_close(nudge.gradient_norms(cost, dec, A, q_t, worlds=worlds),
                               torch.tensor(ref, dtype=torch.float64), rtol=1e-12, atol=0.0)
    # not the same as scoring every chunk in every world
    assert nudge.gradient_norms([nudge.CollisionCost(robot, w, d_safe=cost.d_safe) for w in worlds], dec, A,
                                q_t).shape == (16,)
    # norms from several processes pool into one value
    parts = [nudge.gradient_norms(cost, dec, A[s], q_t[s], worlds=worlds[s]) for s in (slice(0, 2), slice(2, 4))]
    pooled = nudge.KappaCalibration.from_norms(torch.cat(parts), cost.d_safe)
    assert pooled.kappa == cal.kappa
    with pytest.raises(ValueError, match="one SDF per chunk"):
        nudge.calibrate_kappa(cost, dec, A, q_t, worlds=worlds[:3])
    with pytest.raises(ValueError, match="one CollisionCost"):
        nudge.calibrate_kappa([cost, cost], dec, A, q_t, worlds=worlds)
    with pytest.raises(ValueError, match="no calibration chunk"):
        nudge.calibrate_kappa(cost, dec, A, q_t, worlds=[far] * 4)


# ------------------------------------------------------------------ bad input (issue 13)
@pytest.mark.parametrize("kw, match", [
    (dict(w=float("inf")), "w"), (dict(w=float("nan")), "w"), (dict(w=1e39), "float32"),
    (dict(w=[1.0, float("inf")]), "w"), (dict(rho=0.5, kappa=float("inf")), "kappa"),
    (dict(rho=0.5, kappa=float("nan")), "kappa"), (dict(rho=0.5, kappa=0.0), "kappa"),
    (dict(rho=0.5, kappa=1e39), "kappa"), (dict(rho=1 - 1e-12, kappa=1e-30), "float32"),
    (dict(rho=float("nan"), kappa=1.0), "rho"),
], ids=["w-inf", "w-nan", "w-1e39", "w-list-inf", "kappa-inf", "kappa-nan", "kappa-0", "kappa-1e39",
        "rho-overflow", "rho-nan"])
def test_weights_must_be_finite_and_representable(setup, kw, match):
    _, cost, dec, _, _ = setup
    with pytest.raises(ValueError, match=match):
        nudge.Guide(cost, dec, **kw)


def test_half_precision_chunks_are_named_at_the_boundary(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1.0)
    for dtype in (torch.float16, torch.bfloat16):
        with pytest.raises(ValueError, match=rf"A0_hat.*{str(dtype).split('.')[1]}.*float32 or float64"):
            guide(A.to(dtype), q_t.to(dtype), step=1, num_steps=1)


def test_device_mismatch_is_reported_before_any_value_check(setup):
    _, cost, dec, A, q_t = setup
    guide = nudge.Guide(cost, dec, w=1.0)
    with pytest.raises(ValueError, match="device"):
        guide(A, q_t.to("meta"), step=1, num_steps=1)
    with pytest.raises(ValueError, match="device"):
        guide(A.to("meta"), q_t, step=1, num_steps=1)


def _all_decoders(robot):
    from nudge.decoders import EEFDelta, EEFPose, JointPose
    return [JointPose(robot), JointDelta(robot), EEFPose(robot), EEFPose(robot, rotation="rot6d"),
            EEFDelta(robot), EEFDelta(robot, frame="ee")]


@pytest.mark.parametrize("B, H", [(0, 16), (2, 0), (0, 0)])
def test_empty_batch_or_chunk_is_the_identity(setup, B, H):
    robot, cost, _, _, _ = setup
    for dec in _all_decoders(robot):
        A = torch.zeros(B, H, dec.action_dim)
        q_t = torch.tensor(READY).expand(B, 7)
        out, info = nudge.Guide(cost, dec, w=1.0)(A, q_t, step=1, num_steps=1)
        assert out is A and not info.active and "empty" in info.reason
        q, ctx = dec(A, q_t)
        assert q.shape == (B, H, 7)
        assert dec.pullback(ctx, torch.zeros(B, H, 7)).shape == (B, H, dec.action_dim)
        value, grad = cost(q, q_t)
        assert value.shape == (B,) and grad.shape == (B, H, 7)
        ev = nudge.Guide(cost, dec, w=1.0).evaluate(A, q_t)
        assert ev.cost.shape == (B,)


def test_a_chunk_whose_sum_overflows_is_named(setup):
    robot, cost, _, _, _ = setup
    A = torch.full((1, 16, 7), 3e38)  # finite entries; JointDelta's cumulative sum would be inf
    with pytest.raises(ValueError, match="A0_hat holds values so large"):
        nudge.Guide(cost, JointDelta(robot), w=1.0)(A, torch.tensor([READY]), step=1, num_steps=1)
