"""A drop-in guided ``step`` for loops over a diffusers scheduler.

The pattern of real-stanford/diffusion_policy and LeRobot::

    scheduler.set_timesteps(K)
    for t in scheduler.timesteps:
        out = model(x, t, cond)
        x = scheduler.step(out, t, x, generator=g).prev_sample

becomes, with ``guided = GuidedScheduler(scheduler, guide, q_t)``, the same loop over
``guided`` (or ``guided_step(scheduler, guide, out, t, x, q_t)``).

How it works: both DDIM and DDPM steps are affine in the clean estimate with everything
else (the kept noise estimate, the random draw) fixed, ``x_prev = c_t A0 + rest``. So the
scheduler runs its own step unchanged (same random draws), we read its
``pred_original_sample`` ``A0_hat``, nudge it, clip it as the scheduler clips, and add
``c_t (A0_tilde - A0_hat)``::

    DDIM: c_t = sqrt(abar_prev)                       (abar_prev at t - T/K)
    DDPM: c_t = sqrt(abar_prev) beta_t / (1 - abar_t) (abar_prev at the previous timestep)

(the coefficients of :mod:`nudge.samplers.reencode`).

A guide that is off at a step returns the scheduler's own output object untouched.
"""

from __future__ import annotations

from typing import Any

import torch

from ..samplers.reencode import ddim_coefficients, ddpm_coefficients, step_index_of_timestep

__all__ = ["guided_step", "GuidedScheduler", "reencode_coefficient"]


def _kind(scheduler) -> str:
    name = type(scheduler).__name__
    if name.startswith("DDIM"):
        return "ddim"
    if name.startswith("DDPM"):
        return "ddpm"
    raise ValueError(f"guided_step supports diffusers DDIMScheduler and DDPMScheduler, got {name}")


def reencode_coefficient(scheduler, timestep) -> torch.Tensor:
    """``c_t``: how the scheduler's ``prev_sample`` depends on its clean estimate at ``timestep``
    (:mod:`nudge.samplers.reencode`; ``abar_prev`` as the scheduler itself picks it)."""
    t = int(timestep)
    abar = scheduler.alphas_cumprod
    a_t = abar[t]
    if _kind(scheduler) == "ddim":
        prev = t - scheduler.config.num_train_timesteps // scheduler.num_inference_steps
        a_prev = abar[prev] if prev >= 0 else scheduler.final_alpha_cumprod
        return ddim_coefficients(a_t, a_prev, 0.0).c0
    prev = int(scheduler.previous_timestep(t))
    a_prev = abar[prev] if prev >= 0 else scheduler.one
    return ddpm_coefficients(a_t, a_prev).c0


def guided_step(scheduler, guide, model_output: torch.Tensor, timestep, sample: torch.Tensor,
                q_t: torch.Tensor, *, state: Any = None, return_info: bool = False, **step_kwargs: Any):
    """``scheduler.step(...)`` with the clean estimate nudged by ``guide`` (module doc).

    Returns the scheduler's output type with ``prev_sample`` and ``pred_original_sample``
    replaced by their guided values (the object itself when the guide is off), and with
    ``return_info=True`` also the :class:`nudge.GuideInfo` (None without a guide), whose
    ``state`` is the decoder's warm start to pass as ``state=`` at the next step.
    """
    out, info = _guided(scheduler, guide, model_output, timestep, sample, q_t, state, **step_kwargs)
    return (out, info) if return_info else out


def _guided(scheduler, guide, model_output, timestep, sample, q_t, state, **step_kwargs):
    out = scheduler.step(model_output, timestep, sample, **step_kwargs)
    if guide is None:
        return out, None
    k, K = step_index_of_timestep(scheduler.timesteps, timestep)
    A0_hat = out.pred_original_sample
    A0_tilde, info = guide(A0_hat, q_t, step=k, num_steps=K, state=state)
    if A0_tilde is A0_hat:
        return out, info
    cfg = scheduler.config
    if getattr(cfg, "clip_sample", False):
        r = float(getattr(cfg, "clip_sample_range", 1.0))
        A0_tilde = A0_tilde.clamp(-r, r)
    c = reencode_coefficient(scheduler, timestep)
    prev = out.prev_sample + c * (A0_tilde - A0_hat)
    return type(out)(prev_sample=prev, pred_original_sample=A0_tilde), info


class GuidedScheduler:
    """A diffusers scheduler whose ``step`` is guided; everything else is the scheduler's.

    ``GuidedScheduler(scheduler, guide, q_t)``: ``q_t [B, n_q]`` (the current joints) is
    an argument, fixed for this object; :meth:`with_q_t` makes the one for the next
    observation (same scheduler and guide). Each sampling run starts at
    ``set_timesteps`` (which every diffusers loop calls first): the decoder's warm start
    and ``infos`` are this run's only. ``enabled = False`` (or a guide of weight 0) makes
    ``step`` return exactly what the wrapped scheduler returns. ``last_info`` holds the
    latest :class:`nudge.GuideInfo`, ``infos`` every one of the current run.
    """

    _OWN = ("guide", "enabled")
    _READ_ONLY = ("q_t", "last_info", "inner", "infos")

    def __init__(self, scheduler, guide, q_t: torch.Tensor | None = None):
        _kind(scheduler)
        self.__dict__.update(inner=scheduler, guide=guide, q_t=q_t, enabled=True, last_info=None, infos=[],
                             _state=None)

    def with_q_t(self, q_t: torch.Tensor) -> "GuidedScheduler":
        """A guided scheduler for the next observation: same scheduler, guide and switch."""
        new = GuidedScheduler(self.inner, self.guide, q_t)
        new.enabled = self.enabled
        return new

    def set_timesteps(self, *args, **kwargs):
        """The wrapped scheduler's ``set_timesteps``; starts a new sampling run."""
        self.__dict__.update(infos=[], last_info=None, _state=None)  # a fresh list: earlier runs' stay as they were
        return self.inner.set_timesteps(*args, **kwargs)

    def step(self, model_output, timestep, sample, *args, **kwargs):
        if not self.enabled or self.guide is None:
            return self.inner.step(model_output, timestep, sample, *args, **kwargs)
        if self.q_t is None:
            raise ValueError("GuidedScheduler has no q_t: build it with GuidedScheduler(scheduler, guide, q_t) "
                             "or .with_q_t(q_t), q_t the current joints [B, n_q]")
        if args:
            raise ValueError("pass scheduler.step options by keyword (eta=..., generator=...)")
        out, info = _guided(self.inner, self.guide, model_output, timestep, sample, self.q_t,
                            self.__dict__["_state"], **kwargs)
        self.__dict__.update(last_info=info, _state=info.state)
        self.infos.append(info)
        return out

    def __getattr__(self, name: str):
        return getattr(self.__dict__["inner"], name)

    def __setattr__(self, name: str, value) -> None:
        if name in self._READ_ONLY:
            raise AttributeError(f"GuidedScheduler.{name} is read-only: q_t is an argument, use "
                                 f"GuidedScheduler(scheduler, guide, q_t) or .with_q_t(q_t)")
        if name in self._OWN:
            self.__dict__[name] = value
        else:
            setattr(self.__dict__["inner"], name, value)
