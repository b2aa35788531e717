"""Helpers shared by the speed benchmarks: timing, machine record, result files."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Callable

import torch

from nudge.bench.report import machine_info, markdown_table  # noqa: F401  (re-exported)


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 10, rounds: int = 3) -> float:
    """Wall time of ``fn()`` in milliseconds: the smallest of ``rounds`` medians, each over
    ``repeats`` calls, after ``warmup`` calls. (This machine is a shared VM; the best
    round's median discards rounds slowed by other tenants without trusting one outlier.)"""
    for _ in range(warmup):
        fn()
    medians = []
    for _ in range(rounds):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        medians.append(statistics.median(times))
    return 1e3 * min(medians)


def write_results(out: Path, name: str, record: dict, table: str) -> None:
    """Write ``<name>.json`` (every number) and ``<name>.md`` (table, command, machine)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
    m = record["machine"]
    md = (f"# {name}\n\nCommand: `{record['command']}`  \n"
          f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, "
          f"Python {m['python']}, torch {m['torch']}, {record.get('threads', '?')} thread(s), {m['date']}\n\n"
          f"{table}\n")
    (out / f"{name}.md").write_text(md)
    print(f"wrote {out / (name + '.json')} and {out / (name + '.md')}")


def bench_args(doc: str, argv: list[str] | None, repeats: int = 100) -> argparse.Namespace:
    """The flags every speed benchmark takes; also pins torch to one thread."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smallest case, few repeats, no result files")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile column")
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    return args
