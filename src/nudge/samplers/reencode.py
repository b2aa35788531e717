"""Re-encoding a (guided) clean estimate at the next noise level: the one home of the step
coefficients of DDIM, DDPM and Euler flow matching, and of the step index ``k``.

The samplers (:mod:`nudge.samplers`), the diffusers wrapper and the LeRobot hooks
(:mod:`nudge.integrations`) all take their coefficients from here, so a guided step
means the same thing everywhere (SPEC section 3).

Step index: the ``i``-th of ``K`` sampling steps (``i = 0`` first, noisiest) is
``k = K - i``; a flow time ``t`` of a ``K``-step Euler run is step ``k = round(t K)``.

DDIM (eta >= 0), from ``abar_t`` and ``abar_prev`` (the next level)::

    A^{k-1} = sqrt(abar_prev) A0 + sqrt(1 - abar_prev - s^2) eps + s z,
    s = eta sqrt((1 - abar_prev)/(1 - abar_t) (1 - abar_t/abar_prev))

DDPM posterior (``alpha_t = abar_t / abar_prev``, ``beta_t = 1 - alpha_t``)::

    A^{t'} = sqrt(abar_prev) beta_t / (1 - abar_t) A0 + sqrt(alpha_t) (1 - abar_prev) / (1 - abar_t) A^t + sigma z
    sigma^2 = (1 - abar_prev) / (1 - abar_t) beta_t ("fixed_small", floored at 1e-20) or beta_t ("fixed_large")

Both are affine in ``A0`` with coefficient ``c0`` (:func:`ddim_coefficients`,
:func:`ddpm_coefficients`): a scheduler's own unguided step becomes the guided one by
adding ``c0 (A0_tilde - A0_hat)``.

Flow matching (noise at ``t = 1``, ``x_t = t noise + (1 - t) A0``, ``v = noise - A0``)::

    A0_hat = x - t v                                     (:func:`flow_clean_estimate`)
    x'     = (t'/t) x + ((t - t')/t) A0_tilde            (:func:`flow_reencode`)
    v'     = (x - A0_tilde) / t                          (:func:`flow_velocity`)

``x + (t' - t) v'`` equals ``flow_reencode``: a loop that takes its own Euler step with
the velocity ``v'`` re-encodes the nudged estimate.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch

__all__ = ["step_index", "step_index_of_timestep", "step_index_of_flow_time", "DDIMCoefficients",
           "DDPMCoefficients", "ddim_coefficients", "ddpm_coefficients", "flow_clean_estimate", "flow_reencode",
           "flow_velocity"]


def step_index(i: int, num_steps: int) -> int:
    """``k = K - i`` for the ``i``-th sampling step (``i = 0`` is the first, ``k = K``)."""
    return num_steps - i


def step_index_of_timestep(timesteps: Sequence, timestep) -> tuple[int, int]:
    """``(k, K)`` of a scheduler timestep from its position in ``timesteps`` (noisiest first)."""
    ts = [int(t) for t in timesteps]
    try:
        return step_index(ts.index(int(timestep)), len(ts)), len(ts)
    except ValueError:
        raise ValueError(f"timestep {int(timestep)} is not in scheduler.timesteps; call set_timesteps first") from None


def step_index_of_flow_time(t: float, num_steps: int) -> int:
    """``k = round(t K)`` for flow time ``t`` of a ``K``-step Euler run (0 at ``t = 0``)."""
    return int(round(t * num_steps))


class DDIMCoefficients(NamedTuple):
    c0: torch.Tensor  # sqrt(abar_prev): coefficient of the clean estimate
    c_eps: torch.Tensor  # sqrt(1 - abar_prev - s^2): coefficient of the kept noise estimate
    std: torch.Tensor  # s: standard deviation of the fresh noise


class DDPMCoefficients(NamedTuple):
    c0: torch.Tensor  # coefficient of the clean estimate
    c_x: torch.Tensor  # coefficient of the current sample
    var: torch.Tensor  # posterior variance


def ddim_coefficients(a_t: torch.Tensor, a_prev: torch.Tensor, eta: float) -> DDIMCoefficients:
    """DDIM's coefficients from ``abar_t`` and ``abar_prev`` (0-dim tensors; module doc)."""
    var = ((1 - a_prev) / (1 - a_t)) * (1 - a_t / a_prev)
    std = eta * var ** 0.5
    return DDIMCoefficients(a_prev ** 0.5, (1 - a_prev - std ** 2) ** 0.5, std)


def ddpm_coefficients(a_t: torch.Tensor, a_prev: torch.Tensor, variance_type: str = "fixed_small"
                      ) -> DDPMCoefficients:
    """DDPM posterior coefficients from ``abar_t`` and ``abar_prev`` (module doc)."""
    b_t, b_prev = 1 - a_t, 1 - a_prev
    alpha = a_t / a_prev
    beta = 1 - alpha
    var = torch.clamp(b_prev / b_t * beta, min=1e-20) if variance_type == "fixed_small" else beta
    return DDPMCoefficients((a_prev ** 0.5 * beta) / b_t, alpha ** 0.5 * b_prev / b_t, var)


def flow_clean_estimate(x: torch.Tensor, v: torch.Tensor, t) -> torch.Tensor:
    """``A0_hat = x - t v`` (``t`` a float or a tensor broadcasting against ``x``)."""
    return x - t * v


def flow_reencode(x: torch.Tensor, A0: torch.Tensor, t: float, t_next: float) -> torch.Tensor:
    """``x' = (t'/t) x + ((t - t')/t) A0``: the Euler step toward the clean estimate ``A0``."""
    return (t_next / t) * x + ((t - t_next) / t) * A0


def flow_velocity(x: torch.Tensor, A0: torch.Tensor, t) -> torch.Tensor:
    """``v' = (x - A0) / t``: the velocity whose Euler step lands on :func:`flow_reencode`."""
    return (x - A0) / t
