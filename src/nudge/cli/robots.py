"""`nudge robots`: list the built-in robots and their sphere sets."""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``nudge robots`` takes no options."""


def run(args: argparse.Namespace) -> int:
    from nudge.robot.model import builtin_robots, load_robot

    for name in builtin_robots():
        r = load_robot(name)
        subsets = ", ".join(f"{k} ({len(r.sphere_subset(k))})" for k in r.subsets) or "-"
        print(f"{name:8s} n_q={r.n_q} spheres={r.n_spheres:3d} ee_link={r.ee_link:16s} subsets: {subsets}")
    return 0
