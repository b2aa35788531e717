"""Policy checkpoints: one safetensors file holding a :class:`~nudge.bench.kit.denoiser.ChunkDenoiser`,
the policy's own tensors (normalization statistics) and its provenance.

Layout (the shipped checkpoints of every task are written this way; keep the names):

* tensors ``net.<parameter>``: the denoiser's state dict;
* the task's tensors under their own names (``action_min``, ``action_max``, ...);
* string metadata ``net`` (the denoiser's ``config`` as JSON, what rebuilds it), the task's
  own entries (``task``, ``convention``, ...) and ``extra``: the training info as JSON
  (config, data, steps done, time, loss), read back as :attr:`Checkpoint.info`.

Writing and reading need the ``safetensors`` package (the ``benchmarks`` extra).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import torch

from .denoiser import ChunkDenoiser
from .report import require_safetensors

__all__ = ["Checkpoint", "save_checkpoint", "load_checkpoint"]


@dataclass
class Checkpoint:
    """What :func:`load_checkpoint` read: the denoiser (in eval mode), the task's tensors, its
    string metadata (``net`` and ``extra`` removed) and the training ``info``."""

    net: ChunkDenoiser
    tensors: dict[str, torch.Tensor]
    metadata: dict[str, str] = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def save_checkpoint(path: str | Path, net: ChunkDenoiser, tensors: Mapping[str, torch.Tensor],
                    metadata: Mapping[str, str] | None = None, info: dict | None = None) -> None:
    """Write ``net``, the task's ``tensors`` and ``metadata``, and ``info`` to ``path`` (module doc).

    Args:
        path: the ``.safetensors`` file (its folder is made).
        net: the denoiser.
        tensors: the task's tensors by name (none may start with ``net.``).
        metadata: the task's string entries (not ``net`` or ``extra``).
        info: JSON-serializable training info (stored as ``extra``).
    """
    require_safetensors()
    from safetensors.torch import save_file

    clash = [k for k in tensors if k.startswith("net.")] + [k for k in (metadata or {}) if k in ("net", "extra")]
    if clash:
        raise ValueError(f"checkpoint names {clash} are reserved for the denoiser and the info")
    out = {f"net.{k}": v.contiguous() for k, v in net.state_dict().items()}
    out.update({k: v.contiguous() for k, v in tensors.items()})
    meta = {"net": json.dumps(net.config), **dict(metadata or {}), "extra": json.dumps(info or {})}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(out, str(path), metadata=meta)


def load_checkpoint(path: str | Path, kind: str, train_command: str, required: tuple[str, ...] = ()) -> Checkpoint:
    """Read a checkpoint that :func:`save_checkpoint` wrote.

    Args:
        path: the file.
        kind: what it should be, for messages (``"sphere-policy"``).
        train_command: the command that writes one, for messages (``"nudge bench sphere-train"``).
        required: tensor and metadata names the task needs.

    Raises:
        FileNotFoundError: no file at ``path``, naming it and ``train_command``.
        ValueError: not a safetensors file, no ``net`` config, weights that do not fit it,
            or a ``required`` name missing, naming the file and the cause.
    """
    require_safetensors()
    from safetensors import safe_open

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no policy checkpoint at {path}; train one with `{train_command}`")
    try:
        with safe_open(str(path), "pt") as f:
            meta = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}
        net = ChunkDenoiser(**json.loads(meta.pop("net")))
        net.load_state_dict({k[4:]: tensors.pop(k) for k in list(tensors) if k.startswith("net.")})
        info = json.loads(meta.pop("extra", "{}"))
        missing = [k for k in required if k not in tensors and k not in meta]
        if missing:
            raise KeyError(f"missing {missing}")
    except Exception as exc:  # safetensors' own error types, missing metadata, bad JSON, wrong weights
        raise ValueError(f"{path} is not a {kind} checkpoint (a safetensors file written by "
                         f"`{train_command}`): {type(exc).__name__}: {exc}") from exc
    return Checkpoint(net.eval(), tensors, meta, info)
