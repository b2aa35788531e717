"""Per-(dtype, device) constant caches that are safe under inference mode and torch.compile.

Every object that turns numpy or Python constants into tensors on first use holds a
:class:`ConstCache`: one ``build(dtype, device)`` function, its results kept per
``(dtype, device)``. Builds run outside ``torch.inference_mode()``
(:func:`build_constants`), so constants first built during inference still work in
autograd graphs later. The CPU float32 and float64 constants are built when the cache is
made (:data:`EAGER_DTYPES`), so compiling a fresh object under ``torch.inference_mode()``
never builds them inside the trace (dynamo cannot guard numpy-made inference tensors).
For another device, call the object once eagerly before compiling it under inference
mode.
"""

from __future__ import annotations

from typing import Callable, Generic, TypeVar

import torch

__all__ = ["EAGER_DTYPES", "ConstCache", "build_constants"]

T = TypeVar("T")

EAGER_DTYPES = (torch.float32, torch.float64)
"""Dtypes whose CPU constants are built at construction."""

_CPU = torch.device("cpu")


def build_constants(build: Callable[[], T]) -> T:
    """``build()`` run outside inference mode (module doc)."""
    with torch.inference_mode(False):
        return build()


class ConstCache(Generic[T]):
    """Constants ``build(dtype, device)`` kept per ``(dtype, device)`` (module doc).

    Args:
        build: ``(dtype, device) -> T`` (a tensor, a tuple or a NamedTuple of tensors).
        eager: build the CPU :data:`EAGER_DTYPES` now (default). Pass False when
            ``build`` reads state that is set after the cache is made, then call
            :meth:`warm` once it is.

    ``cache(dtype, device)`` returns the constants; ``device`` must be a
    ``torch.device`` (``tensor.device``), not a string, so the lookup stays one dict get.
    """

    __slots__ = ("_build", "_store")

    def __init__(self, build: Callable[[torch.dtype, torch.device], T], *, eager: bool = True):
        self._build = build
        self._store: dict[tuple[torch.dtype, torch.device], T] = {}
        if eager:
            self.warm()

    def warm(self) -> None:
        """Build the CPU constants of every :data:`EAGER_DTYPES` dtype."""
        for dt in EAGER_DTYPES:
            self(dt, _CPU)

    def __call__(self, dtype: torch.dtype, device: torch.device) -> T:
        c = self._store.get((dtype, device))
        if c is None:
            c = self._store[(dtype, device)] = build_constants(lambda: self._build(dtype, device))
        return c

    def clear(self) -> None:
        """Forget every built constant (after the source values changed)."""
        self._store.clear()
