"""The guided diffusers step: identity when off, and the same chunks as nudge's own samplers."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.integrations.diffusers import GuidedScheduler, guided_step
from nudge.samplers import ddim_sample, ddpm_sample
from tests.samplers.test_samplers import B, ToyDenoiser, _noise, guide_setup

diffusers = pytest.importorskip("diffusers")


@pytest.fixture(scope="module")
def guide_and_q():
    cost, dec, q_t = guide_setup()
    return nudge.Guide(cost, dec, w=0.05), nudge.Guide(cost, dec, w=0.0), q_t


def _loop(sched, den, noise, K, seed, **kw):
    sched.set_timesteps(K)
    x, g = noise.clone(), torch.Generator().manual_seed(seed)
    for t in sched.timesteps:
        x = sched.step(den(x, t.expand(B), 0.0), t, x, generator=g, **kw).prev_sample
    return x


@pytest.mark.parametrize("kind", ["ddim", "ddpm"])
def test_guided_scheduler_matches_nudge_samplers(kind, guide_and_q):
    guide, off, q_t = guide_and_q
    cls = diffusers.DDIMScheduler if kind == "ddim" else diffusers.DDPMScheduler
    sch = cls(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True)
    den, noise = ToyDenoiser(), _noise()
    K = 10 if kind == "ddim" else 20
    ours = (ddim_sample if kind == "ddim" else ddpm_sample)(
        den, 0.0, q_t, guide, K, schedule=sch, noise=noise, generator=torch.Generator().manual_seed(2))
    wrapped = GuidedScheduler(sch, guide, q_t)
    theirs = _loop(wrapped, den, noise, K, 2)
    torch.testing.assert_close(theirs, ours, rtol=1e-5, atol=1e-5)
    assert wrapped.last_info is not None and wrapped.num_inference_steps == K
    bare = _loop(sch, den, noise, K, 2)
    assert not torch.equal(theirs, bare)
    wrapped.guide = off
    assert torch.equal(_loop(wrapped, den, noise, K, 2), bare)
    wrapped.guide, wrapped.enabled = guide, False
    assert torch.equal(_loop(wrapped, den, noise, K, 2), bare)


def test_guided_step_errors(guide_and_q):
    guide, _, q_t = guide_and_q
    sch = diffusers.DDIMScheduler(num_train_timesteps=100)
    sch.set_timesteps(10)
    x = _noise()
    with pytest.raises(ValueError, match="not in scheduler.timesteps"):
        guided_step(sch, guide, x, 37, x, q_t)
    with pytest.raises(ValueError, match="has no q_t"):
        GuidedScheduler(sch, guide).step(x, sch.timesteps[0], x)
    with pytest.raises(ValueError, match="DDIMScheduler and DDPMScheduler"):
        GuidedScheduler(diffusers.EulerDiscreteScheduler(), guide)
