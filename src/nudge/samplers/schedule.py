"""Diffusion noise schedules, read from a diffusers scheduler or built the same way.

``abar[t]`` (``alphas_cumprod``) over ``T = num_train_timesteps`` training steps, and
the inference timesteps of ``set_timesteps(K)``. Built in float32 exactly as diffusers'
``DDPMScheduler``/``DDIMScheduler`` build theirs, so a sampler on our schedule matches
diffusers step for step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["DiffusionSchedule", "guided_estimate"]

_BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
_SPACINGS = ("leading", "trailing", "linspace")
_PREDICTIONS = ("epsilon", "sample", "v_prediction")


@dataclass(frozen=True)
class DiffusionSchedule:
    """A DDPM-family noise schedule and its sampling conventions.

    Attributes:
        alphas_cumprod: ``[T]`` float32 ``abar_t``.
        prediction_type: what the denoiser predicts: ``"epsilon"``, ``"sample"``, ``"v_prediction"``.
        clip_sample: clamp the clean estimate to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: see above.
        set_alpha_to_one: DDIM's ``abar`` before step 0 (1.0, else ``abar_0``).
        steps_offset: added to every inference timestep.
        timestep_spacing: ``"leading"``, ``"trailing"`` or ``"linspace"`` (diffusers' meanings).
        variance_type: DDPM posterior variance, ``"fixed_small"`` or ``"fixed_large"``.
    """

    alphas_cumprod: torch.Tensor
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    set_alpha_to_one: bool = True
    steps_offset: int = 0
    timestep_spacing: str = "leading"
    variance_type: str = "fixed_small"

    def __post_init__(self) -> None:
        if self.prediction_type not in _PREDICTIONS:
            raise ValueError(f"prediction_type must be one of {_PREDICTIONS}, got {self.prediction_type!r}")
        if self.timestep_spacing not in _SPACINGS:
            raise ValueError(f"timestep_spacing must be one of {_SPACINGS}, got {self.timestep_spacing!r}")
        if self.variance_type not in ("fixed_small", "fixed_large"):
            raise ValueError(f"variance_type must be 'fixed_small' or 'fixed_large', got {self.variance_type!r}")

    @property
    def num_train_timesteps(self) -> int:
        return int(self.alphas_cumprod.shape[0])

    @classmethod
    def from_betas(cls, num_train_timesteps: int = 100, beta_start: float = 1e-4, beta_end: float = 0.02,
                   beta_schedule: str = "squaredcos_cap_v2", **kw) -> "DiffusionSchedule":
        """Build like diffusers (defaults: LeRobot Diffusion Policy's 100-step cosine schedule)."""
        T = int(num_train_timesteps)
        if T < 1:
            raise ValueError(f"num_train_timesteps must be >= 1, got {num_train_timesteps!r}")
        if beta_schedule == "linear":
            betas = torch.linspace(beta_start, beta_end, T, dtype=torch.float32)
        elif beta_schedule == "scaled_linear":
            betas = torch.linspace(beta_start ** 0.5, beta_end ** 0.5, T, dtype=torch.float32) ** 2
        elif beta_schedule == "squaredcos_cap_v2":
            def abar(t):
                return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
            betas = torch.tensor([min(1 - abar((i + 1) / T) / abar(i / T), 0.999) for i in range(T)],
                                 dtype=torch.float32)
        else:
            raise ValueError(f"beta_schedule must be one of {_BETA_SCHEDULES}, got {beta_schedule!r}")
        return cls(torch.cumprod(1.0 - betas, dim=0), **kw)

    @classmethod
    def from_diffusers(cls, scheduler) -> "DiffusionSchedule":
        """Read a diffusers ``DDPMScheduler``/``DDIMScheduler`` instance's schedule and flags."""
        cfg = getattr(scheduler, "config", None)
        if cfg is None or not hasattr(scheduler, "alphas_cumprod"):
            raise ValueError(f"expected a diffusers DDPM/DDIM scheduler, got {type(scheduler).__name__}")
        return cls(
            alphas_cumprod=torch.as_tensor(scheduler.alphas_cumprod, dtype=torch.float32).clone(),
            prediction_type=cfg.prediction_type,
            clip_sample=bool(cfg.clip_sample),
            clip_sample_range=float(getattr(cfg, "clip_sample_range", 1.0)),
            set_alpha_to_one=bool(getattr(cfg, "set_alpha_to_one", True)),
            steps_offset=int(getattr(cfg, "steps_offset", 0)),
            timestep_spacing=getattr(cfg, "timestep_spacing", "leading"),
            variance_type=getattr(cfg, "variance_type", "fixed_small") or "fixed_small",
        )

    def timesteps(self, num_steps: int) -> list[int]:
        """The ``K`` inference timesteps, noisiest first (diffusers' ``set_timesteps``)."""
        T, K = self.num_train_timesteps, int(num_steps)
        if not 1 <= K <= T:
            raise ValueError(f"num_steps must be in [1, {T}] (the training steps), got {num_steps!r}")
        if self.timestep_spacing == "leading":
            ts = (np.arange(0, K) * (T // K)).round()[::-1].astype(np.int64) + self.steps_offset
        elif self.timestep_spacing == "trailing":
            ts = np.round(np.arange(T, 0, -T / K)).astype(np.int64) - 1
        else:
            ts = np.linspace(0, T - 1, K).round()[::-1].astype(np.int64)
        return [int(t) for t in ts]

    def abar(self, t: int) -> torch.Tensor:
        """``abar_t`` as a float32 0-dim tensor (1.0 for ``t < 0``, DDPM's convention)."""
        return self.alphas_cumprod[t] if t >= 0 else torch.tensor(1.0)

    def clip(self, x: torch.Tensor) -> torch.Tensor:
        r = self.clip_sample_range
        return x.clamp(-r, r) if self.clip_sample else x

    def split(self, x: torch.Tensor, out: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(A0_hat, eps_hat)`` from the model output at timestep ``t`` (before clipping)."""
        a = self.alphas_cumprod[t]  # float32 0-dim, as diffusers computes its coefficients
        b = 1 - a
        if self.prediction_type == "epsilon":
            return (x - b ** 0.5 * out) / a ** 0.5, out
        if self.prediction_type == "sample":
            return out, (x - a ** 0.5 * out) / b ** 0.5
        return a ** 0.5 * x - b ** 0.5 * out, a ** 0.5 * out + b ** 0.5 * x


def guided_estimate(sched: DiffusionSchedule, denoiser, x: torch.Tensor, t: int, cond, guide, q_t, k: int, K: int,
                    trace, state=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, object]:
    """One diffusion step's clean estimate: ``(A0, eps, model output, state)``.

    ``A0 = clip(guide(clip(A0_hat)))`` (the guide and its clip only where it acts), with the
    model's noise estimate ``eps`` kept as it is (SPEC section 3); ``state`` is the
    decoder's warm start in and out (:func:`nudge.samplers.common.apply_guide`).
    """
    from .common import apply_guide, check_model_output

    out = denoiser(x, torch.full((x.shape[0],), t, dtype=torch.long, device=x.device), cond)
    out = check_model_output(out, x, f"{sched.prediction_type} prediction")
    A0_hat, eps = sched.split(x, out, t)
    A0_hat = sched.clip(A0_hat)
    A0, state = apply_guide(guide, A0_hat, q_t, k, K, trace, state)
    return (A0 if A0 is A0_hat else sched.clip(A0)), eps, out, state
