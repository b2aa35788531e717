"""Per-(dtype, device) constant caches that are safe under inference mode and torch.compile.

Every module that turns numpy or Python constants into tensors on first use builds them
through :func:`build_constants`, outside ``torch.inference_mode()``: plain tensors, so
constants first built during inference still work in autograd graphs later. The CPU
float32 and float64 constants are built when an object is made (:data:`EAGER_DTYPES`),
so compiling a fresh object under ``torch.inference_mode()`` never builds them inside
the trace (dynamo cannot guard numpy-made inference tensors). For another device, call
the object once eagerly before compiling it under inference mode.
"""

from __future__ import annotations

from typing import Callable, TypeVar

import torch

__all__ = ["EAGER_DTYPES", "build_constants"]

T = TypeVar("T")

EAGER_DTYPES = (torch.float32, torch.float64)
"""Dtypes whose CPU constants are built at construction."""


def build_constants(build: Callable[[], T]) -> T:
    """``build()`` run outside inference mode (module doc)."""
    with torch.inference_mode(False):
        return build()
