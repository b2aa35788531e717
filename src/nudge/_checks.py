"""Input checks shared by every public entry point.

All checks raise ``ValueError`` that names the offending tensor and says what was
expected (SPEC section 9). Value checks (NaN/Inf) are skipped while
``torch.compile`` traces, since they need a host sync and a data-dependent branch;
eager calls always run them.
"""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["check_tensor", "check_finite", "check_all_finite", "is_compiling"]


def is_compiling() -> bool:
    """True while ``torch.compile`` (dynamo) traces the caller."""
    compiler = getattr(torch, "compiler", None)
    return bool(compiler is not None and compiler.is_compiling())


def check_finite(x: torch.Tensor, name: str) -> None:
    """Raise ``ValueError`` if ``x`` holds NaN or Inf (skipped under torch.compile).

    A finite sum proves every entry finite (one reduction on the hot path); only a
    non-finite sum (NaN/Inf, or overflow of huge values) runs the element-wise count.
    """
    if is_compiling() or bool(torch.isfinite(x.sum())):
        return
    n_bad = int((~torch.isfinite(x)).sum())
    if n_bad:
        raise ValueError(
            f"{name} contains {n_bad} NaN/Inf value(s) (shape {tuple(x.shape)}); "
            f"refusing to compute guidance from non-finite input"
        )


def check_all_finite(*named: tuple[torch.Tensor, str]) -> None:
    """:func:`check_finite` of several ``(tensor, name)`` pairs with one host sync.

    One reduction over all of them; only when it is non-finite are they checked one by
    one, so the error still names the tensor that holds the NaN/Inf.
    """
    if is_compiling() or not named:
        return
    total = named[0][0].sum()
    for x, _ in named[1:]:
        total = total + x.sum()
    if bool(torch.isfinite(total)):
        return
    for x, name in named:
        check_finite(x, name)


def check_tensor(
    x: object,
    name: str,
    *,
    last_dims: Sequence[int | None] = (),
    min_ndim: int | None = None,
    finite: bool = True,
    expected: str | None = None,
) -> torch.Tensor:
    """Check that ``x`` is a floating tensor whose trailing dims equal ``last_dims``.

    ``None`` in ``last_dims`` matches any size. ``expected`` is the human-readable
    shape printed in the error (e.g. ``"[..., H, 7]"``).
    """
    want = expected or "[..., " + ", ".join("*" if d is None else str(d) for d in last_dims) + "]"
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape {want}, got {type(x).__name__}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor (float32/float64), got {x.dtype}")
    need = max(len(last_dims), min_ndim or 0)
    if x.ndim < need:
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    for i, d in enumerate(last_dims):
        if d is not None and x.shape[x.ndim - len(last_dims) + i] != d:
            raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if finite:
        check_finite(x, name)
    return x
