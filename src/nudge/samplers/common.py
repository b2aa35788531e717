"""What every sampler shares: the denoiser protocol, the per-step trace, guide calls, noise.

Samplers are plain functions, one file each (``ddim.py``, ``ddpm.py``, ``flow.py``), each
with one stated time convention. Guidance is an object passed in (:class:`nudge.Guide`),
never extra arguments grafted onto a sampler; the clean estimate of every step is
exposed in the trace.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import torch

from .._checks import check_tensor

__all__ = ["Denoiser", "Trace", "initial_noise", "apply_guide", "check_model_output"]


class Denoiser(Protocol):
    """``denoiser(x [B, H, d], t [B], cond) -> model output [B, H, d]``.

    ``t`` is the scheduler's integer timestep (diffusion samplers) or the flow time in
    ``[0, 1]`` (flow matching). What the output means (noise, sample, v, velocity) is the
    sampler's ``prediction_type``.
    """

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: Any) -> torch.Tensor: ...


@dataclass
class Trace:
    """Per-step record of one sampling run (lists in sampling order, one entry per step).

    Attributes:
        steps: the denoising step ``k`` (``K .. 1``).
        timesteps: the scheduler timestep or flow time of each step.
        A0_hat: clean estimates before guidance ``[B, H, d]``.
        A0_tilde: clean estimates after guidance (equal to ``A0_hat`` on unguided steps).
        cost: ``C(A0_hat)`` per chunk ``[B]`` (None on unguided steps).
        min_clearance: smallest sphere clearance of ``A0_tilde`` per chunk ``[B]`` (None unguided).
        x: the sample after each step ``[B, H, d]``.
    """

    steps: list[int] = field(default_factory=list)
    timesteps: list[float] = field(default_factory=list)
    A0_hat: list[torch.Tensor] = field(default_factory=list)
    A0_tilde: list[torch.Tensor] = field(default_factory=list)
    cost: list[torch.Tensor | None] = field(default_factory=list)
    min_clearance: list[torch.Tensor | None] = field(default_factory=list)
    x: list[torch.Tensor] = field(default_factory=list)


def check_model_output(out: object, x: torch.Tensor, what: str = "model output") -> torch.Tensor:
    """The denoiser's ``out``, if it is a tensor of ``x``'s shape on ``x``'s device, else a
    ``ValueError`` naming both shapes (shapes only: no value is read, no host sync)."""
    if not isinstance(out, torch.Tensor):
        raise ValueError(f"denoiser returned {type(out).__name__}, expected a tensor ({what}) of shape "
                         f"{tuple(x.shape)} like its input x")
    if out.shape != x.shape:
        raise ValueError(f"denoiser returned shape {tuple(out.shape)}, expected {tuple(x.shape)} "
                         f"(its input x [B, H, d]; the {what})")
    if out.device != x.device:
        raise ValueError(f"denoiser returned a tensor on {out.device}, expected the device of its input x "
                         f"({x.device})")
    return out


def initial_noise(shape: tuple[int, ...] | None, noise: torch.Tensor | None, generator: torch.Generator | None,
                  dtype: torch.dtype, device: torch.device | str) -> torch.Tensor:
    """``A^K ~ N(0, I)``: the given ``noise`` (checked), or a draw from ``generator``."""
    if noise is not None:
        noise = check_tensor(noise, "noise", last_dims=(None, None), expected="[B, H, d]")
        if shape is not None and tuple(noise.shape) != tuple(shape):
            raise ValueError(f"noise must have shape {tuple(shape)}, got {tuple(noise.shape)}")
        return noise
    if shape is None:
        raise ValueError("give the chunk shape (B, H, d) or the initial noise")
    return torch.randn(shape, generator=generator, dtype=dtype, device=device)


def apply_guide(guide, A0_hat: torch.Tensor, q_t: torch.Tensor | None, k: int, K: int,
                trace: Trace | None, state: Any = None) -> tuple[torch.Tensor, Any]:
    """``(A0_tilde, state)`` from the guide (``(A0_hat, state)`` without one), recording the step.

    ``state`` is the decoder's warm start, threaded through one sampling run (None at
    its start). The trace's clearance is an explicit, separate evaluation of
    ``A0_tilde`` (:meth:`nudge.Guide.evaluate`, its decode seeded with the state the step
    was given) that reads nothing the run keeps, so a traced run returns exactly what an
    untraced one does.
    """
    if guide is None:
        A0_tilde, info = A0_hat, None
    else:
        A0_tilde, info = guide(A0_hat, q_t, step=k, num_steps=K, state=state)
    if trace is not None:
        trace.steps.append(k)
        trace.A0_hat.append(A0_hat)
        trace.A0_tilde.append(A0_tilde)
        active = info is not None and info.active
        trace.cost.append(info.cost_before if active else None)
        trace.min_clearance.append(guide.evaluate(A0_tilde, q_t, state).min_clearance if active else None)
    return A0_tilde, (state if info is None else info.state)
