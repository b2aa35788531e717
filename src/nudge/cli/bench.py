"""``nudge bench ...``: the task benchmarks' commands.

Every task package ``nudge.bench.<task>`` with a torch-free ``cli`` module contributes its
``COMMANDS`` (:class:`~nudge.bench.kit.commands.Command`): today ``sphere`` (the
sphere-manifold benchmark, its demonstrations and policy) and ``libero`` (LIBERO-Object:
the closed-loop benchmark, demonstrations, training and the studies behind
docs/libero.md). A new task adds its ``cli.py``; nothing here changes.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import pkgutil

import nudge.bench

from ._command import add_commands

__all__ = ["task_commands", "add_arguments", "run"]


def task_commands() -> tuple:
    """Every task's ``COMMANDS``, tasks in name order (imports only the torch-free ``cli`` modules)."""
    out = []
    for info in sorted(pkgutil.iter_modules(nudge.bench.__path__), key=lambda m: m.name):
        name = f"nudge.bench.{info.name}.cli"
        if info.ispkg and importlib.util.find_spec(name) is not None:
            out.extend(importlib.import_module(name).COMMANDS)
    return tuple(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``nudge bench`` commands, one sub-command each."""
    add_commands(parser, task_commands(), dest="benchmark", metavar="command")


def run(args: argparse.Namespace) -> int:
    """Never called: each benchmark's own ``run`` is the parsed ``func``."""
    return args.func(args)
