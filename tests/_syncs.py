"""Counting host synchronisations: every tensor op that reads values back to Python."""

from __future__ import annotations

from torch.overrides import TorchFunctionMode

SYNC_OPS = ("__bool__", "item", "tolist", "__int__", "__float__", "__index__", "nonzero", "numpy")


class CountSyncs(TorchFunctionMode):
    """``with CountSyncs() as c: ...`` then ``c.ops``: the value-reading ops, in order."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name in SYNC_OPS:
            self.ops.append(name)
        return func(*args, **(kwargs or {}))

    @property
    def count(self) -> int:
        return len(self.ops)
