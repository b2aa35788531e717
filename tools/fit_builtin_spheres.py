"""Regenerate the built-in collision-sphere sets of nudge.

    python tools/fit_builtin_spheres.py            # both robots
    python tools/fit_builtin_spheres.py --robot panda
    python tools/fit_builtin_spheres.py --robot ur5e

Panda: runs nudge's own sphere fitter (``nudge.robot.spherize``) on the Franka Panda
collision meshes that the installed ``pybullet`` package ships
(``pybullet_data/franka_panda/meshes/collision/*.obj``), each placed in its link frame
by the ``<collision><origin>`` of pybullet's ``franka_panda/panda.urdf`` (identity for
every link except ``panda_rightfinger``, which reuses ``finger.obj`` rotated by pi about
z). pybullet's link frames equal franka_description's, and so our ``panda.urdf``'s. Links
that share a mesh file are fitted once and the spheres carried over by
``O_b @ inv(O_a)`` (the two collision origins), so left and right fingers are exact
mirror images. Writes ``src/nudge/robot/assets/panda/spheres.yml`` and
``sphere_fit_report.md`` (our set and, when ``../shared/reference/curobo_franka/franka.yml``
exists, NVIDIA cuRobo's set scored on the same meshes with the same samples).

UR5e: no UR5e collision mesh ships with an installed package, so the spheres are laid
along a primitive model of the arm written from documented geometry (see ``UR5E_SEGMENTS``
and ``src/nudge/robot/assets/ur5e/README.md``): each segment is a capsule (or the flange
cylinder) in our DH link frames, covered by spheres whose spacing is at most the capsule
radius. Writes ``src/nudge/robot/assets/ur5e/spheres.yml`` and ``sphere_fit_report.md``.

Deterministic: same package versions and seeds give the same files.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import math
import os
import sys
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from nudge.robot.spheres import CollisionSphere, load_spheres, save_spheres  # noqa: E402
from nudge.robot.spherize import (  # noqa: E402
    FitConfig, evaluate_spheres, fit_spheres, spheres_by_link, summarize_reports,
)
from nudge.cli.spherize import format_reports, urdf_collision_meshes  # noqa: E402

ASSETS = REPO / "src" / "nudge" / "robot" / "assets"
# The reference-files folder: $NUDGE_REFERENCE_DIR, else shared/reference beside the repository.
CUROBO = Path(os.environ.get("NUDGE_REFERENCE_DIR") or REPO.parent / "shared" / "reference") / "curobo_franka" / "franka.yml"
COMMAND = "python tools/fit_builtin_spheres.py"

# ----------------------------------------------------------------------------- Panda

PANDA_LINKS = [f"panda_link{i}" for i in range(8)] + ["panda_hand", "panda_leftfinger", "panda_rightfinger"]
#: One rule for every moving link: spheres reach at most 8 mm beyond the mesh and are
#: added until 80 % of the surface lies within 2 mm of a sphere (at most 12 per link).
PANDA_DEFAULT = dict(max_spheres=12, coverage=0.80, inflation=0.008, coverage_tol=0.002,
                     n_surface=4000, n_candidates=3000, seed=0)
#: Exceptions: the static base gets a fixed budget (it never moves relative to the base
#: frame and usually sits on a masked table); the 2 cm thin fingers get a tighter inflation
#: and 2 spheres each, which keeps over-inflation near cuRobo's.
PANDA_OVERRIDES = {
    "panda_link0": dict(max_spheres=4),
    "panda_leftfinger": dict(max_spheres=2, inflation=0.005),
}
EVAL = dict(coverage_tol=0.002, n_surface=20000, n_volume=200000, seed=12345)


def _panda_urdf() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def _collision_sources(urdf: Path) -> dict[str, tuple[str, np.ndarray]]:
    """link -> (mesh filename, collision origin [4, 4]) for single-mesh links."""
    import yourdfpy

    robot = yourdfpy.URDF.load(str(urdf), build_scene_graph=False, load_meshes=False,
                               load_collision_meshes=False)
    out = {}
    for name, link in robot.link_map.items():
        if len(link.collisions) == 1 and link.collisions[0].geometry.mesh is not None:
            c = link.collisions[0]
            out[name] = (c.geometry.mesh.filename, np.eye(4) if c.origin is None else np.asarray(c.origin, float))
    return out


def fit_panda() -> None:
    urdf = _panda_urdf()
    meshes = urdf_collision_meshes(urdf, PANDA_LINKS)
    sources = _collision_sources(urdf)
    spheres: list[CollisionSphere] = []
    fitted: dict[str, str] = {}  # mesh file -> first link fitted on it
    notes: dict[str, str] = {}
    for link in PANDA_LINKS:
        cfg = FitConfig(**{**PANDA_DEFAULT, **PANDA_OVERRIDES.get(link, {})})
        mesh_file, origin = sources[link]
        if mesh_file in fitted:
            first = fitted[mesh_file]
            T = origin @ np.linalg.inv(sources[first][1])
            for s in spheres_by_link(spheres)[first]:
                c = (T @ np.r_[s.center, 1.0])[:3]
                spheres.append(CollisionSphere(link, tuple(float(v) for v in c), s.radius))
            notes[link] = f"carried over from {first} by its collision origin"
        else:
            fit = fit_spheres(meshes[link], link, cfg)
            spheres.extend(fit.spheres)
            fitted[mesh_file] = link
            notes[link] = f"fitted: {_cfg_str(cfg)}"
        print(f"{link}: {notes[link]}", file=sys.stderr)

    out = ASSETS / "panda" / "spheres.yml"
    versions = f"pybullet {md.version('pybullet')}, trimesh {md.version('trimesh')}, numpy {md.version('numpy')}"
    header = "\n".join([
        "Franka Panda collision spheres: nudge's own fit (nudge.robot.spherize), link frames, metres.",
        f"Regenerate with: {COMMAND} --robot panda",
        f"Meshes: pybullet_data/franka_panda/meshes/collision/*.obj from the pybullet package ({versions});",
        "placed by the <collision><origin> of pybullet_data/franka_panda/panda.urdf. Meshes are not shipped.",
        f"Settings: {_cfg_str(FitConfig(**PANDA_DEFAULT))}; overrides: {PANDA_OVERRIDES}.",
        "Per link: " + "; ".join(f"{k}: {v}" for k, v in notes.items() if "carried" in v) + ".",
        "Fit report: sphere_fit_report.md beside this file.",
    ])
    save_spheres(out, spheres, header=header)
    ours = spheres_by_link(load_spheres(out))  # score what was written (rounded to 1 um)
    ref = spheres_by_link(load_spheres(CUROBO)) if CUROBO.is_file() else None
    rows_ours, rows_ref = [], []
    for link in PANDA_LINKS:
        rows_ours.append(evaluate_spheres(meshes[link], ours[link], link=link, **EVAL))
        if ref is not None:
            rows_ref.append(evaluate_spheres(meshes[link], ref.get(link, []), link=link, **EVAL))
    _write_panda_report(rows_ours, rows_ref, versions)
    print(format_reports(rows_ours))
    if rows_ref:
        print("cuRobo on the same meshes:\n" + format_reports(rows_ref))


def _cfg_str(cfg: FitConfig) -> str:
    return (f"max_spheres={cfg.max_spheres}, coverage={cfg.coverage}, inflation={cfg.inflation} m, "
            f"coverage_tol={cfg.coverage_tol} m, n_surface={cfg.n_surface}, "
            f"n_candidates={cfg.n_candidates}, refine_rounds={cfg.refine_rounds}, seed={cfg.seed}")


def _md_table(rows, ref=None) -> list[str]:
    head = "| link | spheres | coverage @ 2 mm | max gap (mm) | over-inflation | max protrusion (mm) | volume coverage |"
    lines = [head, "|" + "---|" * 7]
    for r in list(rows) + [summarize_reports(rows)]:
        lines.append(f"| {r.link} | {r.n_spheres} | {r.coverage:.3f} | {r.max_gap * 1e3:.1f} | "
                     f"{r.over_inflation:.3f} | {r.max_protrusion * 1e3:.1f} | {r.volume_coverage:.3f} |")
    return lines


def _write_panda_report(ours, ref, versions: str) -> None:
    t_o = summarize_reports(ours)
    lines = [
        "# Panda sphere fit report",
        "",
        f"Produced by `{COMMAND} --robot panda` ({versions}). Meshes: pybullet's Panda collision",
        "meshes in their link frames. Scored with `nudge.robot.spherize.evaluate_spheres` on "
        f"{EVAL['n_surface']} area-weighted surface samples and {EVAL['n_volume']} Monte Carlo volume",
        f"samples per link (seed {EVAL['seed']}); both sets are scored on the same samples.",
        "",
        "- coverage: fraction of the mesh surface within 2 mm of some sphere;",
        "- max gap: farthest surface sample from the union of spheres;",
        "- over-inflation: fraction of the union-of-spheres volume outside the mesh;",
        "- max protrusion: farthest any sphere reaches outside the mesh;",
        "- volume coverage: fraction of the mesh volume inside the union.",
        "",
        "Totals: spheres summed, coverage weighted by surface area, over-inflation by union",
        "volume, volume coverage by mesh volume, maxima of maxima. `panda_link6.obj` is not",
        "watertight (34 open shells), so its inside tests use its convex hull.",
        "",
        "## nudge (this folder's spheres.yml)",
        "",
        *_md_table(ours),
    ]
    if ref:
        t_r = summarize_reports(ref)
        lines += [
            "",
            "## NVIDIA cuRobo's Panda spheres (franka.yml) on the same meshes, for comparison",
            "",
            *_md_table(ref),
            "",
            "## Summary",
            "",
            "| set | spheres | coverage @ 2 mm | over-inflation | max protrusion (mm) | volume coverage |",
            "|---|---|---|---|---|---|",
            f"| nudge | {t_o.n_spheres} | {t_o.coverage:.3f} | {t_o.over_inflation:.3f} | "
            f"{t_o.max_protrusion * 1e3:.1f} | {t_o.volume_coverage:.3f} |",
            f"| cuRobo | {t_r.n_spheres} | {t_r.coverage:.3f} | {t_r.over_inflation:.3f} | "
            f"{t_r.max_protrusion * 1e3:.1f} | {t_r.volume_coverage:.3f} |",
            "",
            "cuRobo's spheres were designed for the franka_description meshes and deliberately",
            "undersize the base (two 3 cm spheres on panda_link0); its numbers here are on",
            "pybullet's copies of those meshes.",
        ]
    (ASSETS / "panda" / "sphere_fit_report.md").write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- UR5e

#: (link, start [3], end [3], radius, kind, source) in OUR URDF link frames (metres).
#: Lateral offsets run along each joint's z axis; see assets/ur5e/README.md for every number.
UR5E_SEGMENTS = [
    ("base_link", (0, 0, 0.0745), (0, 0, 0.0745), 0.0745, "sphere",
     "footprint diameter 149 mm (UR5e datasheet); centre at its radius so it touches the mounting plane"),
    ("shoulder_link", (0, 0, -0.100), (0, 0, 0.020), 0.060, "capsule",
     "base-joint housing (size 3), about the pan axis"),
    ("upper_arm_link", (0, 0, 0.038), (0, 0, 0.158), 0.060, "capsule",
     "shoulder-joint housing (size 3), about the lift axis, around the 0.138 m shoulder offset"),
    ("upper_arm_link", (0, 0, 0.138), (-0.400, 0, 0.138), 0.050, "capsule",
     "upper-arm tube: a2 = -0.425 m along -x at the 0.138 m shoulder offset"),
    ("forearm_link", (0, 0, 0.027), (0, 0, 0.147), 0.055, "capsule",
     "elbow housing (size 3), about the elbow axis, spanning the 0.131 m elbow offset"),
    ("forearm_link", (-0.010, 0, 0.007), (-0.390, 0, 0.007), 0.038, "capsule",
     "forearm tube: a3 = -0.3922 m along -x at 0.138 - 0.131 = 0.007 m"),
    ("wrist_1_link", (0, 0, -0.1463), (0, 0, -0.0063), 0.040, "capsule",
     "wrist-1 housing (size 1) about its axis, from the forearm plane to d4 = 0.1333 m"),
    ("wrist_2_link", (0, 0, -0.1197), (0, 0, 0.0003), 0.040, "capsule",
     "wrist-2 housing (size 1) about its axis, d5 = 0.0997 m"),
    ("wrist_2_link", (0, -0.020, 0.0003), (0, 0.060, 0.0003), 0.040, "capsule",
     "wrist-3 housing (size 1) on the wrist-3 axis, toward the flange (d6 = 0.0996 m)"),
    ("wrist_3_link", (0, 0, -0.0396), (0, 0, 0.0004), 0.040, "cylinder",
     "tool flange cylinder, 40 mm long, ending at the flange face (z = 0)"),
]


def _segment_spheres(link, a, b, R, kind) -> list[CollisionSphere]:
    """Spheres covering a capsule (or a flat-ended cylinder) from ``a`` to ``b`` of radius ``R``.

    Centres are evenly spaced by ``s <= R`` along the axis; radius ``sqrt(R^2 + (s/2)^2)``
    makes each pair of neighbours cover the cylinder between them; the end spheres (radius
    >= R) cover the hemispherical caps. A cylinder gets one sphere per ``<= R`` of length
    centred on its sub-segments.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = float(np.linalg.norm(b - a))
    if kind == "sphere" or L == 0.0:
        return [CollisionSphere(link, tuple(a.tolist()), R)]
    if kind == "cylinder":
        n = max(1, math.ceil(L / R - 1e-9))
        s = L / n
        t = (np.arange(n) + 0.5) / n
        r = math.hypot(R, s / 2)
    else:
        n = math.ceil(L / R - 1e-9)
        s = L / n
        t = np.arange(n + 1) / n
        r = math.hypot(R, s / 2)
    return [CollisionSphere(link, tuple(float(v) for v in a + ti * (b - a)), round(r, 6)) for ti in t]


def _segment_mesh(a, b, R, kind) -> trimesh.Trimesh:
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = float(np.linalg.norm(b - a))
    if kind == "sphere" or L == 0.0:
        return trimesh.creation.icosphere(subdivisions=4, radius=R).apply_translation(a)
    seg = np.stack([a, b])
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=R, segment=seg, sections=64)
    m = trimesh.creation.capsule(height=L, radius=R, count=[48, 48])
    m.apply_translation(-m.bounds.mean(axis=0))  # centre it, axis along z
    z = np.array([0.0, 0.0, 1.0])
    d = (b - a) / L
    T = trimesh.geometry.align_vectors(z, d)
    T[:3, 3] = (a + b) / 2
    return m.apply_transform(T)


def fit_ur5e() -> None:
    spheres: list[CollisionSphere] = []
    rows = []
    for k, (link, a, b, R, kind, _) in enumerate(UR5E_SEGMENTS):
        seg = _segment_spheres(link, a, b, R, kind)
        spheres.extend(seg)
        rows.append(evaluate_spheres(_segment_mesh(a, b, R, kind), seg, link=f"{link}[{k}] {kind}", **EVAL))
    out = ASSETS / "ur5e" / "spheres.yml"
    header = "\n".join([
        "UR5e collision spheres, link frames of this folder's ur5e.urdf (UR's DH frames), metres.",
        f"Regenerate with: {COMMAND} --robot ur5e",
        "Laid along a capsule model written from documented geometry (UR5e DH table, datasheet,",
        "ur_description offsets, MuJoCo Menagerie's hand-measured radii): see README.md beside this file",
        "and UR5E_SEGMENTS in tools/fit_builtin_spheres.py. Neighbour spacing <= capsule radius.",
        "Fit report (vs the capsule model): sphere_fit_report.md beside this file.",
    ])
    save_spheres(out, spheres, header=header)
    lines = [
        "# UR5e sphere report",
        "",
        f"Produced by `{COMMAND} --robot ur5e`. No UR5e collision mesh ships with an installed",
        "package, so the reference geometry is the capsule model in `UR5E_SEGMENTS` (sources in",
        "README.md); each row scores one segment's spheres against that segment's primitive",
        f"({EVAL['n_surface']} surface / {EVAL['n_volume']} volume samples, seed {EVAL['seed']}).",
        "Coverage is 1 by construction; over-inflation is the price of covering a cylinder with spheres.",
        "",
        *_md_table(rows),
    ]
    (ASSETS / "ur5e" / "sphere_fit_report.md").write_text("\n".join(lines) + "\n")
    print(format_reports(rows))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", choices=["panda", "ur5e", "all"], default="all")
    args = parser.parse_args(argv)
    if args.robot in ("panda", "all"):
        fit_panda()
    if args.robot in ("ur5e", "all"):
        fit_ur5e()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
