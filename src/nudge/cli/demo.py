"""``nudge demo [sphere|libero] [flags]``: the shipped policies with NUDGE, each demo with its own flags.

``nudge demo`` is ``nudge demo sphere``: the sphere-manifold policy unguided and with
NUDGE (:mod:`nudge.bench.sphere.demo`, seconds); ``nudge demo libero`` runs one guided
LIBERO-Object episode with an obstacle and writes a GIF (:mod:`nudge.bench.libero.demo`,
needs the ``libero`` extra). Each demo's arguments are defined in its task's torch-free
``cli.py``; a flag of the other demo is an error, not silently ignored.
"""

from __future__ import annotations

import argparse

from nudge.bench.libero.cli import DEMO as LIBERO_DEMO
from nudge.bench.sphere.cli import DEMO as SPHERE_DEMO

from ._command import add_commands

__all__ = ["COMMANDS", "DEFAULT", "add_arguments", "run"]

COMMANDS = (SPHERE_DEMO, LIBERO_DEMO)
DEFAULT = "sphere"  # `nudge demo [flags]` runs `nudge demo sphere [flags]`


def add_arguments(p: argparse.ArgumentParser) -> None:
    """One sub-command per demo (:data:`COMMANDS`)."""
    add_commands(p, COMMANDS, dest="scene", metavar="demo")


def run(args: argparse.Namespace) -> int:
    """Never called: each demo's own ``run`` is the parsed ``func``."""
    return args.func(args)
