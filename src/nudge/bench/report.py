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

__all__ = ["machine_info", "markdown_table"]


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
