"""Action normalizers built from LeRobot-style statistics dictionaries.

Policies act in normalized coordinates ``a_n``; the physical action is the per-dimension
affine map ``a = scale * a_n + offset``. The modes follow LeRobot's
``NormalizationMode``:

| mode | normalize | ``scale`` / ``offset`` of the inverse |
|---|---|---|
| ``"min_max"`` | ``2 (a - min) / (max - min) - 1`` | ``(max - min) / 2``, ``(max + min) / 2`` |
| ``"mean_std"`` | ``(a - mean) / std`` | ``std``, ``mean`` |
| ``"quantiles"`` | ``2 (a - q01) / (q99 - q01) - 1`` | ``(q99 - q01) / 2``, ``(q99 + q01) / 2`` |
| ``"quantile10"`` | as above with ``q10``, ``q90`` | |
| ``"identity"`` | ``a`` | ``1``, ``0`` |

A zero range (constant dimension) or zero std uses ``eps`` instead, so the map stays
invertible; like LeRobot, a constant dimension then normalizes to ``-1`` (min-max and
quantile modes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch

from nudge._checks import check_float32

__all__ = ["Normalizer", "MODES"]

MODES = ("identity", "min_max", "mean_std", "quantiles", "quantile10")
_KEYS = {"min_max": ("min", "max"), "mean_std": ("mean", "std"), "quantiles": ("q01", "q99"),
         "quantile10": ("q10", "q90")}


def _vec(stats: Mapping, key: str, mode: str) -> np.ndarray:
    if key not in stats:
        raise ValueError(f"normalization mode {mode!r} needs stats[{key!r}]; got keys {sorted(stats)}")
    v = stats[key]
    v = v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v)
    v = v.astype(np.float64).reshape(-1)
    if not np.isfinite(v).all():
        raise ValueError(f"stats[{key!r}] must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True)
class Normalizer:
    """Per-dimension affine map between normalized and physical actions.

    Attributes:
        scale: ``[d]`` float64, ``a = scale * a_n + offset``.
        offset: ``[d]`` float64.
        mode: the mode it was built with (for repr and checks).
    """

    scale: np.ndarray
    offset: np.ndarray
    mode: str = "identity"

    def __post_init__(self) -> None:
        if self.scale.shape != self.offset.shape or self.scale.ndim != 1:
            raise ValueError(f"scale {self.scale.shape} and offset {self.offset.shape} must be equal 1-D shapes")
        if not (np.isfinite(self.scale).all() and np.isfinite(self.offset).all() and (self.scale != 0).all()):
            raise ValueError("normalizer scale must be finite and non-zero, offset finite")
        check_float32(self.scale, f"Normalizer({self.mode!r}).scale")
        check_float32(self.offset, f"Normalizer({self.mode!r}).offset")

    @property
    def dim(self) -> int:
        return int(self.scale.shape[0])

    @classmethod
    def identity(cls, dim: int) -> "Normalizer":
        return cls(np.ones(dim), np.zeros(dim), "identity")

    @classmethod
    def from_stats(cls, stats: Mapping, mode: str = "min_max", eps: float = 1e-8) -> "Normalizer":
        """Build from a LeRobot stats dict (``{"min": [...], "max": [...], ...}``)."""
        if mode not in MODES:
            raise ValueError(f"unknown normalization mode {mode!r}; choose one of {MODES}")
        if mode == "identity":
            any_key = next((k for k in ("mean", "min", "max", "std") if k in stats), None)
            if any_key is None:
                raise ValueError("identity mode needs at least one stats entry to know the dimension")
            return cls.identity(len(_vec(stats, any_key, mode)))
        lo_key, hi_key = _KEYS[mode]
        lo, hi = _vec(stats, lo_key, mode), _vec(stats, hi_key, mode)
        if lo.shape != hi.shape:
            raise ValueError(f"stats[{lo_key!r}] and stats[{hi_key!r}] differ in length")
        if mode == "mean_std":
            return cls(np.where(hi == 0, eps, hi), lo, mode)
        rng = np.where(hi - lo == 0, eps, hi - lo)  # LeRobot: a constant dim normalizes to -1
        return cls(rng / 2.0, lo + rng / 2.0, mode)

    def unnormalize(self, a_n: torch.Tensor) -> torch.Tensor:
        """``a_n [..., d]`` -> physical ``[..., d]``."""
        return a_n * torch.as_tensor(self.scale, dtype=a_n.dtype, device=a_n.device) + torch.as_tensor(
            self.offset, dtype=a_n.dtype, device=a_n.device)

    def normalize(self, a: torch.Tensor) -> torch.Tensor:
        """physical ``a [..., d]`` -> normalized ``[..., d]``."""
        return (a - torch.as_tensor(self.offset, dtype=a.dtype, device=a.device)) / torch.as_tensor(
            self.scale, dtype=a.dtype, device=a.device)
