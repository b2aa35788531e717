"""``nudge demo`` (``nudge demo sphere``): the shipped sphere-manifold policy with and without NUDGE.

A handful of episodes of the default scene (the benchmark's task, seed 1): the policy
plans 16-step joint-delta chunks with DDIM in 10 steps; unguided, its arm sweeps through
the box; with NUDGE the same policy, the same noise and the same episodes avoid it.
Prints a table and writes ``demo_paths.png`` and ``demo_denoising.png``.

The demo follows the benchmark: NUDGE runs at the settings ``nudge bench sphere`` chose
and committed in ``benchmarks/results/sphere.json`` (docs/sphere.md), not at values
tuned for the demo. :data:`DEMO_RHO` = 0.3 is the rho the benchmark chose on its 200
calibration episodes (seed 2, disjoint from the test episodes; highest success over its
sweep, ``rho_selection``), and :data:`DEMO_KAPPA` is the benchmark's kappa: the median
non-zero l_inf guidance-gradient norm over the 1,800 chunks the unguided policy plans on
those 200 calibration episodes, d_safe = 0.02 m (``kappa``, ``kappa_meta``). Using the
committed value instead of recalibrating also spares the demo the calibration rollouts.

This module is the command itself (:func:`add_arguments`, :func:`run`) and imports torch
only in :func:`run`, so ``nudge demo --help`` and argument errors are instant.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

__all__ = ["DEMO_KAPPA", "DEMO_RHO", "MAX_EPISODES", "add_arguments", "check_arguments", "run"]

DEMO_RHO = 0.3  # benchmarks/results/sphere.json: rho_selection.chosen (200 calibration episodes)
DEMO_KAPPA = 0.021810676902532578  # benchmarks/results/sphere.json: kappa (the same 200 calibration episodes)
MAX_EPISODES = 10_000  # the demo shows a few; the benchmark (nudge bench sphere) runs 200


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=20,
                   help=f"episodes of the benchmark's scene, 1..{MAX_EPISODES:,} (default 20)")
    p.add_argument("--rho", type=float, default=DEMO_RHO,
                   help=f"NUDGE scale, >= 0 (default {DEMO_RHO:g}: the rho nudge bench sphere chose on its 200 "
                        f"calibration episodes; kappa is the benchmark's too)")
    p.add_argument("--out", type=Path, default=Path("out/demo"),
                   help="folder for the figures, checked for writing before the demo runs (default out/demo)")
    p.add_argument("--no-figures", action="store_true", help="print the table only")


def check_arguments(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` with a one-line message for arguments the demo cannot run
    (an unwritable ``--out`` included, before anything runs)."""
    from nudge.bench.kit.commands import check_count, check_writable

    check_count("--episodes", args.episodes, maximum=MAX_EPISODES)
    if not (math.isfinite(args.rho) and args.rho >= 0):
        raise ValueError(f"--rho must be a finite number >= 0 (0 = no guidance), got {args.rho}")
    if not args.no_figures:
        check_writable("--out", args.out)


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    import torch

    from ..kit.report import markdown_table
    from .contact import BoxContactChecker
    from .methods import Nudge, Vanilla
    from .policy import load_pretrained
    from .rollout import evaluate, rollout
    from .run import _COLS
    from .task import make_episodes

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    policy = load_pretrained()
    task, robot = policy.task, policy.robot
    checker = BoxContactChecker()
    episodes = make_episodes(robot, task, args.episodes, seed=1, checker=checker)
    print(f"{args.episodes} episodes of the sphere-manifold task; NUDGE at rho = {args.rho:g}, kappa = "
          f"{DEMO_KAPPA:.4g} (the benchmark's, from its 200 calibration episodes)", file=sys.stderr)
    record = {"methods": {}, "n_episodes": args.episodes, "kappa": DEMO_KAPPA, "d_safe": 0.02}
    tcp, contact, qs = {}, {}, {}
    for m in (Vanilla(policy), Nudge(policy, args.rho, DEMO_KAPPA)):
        res = rollout(m, episodes, task, robot, seed=0, progress=False)
        ev = evaluate(res, episodes, task, robot, checker)
        record["methods"][m.name] = {"summary": ev["summary"], "per_episode": ev["per_episode"]}
        tcp[m.name], contact[m.name], qs[m.name] = ev["tcp"], ev["contact"], res.q
    rows = [{"method": k, **{a: round(b, 1) for a, b in v["summary"].items()}} for k, v in record["methods"].items()]
    print(markdown_table(rows, _COLS, floats="{:.1f}"))
    if not args.no_figures:
        from .figures import denoising_figure, paths_figure

        args.out.mkdir(parents=True, exist_ok=True)
        paths_figure(record, tcp, contact, episodes, task, args.out / "demo_paths.png", k=3, q=qs,
                     robot=robot.with_spheres("arm_hand"), checker=checker)
        denoising_figure(policy, episodes, record, args.out / "demo_denoising.png", rho=args.rho, q_vanilla=qs["Vanilla"])
        print(f"wrote {args.out / 'demo_paths.png'} and {args.out / 'demo_denoising.png'}", file=sys.stderr)
    done = "episodes and table" if args.no_figures else "episodes, table and figures"
    print(f"done in {time.perf_counter() - t0:.1f} s ({done}, after loading)", file=sys.stderr)
    return 0
