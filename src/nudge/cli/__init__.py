"""The `nudge` command line: `nudge <command> ...`.

Commands (:data:`COMMANDS`):
    spherize    fit collision spheres to a mesh or to a URDF's collision meshes
    serve-esdf  fuse depth frames into a voxel ESDF and serve snapshots over ZMQ
    robots      list the built-in robots and their sphere sets
    demo        the shipped policies with NUDGE: demo sphere (the default), demo libero
    bench       the task benchmarks' commands, from each task's nudge.bench.<task>.cli
    view        a trace (a guided chunk, a LIBERO episode) in the browser, or the demo's chunk

Each command is a :class:`~nudge.bench.kit.commands.Command` naming a module (or an object
in one) with `add_arguments(parser)` and `run(args) -> int`; that module is imported only
when its command is parsed, so `nudge --help`, `nudge bench --help` and argument errors
never import torch. A command's `run` raises `ValueError` (or `OSError`, or `ImportError`
naming the extra to install) with a one-line message for bad arguments; `main` prints it
under that command's usage and exits with status 2, as argparse does for the errors it
finds itself.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from nudge.bench.kit.commands import Command

from ._command import CommandGroup, add_commands

__all__ = ["COMMANDS", "CommandGroup", "add_commands", "build_parser", "main"]

_DESCRIPTION = "NUDGE: whole-body obstacle avoidance for diffusion and flow policies, from the command line."

COMMANDS = (
    Command("spherize", "fit collision spheres to meshes (cuRobo YAML out)", "nudge.cli.spherize"),
    Command("serve-esdf", "live ESDF from depth frames over ZMQ (binds all interfaces by default)",
            "nudge.cli.serve_esdf",
            description="Fuse depth frames received over ZMQ (PULL) into a voxel ESDF and publish snapshots (PUB) "
                        "until interrupted. Both sockets bind tcp://* by default: every network interface of this "
                        "host; give tcp://127.0.0.1:PORT to accept local senders only."),
    Command("robots", "list the built-in robots and their sphere sets", "nudge.cli.robots"),
    Command("demo", "the shipped policies with and without NUDGE: demo sphere (default; a table and figures, "
                    "seconds), demo libero (one episode as a GIF; libero extra)", "nudge.cli.demo",
            description="The shipped policies with and without NUDGE. `nudge demo` is `nudge demo sphere`; each "
                        "demo takes its own flags (`nudge demo sphere --help`, `nudge demo libero --help`)."),
    Command("bench", "the task benchmarks: sphere-manifold and LIBERO-Object runs, demonstrations, training, "
                     "studies", "nudge.cli.bench",
            description="The task benchmarks' commands, listed below; each task's are in nudge.bench.<task>.cli."),
    Command("view", "a trace in the browser (3-D, sliders over chunk and denoising steps): a file, or 'demo' "
                    "(one guided chunk of the sphere demo); viz extra", "nudge.cli.view"),
)

# command groups whose module names a DEFAULT sub-command, run when none is given (`nudge demo --episodes 5`)
_GROUPS_WITH_DEFAULT = {"demo": "nudge.cli.demo"}


def build_parser(load_all: bool = False) -> argparse.ArgumentParser:
    """The ``nudge`` parser; with ``load_all`` every command's arguments are added now
    (imports every command module; for tests and docs), otherwise on first use."""
    parser = argparse.ArgumentParser(prog="nudge", description=_DESCRIPTION)
    parser.set_defaults(command_parser=parser)
    group = add_commands(parser, COMMANDS, dest="command", metavar="command")
    if load_all:
        _load_tree(group)
    return parser


def _load_tree(group: CommandGroup) -> None:
    group.load_all()
    for sub in group.choices.values():
        for action in sub._actions:
            if isinstance(action, CommandGroup):
                _load_tree(action)


def _with_default_subcommand(argv: list[str]) -> list[str]:
    """``demo --episodes 5`` -> ``demo sphere --episodes 5`` (``demo --help`` stays the group's help)."""
    if argv and argv[0] in _GROUPS_WITH_DEFAULT:
        import importlib

        group = importlib.import_module(_GROUPS_WITH_DEFAULT[argv[0]])  # torch-free: names only
        rest = argv[1:]
        if not rest or (rest[0] not in {c.name for c in group.COMMANDS} and rest[0] not in ("-h", "--help")):
            return [argv[0], group.DEFAULT, *rest]
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nudge`` with ``argv`` (default: the process's arguments); returns the exit status.

    Bad arguments exit with status 2 (``SystemExit``) after one error line under the usage of
    the command they were given to.
    """
    argv = _with_default_subcommand(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    command_parser: argparse.ArgumentParser = args.command_parser
    if extra:
        command_parser.error(f"unrecognized arguments: {' '.join(extra)} (see '{command_parser.prog} --help')")
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, ImportError) as exc:  # bad values, files, a missing extra (says what to install)
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        command_parser.error(message)
    return 2  # not reached: error() exits


if __name__ == "__main__":
    sys.exit(main())
