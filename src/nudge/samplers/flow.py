"""Guided flow matching with Euler steps (LeRobot / pi0 convention, SPEC section 2).

``x_t = t * noise + (1 - t) * A0``, velocity ``v = noise - A0``, integrated from ``t = 1``
(noise) to ``t = 0`` (data) with ``dt = -1/K``. At step ``k`` (time ``t_k``)::

    A0_hat   = x - t_k v
    A0_tilde = guide(A0_hat)
    x'       = (t_{k-1} / t_k) x + ((t_k - t_{k-1}) / t_k) A0_tilde

which is exactly the Euler step ``x + dt v`` when ``A0_tilde = A0_hat``; unguided steps
take that form literally, so a guide at weight 0 reproduces the unguided sampler bit
for bit. ``noise_at="zero"`` accepts models trained with the other convention
(``x_t = (1 - t) noise + t A0``, ``v = A0 - noise``): they are mapped to this one by
``t -> 1 - t``, ``v -> -v``.
"""

from __future__ import annotations

from typing import Any

import torch

from .common import Trace, apply_guide, check_model_output, initial_noise
from .reencode import flow_clean_estimate, flow_reencode, step_index

__all__ = ["flow_sample"]


def flow_sample(denoiser, cond: Any = None, q_t: torch.Tensor | None = None, guide=None, num_steps: int = 10,
                *, noise_at: str = "one", shape: tuple[int, int, int] | None = None,
                noise: torch.Tensor | None = None, generator: torch.Generator | None = None,
                dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu",
                return_trace: bool = False):
    """Sample with (optionally guided) Euler flow matching.

    Args:
        denoiser: ``denoiser(x [B, H, d], t [B] float, cond) -> velocity [B, H, d]`` in the
            model's own time convention.
        noise_at: ``"one"`` (default: noise at ``t = 1``) or ``"zero"``.
        Other arguments as :func:`nudge.samplers.ddim_sample`.
    """
    if noise_at not in ("one", "zero"):
        raise ValueError(f"noise_at must be 'one' or 'zero', got {noise_at!r}")
    if not (isinstance(num_steps, int) and num_steps >= 1):
        raise ValueError(f"num_steps must be an int >= 1, got {num_steps!r}")
    flip = noise_at == "zero"
    x = initial_noise(shape, noise, generator, dtype, device)
    trace = Trace() if return_trace else None
    dt = -1.0 / num_steps
    state = None  # the decoder's warm start, for this run only
    for i in range(num_steps):
        k = step_index(i, num_steps)
        t = 1.0 + i * dt
        t_next = 1.0 + (i + 1) * dt if i + 1 < num_steps else 0.0
        t_model = 1.0 - t if flip else t
        v = denoiser(x, torch.full((x.shape[0],), t_model, dtype=x.dtype, device=x.device), cond)
        v = check_model_output(v, x, "velocity")
        if flip:
            v = -v
        A0_hat = flow_clean_estimate(x, v, t)
        A0, state = apply_guide(guide, A0_hat, q_t, k, num_steps, trace, state)
        if A0 is A0_hat:
            x = x + dt * v
        else:
            x = flow_reencode(x, A0, t, t_next)
        if trace is not None:
            trace.timesteps.append(t)
            trace.x.append(x)
    return (x, trace) if return_trace else x
