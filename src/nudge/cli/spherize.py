"""`nudge spherize`: fit collision spheres to one mesh or to a URDF's collision meshes.

Usage::

    nudge spherize MESH [--link NAME] [--transform X Y Z R P Y | 16 numbers]
                        [--max-spheres N] [--coverage 0.98] [--inflation 0.005]
                        [--seed 0] [--out spheres.yml]
    nudge spherize --urdf robot.urdf [--links a,b,c] [same settings] [--out spheres.yml]

Spheres are written in cuRobo's ``collision_spheres:`` YAML (link frames, metres) with a
header saying how they were made; the fit report is printed as a table. The URDF mode
places every ``<collision>`` element of a link (meshes scaled and moved by their
``<origin>``, boxes, cylinders, spheres) in the link frame and fits them together.
``package://pkg/path`` and relative file names are resolved against the URDF's folder
(and, for ``package://``, its parents).

This module is the ``nudge spherize`` command (:func:`add_arguments`, :func:`run`);
:func:`main` runs it on its own argument list.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from nudge.robot.fit_config import FitConfig

if TYPE_CHECKING:  # imported where used: `nudge spherize --help` and argument errors import neither torch nor trimesh
    import numpy as np
    import trimesh

    from nudge.robot.spherize import SphereFitReport

__all__ = [
    "DESCRIPTION", "add_arguments", "run", "main", "parse_transform", "read_mesh", "resolve_mesh_path",
    "urdf_collision_meshes", "format_reports",
]

DESCRIPTION = ("Fit collision spheres to one mesh (MESH) or to every link's collision geometry of a URDF "
               "(--urdf), print a coverage / over-inflation report, and write cuRobo collision_spheres YAML.")


def parse_transform(values: Sequence[float] | None) -> np.ndarray | None:
    """``T_link_mesh`` [4, 4] from 6 numbers (x y z roll pitch yaw, URDF convention:
    R = Rz(yaw) Ry(pitch) Rx(roll); metres, radians) or 16 numbers (row-major 4x4)."""
    import numpy as np
    import trimesh

    if values is None:
        return None
    v = [float(x) for x in values]
    if len(v) == 6:
        T = trimesh.transformations.euler_matrix(v[3], v[4], v[5], "sxyz")
        T[:3, 3] = v[:3]
        return T
    if len(v) == 16:
        T = np.array(v, dtype=float).reshape(4, 4)
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"--transform: last row of a 4x4 must be 0 0 0 1, got {T[3].tolist()}")
        return T
    raise ValueError(f"--transform takes 6 numbers (x y z roll pitch yaw) or 16 (4x4 row-major), got {len(v)}")


def read_mesh(path: str | Path, transform: np.ndarray | None = None) -> trimesh.Trimesh:
    """:func:`~nudge.robot.spherize.load_mesh`, with a file trimesh cannot read (``README.md``)
    a one-line ``ValueError`` naming the file and the formats it reads, not a traceback."""
    import trimesh

    from nudge.robot.spherize import load_mesh

    try:
        return load_mesh(path, transform)
    except (FileNotFoundError, ValueError):
        raise
    except Exception as exc:  # trimesh: NotImplementedError for an unknown type, parser errors for a bad file
        formats = ", ".join(sorted(trimesh.available_formats()))
        raise ValueError(f"cannot read {path}: {exc}; formats trimesh reads: {formats}") from None


def resolve_mesh_path(filename: str, urdf_dir: str | Path) -> Path:
    """Resolve a URDF mesh ``filename`` (``package://``, ``file://``, absolute or relative)."""
    urdf_dir = Path(urdf_dir).resolve()
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    tried: list[Path] = []
    if filename.startswith("package://"):
        rest = Path(filename[len("package://"):])
        tails = [rest] + ([Path(*rest.parts[1:])] if len(rest.parts) > 1 else [])
        for base in [urdf_dir, *list(urdf_dir.parents)[:3]]:
            tried.extend(base / t for t in tails)
    else:
        p = Path(filename)
        tried.append(p if p.is_absolute() else urdf_dir / p)
    for p in tried:
        if p.is_file():
            return p
    raise FileNotFoundError(f"mesh {filename!r} not found; tried: " + ", ".join(str(p) for p in tried))


def urdf_collision_meshes(urdf: str | Path, links: Sequence[str] | None = None) -> dict[str, trimesh.Trimesh]:
    """Each link's collision geometry as one mesh in that link's frame (metres).

    Args:
        urdf: path of the URDF file.
        links: link names to return (error if one is missing or has no collision
            geometry); ``None`` means every link that has collision geometry.
    """
    import numpy as np
    import trimesh
    import yourdfpy

    from nudge.robot.spherize import prepare_mesh

    urdf = Path(urdf)
    if not urdf.is_file():
        raise FileNotFoundError(f"URDF not found: {urdf}")
    robot = yourdfpy.URDF.load(str(urdf), build_scene_graph=False, load_meshes=False,
                               load_collision_meshes=False)
    names = list(links) if links is not None else [n for n, l in robot.link_map.items() if l.collisions]
    out: dict[str, trimesh.Trimesh] = {}
    for name in names:
        if name not in robot.link_map:
            raise ValueError(f"link {name!r} not in {urdf}; links: {sorted(robot.link_map)}")
        parts = []
        for col in robot.link_map[name].collisions:
            g = col.geometry
            if g.mesh is not None:
                m = read_mesh(resolve_mesh_path(g.mesh.filename, urdf.parent))
                if g.mesh.scale is not None:
                    m.apply_scale(np.broadcast_to(np.asarray(g.mesh.scale, dtype=float), (3,)))
            elif g.box is not None:
                m = trimesh.creation.box(extents=g.box.size)
            elif g.cylinder is not None:
                m = trimesh.creation.cylinder(radius=g.cylinder.radius, height=g.cylinder.length, sections=48)
            elif g.sphere is not None:
                m = trimesh.creation.icosphere(subdivisions=3, radius=g.sphere.radius)
            else:
                continue
            if col.origin is not None:
                m.apply_transform(np.asarray(col.origin, dtype=float))
            parts.append(m)
        if not parts:
            raise ValueError(f"link {name!r} of {urdf} has no collision geometry")
        out[name] = prepare_mesh(parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts))
    return out


def format_reports(reports: Sequence[SphereFitReport], total: bool = True) -> str:
    """A small fixed-width table of fit reports (lengths in mm)."""
    from nudge.robot.spherize import summarize_reports

    rows = list(reports) + ([summarize_reports(reports)] if total and len(reports) > 1 else [])
    tol_mm = rows[0].coverage_tol * 1e3 if rows else 0.0
    w = max([20] + [len(r.link) for r in rows])
    head = (f"{'link':<{w}} {'spheres':>7} {'cov@' + format(tol_mm, 'g') + 'mm':>10} {'max gap':>8} "
            f"{'over-infl':>9} {'max prot':>8} {'vol cov':>7}  solid")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.link:<{w}} {r.n_spheres:>7d} {r.coverage:>10.3f} {r.max_gap * 1e3:>6.1f}mm "
            f"{r.over_inflation:>9.3f} {r.max_protrusion * 1e3:>6.1f}mm {r.volume_coverage:>7.3f}  {r.solid}"
        )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``spherize`` arguments to ``parser`` (a subparser or a fresh parser)."""
    parser.add_argument("mesh", nargs="?", help="mesh file (any format trimesh reads); or give --urdf instead")
    parser.add_argument("--link", help="link name for the spheres (default: mesh file stem)")
    parser.add_argument("--transform", nargs="+", type=float, metavar="V",
                        help="T_link_mesh: x y z roll pitch yaw (m, rad) or 16 numbers row-major")
    parser.add_argument("--urdf", help="fit every link's collision geometry from this URDF")
    parser.add_argument("--links", help="comma-separated links for --urdf (default: all with collision)")
    d = FitConfig()
    parser.add_argument("--max-spheres", type=int, default=d.max_spheres,
                        help=f"most spheres per link (default {d.max_spheres})")
    parser.add_argument("--coverage", type=float, default=0.98,
                        help="target fraction of surface samples covered, in (0, 1] (default 0.98)")
    parser.add_argument("--inflation", type=float, default=d.inflation,
                        help=f"max reach of a sphere beyond the surface, m (default {d.inflation:g})")
    parser.add_argument("--coverage-tol", type=float, default=d.coverage_tol,
                        help=f"a surface sample within this distance of a sphere counts as covered, m "
                             f"(default {d.coverage_tol:g})")
    parser.add_argument("--min-radius", type=float, default=d.min_radius,
                        help=f"smallest sphere radius, m (default {d.min_radius:g})")
    parser.add_argument("--samples", type=int, default=d.n_surface,
                        help=f"surface samples per link (default {d.n_surface})")
    parser.add_argument("--candidates", type=int, default=d.n_candidates,
                        help=f"candidate centres per link (default {d.n_candidates})")
    parser.add_argument("--seed", type=int, default=d.seed, help=f"random seed of the samples (default {d.seed})")
    parser.add_argument("--out", default="spheres.yml",
                        help="output YAML, cuRobo collision_spheres format (default spheres.yml)")


def run(args: argparse.Namespace) -> int:
    """Run ``spherize`` with parsed ``args``; returns the exit code."""
    from nudge.robot.spheres import CollisionSphere, save_spheres
    from nudge.robot.spherize import fit_spheres

    from tqdm import tqdm

    if (args.mesh is None) == (args.urdf is None):
        raise ValueError("give exactly one of MESH or --urdf URDF")
    if args.urdf is None and args.links:
        raise ValueError("--links needs --urdf URDF (with MESH, name the link with --link)")
    if args.urdf is not None and (args.link or args.transform):
        raise ValueError("--link and --transform apply to MESH only; leave them out with --urdf")
    config = FitConfig(max_spheres=args.max_spheres, coverage=args.coverage, inflation=args.inflation,
                       coverage_tol=args.coverage_tol, min_radius=args.min_radius,
                       n_surface=args.samples, n_candidates=args.candidates, seed=args.seed)
    if args.urdf is not None:
        links = [s.strip() for s in args.links.split(",") if s.strip()] if args.links else None
        meshes = urdf_collision_meshes(args.urdf, links)
    else:
        name = args.link or Path(args.mesh).stem
        meshes = {name: read_mesh(args.mesh, parse_transform(args.transform))}
    spheres: list[CollisionSphere] = []
    reports: list[SphereFitReport] = []
    for name in tqdm(list(meshes), desc="spherize", unit="link", file=sys.stderr):
        fit = fit_spheres(meshes[name], name, config)
        spheres.extend(fit.spheres)
        reports.append(fit.report)
    argv = getattr(args, "_argv", None)
    command = "nudge spherize " + shlex.join(argv) if argv is not None else "nudge " + shlex.join(sys.argv[1:])
    header = "\n".join([
        "Collision spheres fitted by nudge's sphere fitter (nudge.robot.spherize).",
        f"command: {command}",
        f"settings: {config}",
        "report (per link: spheres, coverage, over-inflation):",
        *(f"  {r.link}: {r.n_spheres}, {r.coverage:.3f} @ {r.coverage_tol * 1e3:g} mm, {r.over_inflation:.3f}"
          for r in reports),
    ])
    save_spheres(args.out, spheres, header=header)
    print(format_reports(reports))
    print(f"wrote {len(spheres)} spheres on {len(reports)} link(s) to {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``nudge spherize`` on its own argument list (default: the process's); returns the exit status.

    A bad argument raises ``SystemExit`` carrying the one-line message, after the usage.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="nudge spherize", description=DESCRIPTION)
    add_arguments(parser)
    args = parser.parse_args(argv)
    args._argv = argv
    try:
        return run(args)
    except (ValueError, FileNotFoundError) as exc:
        parser.print_usage(sys.stderr)
        raise SystemExit(f"nudge spherize: error: {exc}") from None
