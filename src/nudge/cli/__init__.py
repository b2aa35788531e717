"""The `nudge` command line: `nudge <command> ...`.

Commands:
    spherize    fit collision spheres to a mesh or to a URDF's collision meshes
    serve-esdf  fuse depth frames into a voxel ESDF and serve snapshots over ZMQ
    robots      list the built-in robots and their sphere sets
    demo        the shipped policies with NUDGE (demo sphere: the table; demo libero: a GIF)
    bench       task benchmarks (nudge bench sphere, sphere-demos, sphere-train)

Each command is a module with `add_arguments(parser)` and `run(args) -> int`. A command's
`run` raises `ValueError` (or `FileNotFoundError`) with a one-line message for bad
arguments; `main` prints it under that command's usage and exits with status 2, as
argparse does for the errors it finds itself.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from ._command import add_command

__all__ = ["add_command", "build_parser", "main"]

_DESCRIPTION = "NUDGE: whole-body obstacle avoidance for diffusion and flow policies, from the command line."


def build_parser() -> argparse.ArgumentParser:
    """The ``nudge`` parser with every command."""
    from . import bench, demo, robots, serve_esdf, spherize

    parser = argparse.ArgumentParser(prog="nudge", description=_DESCRIPTION)
    parser.set_defaults(command_parser=parser)
    sub = parser.add_subparsers(dest="command", metavar="command", required=True)
    add_command(sub, "spherize", "fit collision spheres to meshes (cuRobo YAML out)", spherize,
                description=spherize.DESCRIPTION)
    add_command(sub, "serve-esdf", "live ESDF from depth frames over ZMQ (publishes snapshots)", serve_esdf)
    add_command(sub, "robots", "list the built-in robots and their sphere sets", robots)
    add_command(sub, "demo", f"the shipped policy with and without NUDGE (table + figures, {demo.DURATION})", demo,
                description=demo.DESCRIPTION)
    add_command(sub, "bench", "task benchmarks: the sphere-manifold experiment", bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nudge`` with ``argv`` (default: the process's arguments); returns the exit status.

    Bad arguments exit with status 2 (``SystemExit``) after one error line under the usage of
    the command they were given to.
    """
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
