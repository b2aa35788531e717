"""Guided DDIM (Song et al. 2021), step for step as diffusers' ``DDIMScheduler``.

Convention: DDPM-trained model, denoising step ``k = K .. 1`` at scheduler timestep
``t_k`` (``set_timesteps(K)``), ``A^K ~ N(0, I)``. One step::

    A0_hat, eps = split(model output)             (epsilon / sample / v-prediction)
    A0_hat      = clip(A0_hat)                    (when the schedule clips)
    A0_tilde    = clip(guide(A0_hat))             (NUDGE; the identity without a guide)
    A^{k-1}     = sqrt(abar_prev) A0_tilde + sqrt(1 - abar_prev - s^2) eps + s z,
    s = eta sqrt((1 - abar_prev)/(1 - abar_t) (1 - abar_t/abar_prev)),  z ~ N(0, I)

with ``abar_prev`` at ``t_k - T/K`` (``1`` past the start when ``set_alpha_to_one``).
The predicted noise ``eps`` is kept (SPEC section 3).
"""

from __future__ import annotations

from typing import Any

import torch

from ._resolve import resolve_schedule
from .common import Trace, initial_noise
from .reencode import ddim_coefficients, step_index
from .schedule import guided_estimate

__all__ = ["ddim_sample"]


def ddim_sample(denoiser, cond: Any = None, q_t: torch.Tensor | None = None, guide=None, num_steps: int = 10,
                *, schedule=None, eta: float = 0.0, shape: tuple[int, int, int] | None = None,
                noise: torch.Tensor | None = None, generator: torch.Generator | None = None,
                dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu",
                return_trace: bool = False):
    """Sample one chunk batch with (optionally guided) DDIM.

    Args:
        denoiser: ``denoiser(x [B, H, d], t [B] long, cond) -> output [B, H, d]``.
        cond: passed to the denoiser unchanged.
        q_t: ``[B, n_q]`` current joints (needed with a guide).
        guide: a :class:`nudge.Guide` or None (unguided).
        num_steps: ``K``.
        schedule: None (LeRobot's 100-step cosine), a :class:`DiffusionSchedule`, or a
            diffusers ``DDIMScheduler`` / ``DDPMScheduler`` instance (its schedule and flags).
        eta: 0 for deterministic DDIM, > 0 adds noise (1 = DDPM-like variance).
        shape, noise, generator, dtype, device: the initial noise (``noise`` wins).
        return_trace: also return a :class:`Trace` of every step.

    Returns:
        ``A0 [B, H, d]`` (and the trace when asked).
    """
    sched = resolve_schedule(schedule)
    if not eta >= 0:
        raise ValueError(f"eta must be >= 0, got {eta!r}")
    x = initial_noise(shape, noise, generator, dtype, device)
    trace = Trace() if return_trace else None
    ts = sched.timesteps(num_steps)
    ratio = sched.num_train_timesteps // num_steps
    one = torch.tensor(1.0) if sched.set_alpha_to_one else sched.alphas_cumprod[0]
    state = None  # the decoder's warm start, for this run only
    for i, t in enumerate(ts):
        k = step_index(i, num_steps)
        A0, eps, out, state = guided_estimate(sched, denoiser, x, t, cond, guide, q_t, k, num_steps, trace, state)
        prev = t - ratio
        c = ddim_coefficients(sched.alphas_cumprod[t], sched.alphas_cumprod[prev] if prev >= 0 else one, eta)
        x = c.c0 * A0 + c.c_eps * eps
        if eta > 0:
            x = x + c.std * torch.randn(out.shape, generator=generator, dtype=out.dtype, device=out.device)
        if trace is not None:
            trace.timesteps.append(t)
            trace.x.append(x)
    return (x, trace) if return_trace else x
