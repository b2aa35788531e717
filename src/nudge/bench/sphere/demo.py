"""``nudge demo``: the shipped sphere-manifold policy with and without NUDGE.

A handful of episodes of the default scene (the benchmark's task, seed 1): the
policy plans 16-step joint-delta chunks with DDIM in 10 steps; unguided, its arm
sweeps through the box; with NUDGE (rho = 0.15, from the benchmark's sweep, with kappa
calibrated on 50 episodes of the benchmark's calibration seed) the same policy, the same noise and the same episodes avoid it. Prints a
table and writes ``demo_paths.png`` and ``demo_denoising.png`` (timing: :data:`DURATION`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

from ..kit.report import markdown_table
from .contact import BoxContactChecker
from .methods import Nudge, Vanilla
from .policy import load_pretrained
from .rollout import evaluate, rollout
from .run import _COLS, calibrate
from .task import make_episodes

__all__ = ["DESCRIPTION", "DURATION", "add_arguments", "check_arguments", "run"]

DURATION = "about 6 s on one CPU core, 5 s with --no-figures"
DESCRIPTION = (f"The shipped sphere-manifold policy on 20 episodes of the benchmark's scene, unguided and with "
               f"NUDGE: prints a table, writes two figures ({DURATION}).")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=20, help="episodes of the benchmark's scene (default 20)")
    p.add_argument("--rho", type=float, default=None,
                   help="NUDGE scale (default: 0.15 for the sphere demo, from the benchmark's rho sweep; 0.85 for "
                        "the libero demo, the paper's)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for the figures / GIF (default out/demo)")
    p.add_argument("--no-figures", action="store_true", help="print the table only")


def check_arguments(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` with a one-line message for arguments the demo cannot run."""
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.rho is None:
        args.rho = 0.15
    if not (math.isfinite(args.rho) and args.rho >= 0):
        raise ValueError(f"--rho must be a finite number >= 0 (0 = no guidance), got {args.rho}")


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    policy = load_pretrained()
    task, robot = policy.task, policy.robot
    checker = BoxContactChecker()
    episodes = make_episodes(robot, task, args.episodes, seed=1, checker=checker)
    cal = calibrate(policy, make_episodes(robot, task, 50, seed=2, checker=checker))
    print(f"{args.episodes} episodes of the sphere-manifold task; kappa = {cal.kappa:.4g} "
          f"(calibrated on the benchmark's 50 calibration episodes)", file=sys.stderr)
    record = {"methods": {}, "n_episodes": args.episodes, "kappa": cal.kappa, "d_safe": 0.02}
    tcp, contact, qs = {}, {}, {}
    for m in (Vanilla(policy), Nudge(policy, args.rho, cal.kappa)):
        res = rollout(m, episodes, task, robot, seed=0, progress=False)
        ev = evaluate(res, episodes, task, robot, checker)
        record["methods"][m.name] = {"summary": ev["summary"], "per_episode": ev["per_episode"]}
        tcp[m.name], contact[m.name], qs[m.name] = ev["tcp"], ev["contact"], res.q
    rows = [{"method": k, **{a: round(b, 1) for a, b in v["summary"].items()}} for k, v in record["methods"].items()]
    print(markdown_table(rows, _COLS, floats="{:.1f}"))
    if not args.no_figures:
        from .figures import denoising_figure, paths_figure

        args.out.mkdir(parents=True, exist_ok=True)
        paths_figure(record, tcp, contact, episodes, task, args.out / "demo_paths.png", k=3)
        denoising_figure(policy, episodes, record, args.out / "demo_denoising.png", rho=args.rho, q_vanilla=qs["Vanilla"])
        print(f"wrote {args.out / 'demo_paths.png'} and {args.out / 'demo_denoising.png'}", file=sys.stderr)
    print(f"done in {time.perf_counter() - t0:.1f} s (episodes, table and figures, after loading)", file=sys.stderr)
    return 0
