"""Result records shared by the speed benchmarks and the task benchmarks.

``machine_info`` says what ran a benchmark; ``markdown_table`` renders rows. Every
committed result file carries both, with the command that made it.
"""

from __future__ import annotations

import os
import platform
from datetime import datetime, timezone
from pathlib import Path

import torch

__all__ = ["machine_info", "markdown_table", "plot_loss", "require_safetensors"]


def machine_info() -> dict:
    """What ran the benchmark: CPU model, cores, OS, Python and torch versions."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(cpu=cpu, logical_cores=os.cpu_count(), os=platform.platform(),
                python=platform.python_version(), torch=torch.__version__,
                cuda=torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
                date=datetime.now(timezone.utc).strftime("%Y-%m-%d"))


def markdown_table(rows: list[dict], cols: list[tuple[str, str]], floats: str = "{:.3f}") -> str:
    """Rows as a markdown table; floats formatted with ``floats``, None as a dash."""
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return floats.format(v)
        return str(v)

    head = "| " + " | ".join(c for c, _ in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(fmt(r.get(k)) for _, k in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def plot_loss(log_path: str | Path, png: str | Path, ylabel: str, title: str) -> None:
    """Loss curve (log scale) of a training log: JSON lines with ``step`` and ``loss``."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in open(log_path) if '"step"' in line]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["step"] for r in rows], [r["loss"] for r in rows])
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def require_safetensors() -> None:
    """Policy checkpoints are safetensors files: a one-line ImportError saying how to get it."""
    try:
        import safetensors.torch  # noqa: F401
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError('policy checkpoints need safetensors: pip install -e ".[benchmarks]"') from e
