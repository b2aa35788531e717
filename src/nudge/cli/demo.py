"""``nudge demo [sphere|libero]``: the shipped policies with NUDGE, in seconds.

``nudge demo`` (or ``nudge demo sphere``) runs the sphere-manifold policy unguided and
with NUDGE (:mod:`nudge.bench.sphere.demo`); ``nudge demo libero`` runs one guided
LIBERO-Object episode with an obstacle and writes a GIF (:mod:`nudge.bench.libero.demo`,
needs the ``libero`` extra).
"""

from __future__ import annotations

import argparse

from nudge.bench.sphere import demo as sphere_demo

__all__ = ["DESCRIPTION", "DURATION", "add_arguments", "run"]

DURATION = sphere_demo.DURATION
DESCRIPTION = (f"{sphere_demo.DESCRIPTION} `nudge demo libero`: one NUDGE-guided LIBERO-Object episode with an "
               f"obstacle, written as a GIF (needs the libero extra; under a minute).")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from nudge.bench.libero import demo as libero_demo

    p.add_argument("scene", nargs="?", default="sphere", choices=("sphere", "libero"),
                   help="sphere (default): the sphere-manifold table and figures; libero: one LIBERO episode as a GIF")
    sphere_demo.add_arguments(p)
    libero_demo.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.scene == "libero":
        from nudge.bench.libero import demo as libero_demo

        return libero_demo.run(args)
    return sphere_demo.run(args)
