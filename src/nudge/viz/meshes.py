"""The robot's link meshes for the viewer, read from another package's data at view time.

The built-in robots ship kinematics and spheres, no meshes. For the built-in ``panda``,
pybullet's package data (``pybullet_data``, the ``benchmarks`` extra) holds the Panda's
meshes and the URDF that places them: :data:`MESH_SOURCES` names, per robot, that package,
its URDF and the links that have a mesh. The trace writer stores those links' poses
(:mod:`nudge.viz.trace`, ``X__poses``); the viewer reads the meshes here, nothing is copied.

To add a robot: one :class:`MeshSource` in :data:`MESH_SOURCES` under the robot's name.
"""

from __future__ import annotations

import importlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["MeshSource", "MESH_SOURCES", "mesh_links", "load_link_meshes"]


@dataclass(frozen=True)
class MeshSource:
    """Where a robot's link meshes live: ``package`` (an importable module whose directory
    holds the data), ``urdf`` (relative to it; ``package://`` mesh paths resolve against the
    URDF's directory), ``links`` (the links with a mesh, named as in the robot model) and
    ``geometry`` (``"collision"``: the URDF's small convex meshes, or ``"visual"``)."""

    package: str
    urdf: str
    links: tuple[str, ...]
    geometry: str = "collision"


MESH_SOURCES: dict[str, MeshSource] = {
    "panda": MeshSource("pybullet_data", "franka_panda/panda.urdf",
                        tuple(f"panda_link{i}" for i in range(8)) + ("panda_hand", "panda_leftfinger",
                                                                     "panda_rightfinger")),
}


def mesh_links(robot_name: str) -> tuple[str, ...]:
    """The links of robot ``robot_name`` that have a mesh (empty for a robot without a source)."""
    source = MESH_SOURCES.get(robot_name)
    return source.links if source else ()


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def load_link_meshes(robot_name: str) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], str]:
    """``({link: (vertices [V, 3] float32 in the link frame, faces [F, 3] uint32)}, why)``:
    the meshes of robot ``robot_name``'s links (:data:`MESH_SOURCES`), each moved by its
    URDF ``<origin>`` into the link frame; an empty dict and a sentence saying why when
    there is no source for the robot or its package is not installed."""
    source = MESH_SOURCES.get(robot_name)
    if source is None:
        return {}, f"no meshes for robot {robot_name!r} (meshes exist for: {', '.join(MESH_SOURCES)})"
    try:
        module = importlib.import_module(source.package)
    except ImportError:
        return {}, (f"the {robot_name} meshes come from {source.package} (pybullet: pip install -e '.[benchmarks]'), "
                    f"not installed here")
    import trimesh

    urdf = Path(module.__file__).parent / source.urdf
    root = ET.parse(urdf).getroot()
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for link in root.iter("link"):
        name = link.get("name")
        node = link.find(source.geometry)
        mesh_el = None if node is None else node.find("geometry/mesh")
        if name not in source.links or mesh_el is None:
            continue
        mesh = trimesh.load(urdf.parent / mesh_el.get("filename").removeprefix("package://"), force="mesh")
        v = np.asarray(mesh.vertices, dtype=float) * np.asarray([float(s) for s in mesh_el.get("scale", "1 1 1").split()])
        origin = node.find("origin")
        if origin is not None:
            xyz = [float(s) for s in origin.get("xyz", "0 0 0").split()]
            v = v @ _rpy_matrix([float(s) for s in origin.get("rpy", "0 0 0").split()]).T + xyz
        out[name] = (v.astype(np.float32), np.asarray(mesh.faces, dtype=np.uint32))
    missing = [n for n in source.links if n not in out]
    if missing:
        raise ValueError(f"{urdf}: no {source.geometry} mesh for the links {', '.join(missing)}")
    return out, ""
