"""Guided DDPM ancestral sampling, step for step as diffusers' ``DDPMScheduler`` (LeRobot's
Diffusion Policy default).

Convention as :mod:`nudge.samplers.ddim`; one step at timestep ``t`` with previous
timestep ``t'`` (the next inference timestep, ``-1`` after the last)::

    A0_tilde = clip(guide(clip(A0_hat)))
    mean     = sqrt(abar_t') beta_t / (1 - abar_t) A0_tilde + sqrt(alpha_t) (1 - abar_t') / (1 - abar_t) A^t
    A^{t'}   = mean + sigma_t z   (t > 0),  alpha_t = abar_t / abar_t',  beta_t = 1 - alpha_t,
    sigma_t^2 = (1 - abar_t') / (1 - abar_t) beta_t  ("fixed_small", clamped at 1e-20) or beta_t ("fixed_large")
"""

from __future__ import annotations

from typing import Any

import torch

from ._resolve import resolve_schedule
from .common import Trace, initial_noise
from .reencode import ddpm_coefficients, step_index
from .schedule import guided_estimate

__all__ = ["ddpm_sample"]


def ddpm_sample(denoiser, cond: Any = None, q_t: torch.Tensor | None = None, guide=None, num_steps: int = 100,
                *, schedule=None, shape: tuple[int, int, int] | None = None, noise: torch.Tensor | None = None,
                generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32,
                device: torch.device | str = "cpu", return_trace: bool = False):
    """Sample with (optionally guided) DDPM; arguments as :func:`nudge.samplers.ddim_sample`."""
    sched = resolve_schedule(schedule)
    x = initial_noise(shape, noise, generator, dtype, device)
    trace = Trace() if return_trace else None
    ts = sched.timesteps(num_steps)
    state = None  # the decoder's warm start, for this run only
    for i, t in enumerate(ts):
        k = step_index(i, num_steps)
        A0, _, out, state = guided_estimate(sched, denoiser, x, t, cond, guide, q_t, k, num_steps, trace, state)
        prev = ts[i + 1] if i + 1 < len(ts) else -1
        c = ddpm_coefficients(sched.alphas_cumprod[t], sched.abar(prev), sched.variance_type)
        x = c.c0 * A0 + c.c_x * x
        if t > 0:
            z = torch.randn(out.shape, generator=generator, dtype=out.dtype, device=out.device)
            x = x + c.var ** 0.5 * z
        if trace is not None:
            trace.timesteps.append(t)
            trace.x.append(x)
    return (x, trace) if return_trace else x
