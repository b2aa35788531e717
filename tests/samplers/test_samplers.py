"""Samplers against diffusers' schedulers step for step, and guided against unguided twins."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.decoders import JointDelta, Normalizer
from nudge.samplers import DiffusionSchedule, ddim_sample, ddpm_sample, flow_sample
from nudge.world import Box, Union
from tests.conftest import READY, seeded

diffusers = pytest.importorskip("diffusers")

B, H, D = 3, 8, 7


class ToyDenoiser:
    """A fixed smooth nonlinear map of (x, t): enough to exercise every coefficient."""

    def __init__(self, seed=0, dtype=torch.float32):
        g = seeded(seed)
        self.W = (0.3 * torch.randn(D, D, generator=g)).to(dtype)
        self.b = (0.1 * torch.randn(H, D, generator=g)).to(dtype)

    def __call__(self, x, t, cond):
        tt = t.to(x.dtype).reshape(-1, 1, 1) / 100.0
        return torch.tanh(x @ self.W + self.b * (1 + tt)) + 0.05 * cond


def _noise(seed=1, dtype=torch.float32):
    return torch.randn(B, H, D, generator=seeded(seed), dtype=dtype)


def _diffusers_loop(sch, denoiser, noise, cond, K, gen=None, **step_kw):
    sch.set_timesteps(K)
    x = noise.clone()
    for t in sch.timesteps:
        out = denoiser(x, t.expand(B), cond)
        x = sch.step(out, t, x, generator=gen, **step_kw).prev_sample
    return x


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize("eta", [0.0, 0.7])
def test_ddim_matches_diffusers(prediction_type, eta):
    sch = diffusers.DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                                  prediction_type=prediction_type)
    den, noise = ToyDenoiser(), _noise()
    ref = _diffusers_loop(sch, den, noise, 0.5, 10, seeded(7), eta=eta)
    ours = ddim_sample(den, 0.5, num_steps=10, schedule=sch, eta=eta, noise=noise,
                       generator=seeded(7))
    torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("beta_schedule", ["squaredcos_cap_v2", "linear"])
def test_ddpm_matches_diffusers_and_own_schedule_matches_theirs(beta_schedule):
    kw = dict(num_train_timesteps=100, beta_schedule=beta_schedule, clip_sample=True, prediction_type="epsilon")
    sch = diffusers.DDPMScheduler(**kw)
    own = DiffusionSchedule.from_betas(100, beta_schedule=beta_schedule)
    torch.testing.assert_close(own.alphas_cumprod, sch.alphas_cumprod, rtol=0, atol=0)
    den, noise = ToyDenoiser(), _noise()
    ref = _diffusers_loop(sch, den, noise, 0.0, 100, seeded(3))
    ours = ddpm_sample(den, 0.0, num_steps=100, schedule=own, noise=noise, generator=seeded(3))
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-5)


def test_flow_matches_a_plain_euler_loop():
    den, noise = ToyDenoiser(), _noise()
    x, dt = noise.clone(), -0.1
    for i in range(10):
        x = x + dt * den(x, torch.full((B,), 1.0 + i * dt), 0.0)
    torch.testing.assert_close(flow_sample(den, 0.0, num_steps=10, noise=noise), x, rtol=0, atol=0)


@pytest.fixture(scope="module")
def guide_parts():
    return guide_setup()


def guide_setup():
    """Panda, a box at the ready pose's hand, a joint-delta decoder and batch joints."""
    robot = nudge.load_robot("panda")
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    dec = JointDelta(robot, normalizer=Normalizer.from_stats({"min": [-0.05] * 7, "max": [0.05] * 7}))
    q_t = torch.tensor(READY).expand(B, 7).contiguous()
    return cost, dec, q_t


SAMPLERS = {
    "ddim": lambda den, **kw: ddim_sample(den, 0.0, num_steps=10, **kw),
    "ddim_eta": lambda den, **kw: ddim_sample(den, 0.0, num_steps=10, eta=0.5, **kw),
    "ddpm": lambda den, **kw: ddpm_sample(den, 0.0, num_steps=20, **kw),
    "flow": lambda den, **kw: flow_sample(den, 0.0, num_steps=10, **kw),
}


@pytest.mark.parametrize("name", list(SAMPLERS))
def test_weight_zero_reproduces_the_unguided_twin_exactly(name, guide_parts):
    cost, dec, q_t = guide_parts
    run = SAMPLERS[name]
    den, noise = ToyDenoiser(), _noise()
    bare = run(den, noise=noise, generator=seeded(5))
    off = run(den, noise=noise, generator=seeded(5), q_t=q_t,
              guide=nudge.Guide(cost, dec, w=0.0))
    assert torch.equal(bare, off)
    on, trace = run(den, noise=noise, generator=seeded(5), q_t=q_t,
                    guide=nudge.Guide(cost, dec, w=0.05), return_trace=True)
    assert not torch.equal(bare, on)
    assert len(trace.A0_hat) == len(trace.x) and trace.steps[0] > trace.steps[-1] == 1
    assert any(c is not None and float(c.max()) > 0 for c in trace.cost)


@pytest.mark.parametrize("name", list(SAMPLERS))
def test_generator_makes_sampling_deterministic_and_inference_mode_works(name, guide_parts):
    cost, dec, q_t = guide_parts
    run = SAMPLERS[name]
    den = ToyDenoiser()
    guide = nudge.Guide(cost, dec, w=0.05)
    with torch.inference_mode():
        a = run(den, shape=(B, H, D), generator=seeded(9), q_t=q_t, guide=guide)
    b = run(den, shape=(B, H, D), generator=seeded(9), q_t=q_t, guide=guide)
    assert torch.equal(a, b)


def test_guided_flow_step_reencodes_the_nudged_estimate(guide_parts):
    cost, dec, q_t = guide_parts
    den, noise = ToyDenoiser(), _noise()
    guide = nudge.Guide(cost, dec, w=0.05)
    x1, trace = flow_sample(den, 0.0, q_t=q_t, guide=guide, num_steps=4, noise=noise, return_trace=True)
    # First step at t = 1 -> 0.75: x' = 0.75 x + 0.25 A0_tilde.
    torch.testing.assert_close(trace.x[0], 0.75 * noise + 0.25 * trace.A0_tilde[0])


def test_bad_arguments():
    den = ToyDenoiser()
    with pytest.raises(ValueError, match="noise must have shape"):
        ddim_sample(den, shape=(B, H, D), noise=torch.zeros(B, H, D + 1))
    with pytest.raises(ValueError, match="num_steps must be in"):
        ddim_sample(den, shape=(B, H, D), num_steps=500)
    with pytest.raises(ValueError, match="noise_at"):
        flow_sample(den, shape=(B, H, D), noise_at="half")
    with pytest.raises(ValueError, match="prediction_type"):
        DiffusionSchedule.from_betas(prediction_type="score")
    bad = torch.zeros(B, H, D)
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="noise contains"):
        flow_sample(den, noise=bad)


@pytest.mark.parametrize("name", ["ddim", "ddpm", "flow"])
@pytest.mark.parametrize("bad", ["wide", "short", "scalar", "list", "meta"])
def test_a_denoiser_returning_the_wrong_output_is_named(name, bad):
    sample = {"ddim": ddim_sample, "ddpm": ddpm_sample, "flow": flow_sample}[name]
    out = {"wide": lambda x: torch.zeros(x.shape[0], x.shape[1], x.shape[2] + 1),
           "short": lambda x: torch.zeros(x.shape[1], x.shape[2]),
           "scalar": lambda x: torch.zeros(()),
           "list": lambda x: x.tolist(),
           "meta": lambda x: x.to("meta")}[bad]
    with pytest.raises(ValueError, match=r"denoiser returned .* expected"):
        sample(lambda x, t, c: out(x), shape=(B, H, D), num_steps=2)

