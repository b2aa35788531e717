"""``nudge demo libero``: one NUDGE-guided LIBERO-Object episode with an obstacle, as a GIF.

Builds one task (10-20 s), runs the shipped policy guided by NUDGE from one depth view
per replan (an episode is 5-15 s here), prints the outcome and writes
``<out>/libero_demo.gif`` (agentview with the current chunk's predicted TCP path, red
border on contact; :mod:`.video`). ``--unguided`` adds the policy alone on the same
episode, for comparison. kappa is the benchmark's calibrated value
(:data:`DEMO_KAPPA`, from ``benchmarks/results/libero/kappa.json``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

__all__ = ["DEMO_KAPPA", "add_arguments", "run"]

# kappa of the committed benchmark run (benchmarks/results/libero/kappa.json: the median
# l_inf gradient norm over the unguided policy's chunks on calibration init states 10-11
# of all ten tasks, one obstacle, d_safe = 0.02 m, the default)
DEMO_KAPPA = 0.004905


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``nudge demo libero`` (argparse only: this module imports torch and LIBERO in :func:`run`)."""
    p.add_argument("--task", type=int, default=0, help="LIBERO-Object task 0-9 (default 0)")
    p.add_argument("--init", type=int, default=0,
                   help="init state 0-49 (default 0; 0-9 are the benchmark's test episodes, 10-49 its training "
                        "and calibration ones)")
    p.add_argument("--condition", default="one", help="none, one, three or moving (default one)")
    p.add_argument("--rho", type=float, default=0.85, help="NUDGE's normalized weight, in [0, 1) (default 0.85, "
                                                           "the paper's and the benchmark's)")
    p.add_argument("--out", type=Path, default=Path("out/demo"),
                   help="folder for the GIF, checked for writing before the demo runs (default out/demo)")
    p.add_argument("--unguided", action="store_true", help="also run the policy alone on the same episode")


def run(args: argparse.Namespace) -> int:
    from . import require_libero
    from .env import TASKS
    from .obstacles import CONDITIONS, describe

    if not 0 <= args.task < len(TASKS):
        raise ValueError(f"--task must be 0..{len(TASKS) - 1}, got {args.task}")
    if not 0 <= args.init < 50:
        raise ValueError(f"--init must be 0..49, got {args.init}")
    if args.condition not in CONDITIONS:
        raise ValueError(f"--condition must be one of {', '.join(CONDITIONS)}, got {args.condition!r}")
    if not 0.0 <= args.rho < 1.0:
        raise ValueError(f"--rho must be in [0, 1), got {args.rho}")
    from nudge.bench.kit.commands import check_writable

    check_writable("--out", args.out)
    require_libero()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from .env import LiberoTask
    from .policy import FITTED_SCALE, load_pretrained
    from .planners import Nudge, Unguided
    from .video import record_episode, write_gif

    torch.set_num_threads(1)
    rho = float(args.rho)
    out = Path(args.out)
    t0 = time.perf_counter()
    task, policy = LiberoTask(args.task), load_pretrained()
    print(f"task {args.task} ({TASKS[args.task]}), init state {args.init}, {describe(args.condition)}; "
          f"built in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    planners = [Nudge(policy, rho, DEMO_KAPPA, action_scale=FITTED_SCALE, robot=task.robot)]
    if args.unguided:
        planners.append(Unguided(policy))
    try:
        for planner in planners:
            t1 = time.perf_counter()
            v = record_episode(task, planner, policy, args.init, args.condition, every=3, size=192)
            key = "unguided" if isinstance(planner, Unguided) else "demo"
            path = write_gif(v, out / f"libero_{key}.gif")
            r = v.record
            print(f"{planner.name}: {'success' if r.success else 'no success'} in {r.steps} control steps, "
                  f"{r.contact_steps} steps in contact with an obstacle ({time.perf_counter() - t1:.0f} s) -> {path}")
    finally:
        task.close()
    print(f"total {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0
