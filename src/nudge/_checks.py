"""Input checks shared by every public entry point.

All checks raise ``ValueError`` that names the offending tensor and says what was
expected (SPEC section 9). Value checks (NaN/Inf) are skipped while
``torch.compile`` traces, since they need a host sync and a data-dependent branch;
eager calls always run them.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

__all__ = ["check_tensor", "check_data", "check_finite", "check_all_finite", "check_length", "check_weight", "check_float32",
           "is_compiling", "FLOAT_DTYPES", "F32_MAX", "MAX_LENGTH", "FAR"]

#: The dtypes guidance computes in. float16 / bfloat16 are refused at the boundary: the
#: hinge's squares and the kinematics' products lose too much there (cast the chunk).
FLOAT_DTYPES = (torch.float32, torch.float64)
#: The largest finite float32: a weight or parameter beyond it is inf in a float32 chunk.
F32_MAX = float(torch.finfo(torch.float32).max)
#: Bound on lengths given as parameters (shape sizes, positions, offsets, ``d_safe``),
#: metres. Far beyond any scene, and small enough that the cost's sums of squared
#: penetrations stay finite in float32 (``(2e15)^2 * 1e4 spheres x steps < 3.4e38``).
MAX_LENGTH = 1e15
#: Per-dtype clamp of coordinates whose squares are summed (a far query point, a far IK
#: target): the squares of three such coordinates stay finite (float32 overflows beyond
#: 1.8e19), and nothing within it is changed (bit for bit).
FAR = {torch.float32: 1e18, torch.float64: 1e150}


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
    one, so the error still names the tensor that holds the NaN/Inf. A non-finite total
    of finite entries (values so large that their sum overflows) raises too, naming the
    tensor with the largest entry: such a chunk overflows the decoders' sums as well.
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
    big = max(named, key=lambda xn: float(xn[0].abs().amax()) if xn[0].numel() else 0.0)
    raise ValueError(
        f"{big[1]} holds values so large that their sum overflows {big[0].dtype} (max |x| = "
        f"{float(big[0].abs().amax()):.3e}, shape {tuple(big[0].shape)}); refusing to compute guidance"
    )


def check_weight(value: object, name: str) -> float:
    """A guidance weight or scale as a float: finite, ``>= 0`` and representable in float32
    (``<= 3.4e38``, so it stays finite in a float32 chunk); else ``ValueError`` naming it."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    check_float32(v, name)
    return v


def check_float32(value: object, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` if a finite constant (a number or an array of
    them) has an entry beyond float32's range (``|x| > 3.4e38``): it would be inf in a
    float32 chunk (the weights' rule, applied to every constant guidance multiplies by)."""
    big = float(np.abs(np.asarray(value, dtype=np.float64)).max(initial=0.0))
    if big > F32_MAX:
        raise ValueError(f"{name} holds {big!r}, not representable in float32 (max {F32_MAX:.4g}): "
                         f"it would be inf in a float32 chunk")


def check_length(value: object, name: str, *, positive: bool = False) -> float:
    """A length parameter (metres) as a float: a real number (not a bool), finite, with
    ``|value| <= MAX_LENGTH`` (1e15 m), and ``>= 0`` (``> 0`` if ``positive``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number (metres), got {value!r}")
    v = float(value)
    lo = "> 0" if positive else ">= 0"
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0) and v <= MAX_LENGTH):
        raise ValueError(f"{name} must be finite, {lo} and at most {MAX_LENGTH:g} (metres), got {value!r}")
    return v


def check_data(x: object, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` if ``x`` is a meta-device tensor (a shape
    without values: any value check or copy would fail with a RuntimeError)."""
    if isinstance(x, torch.Tensor) and x.is_meta:
        raise ValueError(f"{name} is a meta-device tensor (shape {tuple(x.shape)}, no values): "
                         f"pass a tensor on a real device (cpu or cuda)")


def check_tensor(
    x: object,
    name: str,
    *,
    last_dims: Sequence[int | None] = (),
    min_ndim: int | None = None,
    finite: bool = True,
    expected: str | None = None,
    dtypes: Sequence[torch.dtype] | None = None,
) -> torch.Tensor:
    """Check that ``x`` is a floating tensor whose trailing dims equal ``last_dims``.

    ``None`` in ``last_dims`` matches any size. ``expected`` is the human-readable
    shape printed in the error (e.g. ``"[..., H, 7]"``). ``dtypes`` restricts the
    floating dtype (e.g. :data:`FLOAT_DTYPES`; None: any floating dtype).
    """
    want = expected or "[..., " + ", ".join("*" if d is None else str(d) for d in last_dims) + "]"
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape {want}, got {type(x).__name__}")
    check_data(x, name)
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor (float32/float64), got {x.dtype}")
    if dtypes is not None and x.dtype not in dtypes:
        names = " or ".join(str(d).removeprefix("torch.") for d in dtypes)
        raise ValueError(f"{name} is {str(x.dtype).removeprefix('torch.')}: it must be {names} "
                         f"(cast it, e.g. {name}.float())")
    need = max(len(last_dims), min_ndim or 0)
    if x.ndim < need:
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    for i, d in enumerate(last_dims):
        if d is not None and x.shape[x.ndim - len(last_dims) + i] != d:
            raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if finite:
        check_finite(x, name)
    return x
