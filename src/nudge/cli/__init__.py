"""The ``nudge`` command line: ``nudge <command> ...``.

Commands:
    spherize    fit collision spheres to a mesh or to a URDF's collision meshes
    serve-esdf  fuse depth frames into a voxel ESDF and serve snapshots over ZMQ
    robots      list the built-in robots and their sphere sets
    demo        the shipped sphere-manifold policy with and without NUDGE
    bench       task benchmarks (``nudge bench sphere``, ``sphere-demos``, ``sphere-train``)
"""

from __future__ import annotations

import argparse
import sys


def _robots(args: argparse.Namespace) -> int:
    from nudge.robot.model import builtin_robots, load_robot

    for name in builtin_robots():
        r = load_robot(name)
        subsets = ", ".join(f"{k} ({len(r.sphere_subset(k))})" for k in r.subsets) or "-"
        print(f"{name:8s} n_q={r.n_q} spheres={r.n_spheres:3d} ee_link={r.ee_link:16s} subsets: {subsets}")
    return 0


def add_command(sub, name: str, help: str, module) -> argparse.ArgumentParser:
    """A sub-command whose ``module`` provides ``add_arguments(parser)`` and ``run(args)``."""
    p = sub.add_parser(name, help=help)
    module.add_arguments(p)
    p.set_defaults(func=module.run)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nudge", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="command")
    sub.required = True
    from nudge.robot import spherize_cli

    add_command(sub, "spherize", "fit collision spheres to meshes (cuRobo YAML out)", spherize_cli)
    from nudge.world import service

    add_command(sub, "serve-esdf", "live ESDF from depth frames over ZMQ (publishes snapshots)", service)
    p = sub.add_parser("robots", help="list the built-in robots")
    p.set_defaults(func=_robots)
    from nudge.bench import cli as bench_cli

    bench_cli.add_demo(sub)
    bench_cli.add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
