"""Kinematic tree from a URDF, parsed by yourdfpy and checked here.

The tree is reduced to what batched FK needs:

- *locked* joints (fixed at a given value, e.g. the Panda's fingers) are folded into
  constant transforms, exactly like fixed joints;
- every remaining moving joint (revolute, continuous, prismatic, mimic) owns one
  *frame*: the pose of its child link. Frames are ordered so parents come first;
- every link is expressed as ``T_base_link = T_base_frame[f] @ T_frame_link``
  with ``f = -1`` for links rigidly attached to the base.

Joint values of the moving frames follow from the actuated joints ``q [n_q]`` by an
affine map ``jv = q @ M.T + b`` (identity rows for actuated joints, multiplier rows
for mimic joints).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import io
import re
import xml.etree.ElementTree as ET

import numpy as np

__all__ = ["JointInfo", "KinematicTree", "parse_urdf", "MAX_URDF_BYTES"]

_MOVING = ("revolute", "continuous", "prismatic")
_SUPPORTED = _MOVING + ("fixed",)

#: Largest URDF file :func:`parse_urdf` reads by default (32 MiB; real URDFs are a few
#: hundred kB, meshes live in their own files). Pass ``max_bytes`` to read a bigger one.
MAX_URDF_BYTES = 32 * 2**20

# Numeric joint attributes checked here: (child tag, attribute, number of values).
_NUMBERS = (("origin", "xyz", 3), ("origin", "rpy", 3), ("axis", "xyz", 3), ("limit", "lower", 1),
            ("limit", "upper", 1), ("limit", "velocity", 1), ("limit", "effort", 1),
            ("mimic", "multiplier", 1), ("mimic", "offset", 1))


@dataclass(frozen=True)
class JointInfo:
    """One actuated joint as users see it (``q`` order)."""

    name: str
    type: str  # "revolute" | "continuous" | "prismatic"
    lower: float  # -inf for continuous joints
    upper: float
    velocity: float  # rad/s or m/s; inf when the URDF gives none


@dataclass
class KinematicTree:
    """A URDF reduced for batched FK (see module doc). All arrays are float64 numpy.

    Attributes:
        name: robot name from the URDF.
        base_link: the root link; every pose is expressed in its frame.
        joints: actuated joints in ``q`` order.
        link_names: every link, parents before children.
        link_frame: ``[L]`` moving-frame index of each link (-1: base-fixed).
        T_frame_link: ``[L, 4, 4]`` constant pose of each link in its frame.
        frame_parent: ``[F]`` parent frame of each frame (-1: the base).
        T_parent_joint: ``[F, 4, 4]`` joint origin of each frame in its parent frame
            (fixed and locked joints in between are folded in).
        frame_axis: ``[F, 3]`` unit joint axis in the joint frame.
        frame_is_prismatic: ``[F]`` bool.
        frame_joint_names: ``[F]`` URDF joint name of each frame.
        q_map: ``[F, n_q]`` and ``q_offset [F]``: ``jv = q @ q_map.T + q_offset``.
    """

    name: str
    base_link: str
    joints: list[JointInfo]
    link_names: list[str]
    link_frame: np.ndarray
    T_frame_link: np.ndarray
    frame_parent: np.ndarray
    T_parent_joint: np.ndarray
    frame_axis: np.ndarray
    frame_is_prismatic: np.ndarray
    frame_joint_names: list[str]
    q_map: np.ndarray
    q_offset: np.ndarray
    locked: dict[str, float] = field(default_factory=dict)

    @property
    def n_q(self) -> int:
        return len(self.joints)


def _read_urdf(path: Path, max_bytes: int) -> bytes:
    """The file's bytes, refused above ``max_bytes`` before anything is read."""
    size = path.stat().st_size
    if size > max_bytes:
        raise ValueError(f"URDF {path} is {size / 1e6:.1f} MB, over the {max_bytes / 1e6:.1f} MB limit "
                         f"(max_bytes={max_bytes}); pass a larger max_bytes to parse_urdf / "
                         f"max_urdf_bytes to load_robot if the file is meant to be this big")
    return path.read_bytes()


_COMMENT = re.compile(rb"<!--.*?-->", re.S)


def _without_comments(data: bytes) -> bytes:
    """``data`` without its XML comments (one linear scan; yourdfpy drops them anyway).
    A file with CDATA sections is left as it is (a comment marker may sit inside one)."""
    return data if b"<![CDATA[" in data else _COMMENT.sub(b"", data)


def _check_numbers(path: Path, joint: ET.Element, name: str) -> None:
    """Every numeric attribute FK reads must be finite numbers, named by joint and attribute."""
    for tag, attr, n in _NUMBERS:
        e = joint.find(tag)
        text = None if e is None else e.get(attr)
        if text is None:
            continue
        try:
            vals = [float(v) for v in text.split()]
        except ValueError:
            vals = []
        if len(vals) != n or not all(np.isfinite(vals)):
            raise ValueError(f"malformed URDF {path}: joint {name!r} <{tag} {attr}={text!r}> must be "
                             f"{n} finite number{'s' if n > 1 else ''}")


def _check_xml(path: Path, data: bytes) -> None:
    """yourdfpy is lenient; catch what it would silently accept.

    ``data`` is parsed in one piece: linear in its size (feeding a file in chunks
    re-scans a long comment or text node at every chunk, quadratic in its length).
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ValueError(f"malformed URDF {path}: {exc}") from exc
    if root.tag != "robot":
        raise ValueError(f"malformed URDF {path}: root element is <{root.tag}>, expected <robot>")
    links = [e.get("name") for e in root.findall("link")]
    if not links or any(not n for n in links):
        raise ValueError(f"malformed URDF {path}: needs at least one <link name=...>")
    if len(set(links)) != len(links):
        raise ValueError(f"malformed URDF {path}: duplicate link names")
    known = set(links)
    for j in root.findall("joint"):
        name, jtype = j.get("name"), j.get("type")
        if not name:
            raise ValueError(f"malformed URDF {path}: a <joint> has no name")
        if jtype not in _SUPPORTED + ("floating", "planar"):
            raise ValueError(f"malformed URDF {path}: joint {name!r} has unknown type {jtype!r}")
        for tag in ("parent", "child"):
            e = j.find(tag)
            if e is None or e.get("link") not in known:
                got = None if e is None else e.get("link")
                raise ValueError(
                    f"malformed URDF {path}: joint {name!r} <{tag} link={got!r}> names no declared link"
                )
        if jtype in ("revolute", "prismatic") and j.find("limit") is None:
            raise ValueError(f"malformed URDF {path}: {jtype} joint {name!r} needs a <limit lower= upper=>")
        _check_numbers(path, j, name)


def _motion(axis: np.ndarray, value: float, prismatic: bool) -> np.ndarray:
    T = np.eye(4)
    if prismatic:
        T[:3, 3] = axis * value
    else:
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        T[:3, :3] = np.eye(3) + np.sin(value) * K + (1 - np.cos(value)) * (K @ K)
    return T


def parse_urdf(path: str | Path, locked_joints: dict[str, float] | None = None,
               max_bytes: int = MAX_URDF_BYTES) -> KinematicTree:
    """Parse ``path`` into a :class:`KinematicTree`.

    Args:
        path: URDF file. Meshes are not loaded.
        locked_joints: ``{joint name: value}`` of moving joints to hold fixed
            (radians or metres, finite); they leave ``q``.
        max_bytes: refuse a file larger than this (default :data:`MAX_URDF_BYTES`,
            32 MiB) before reading it. Parsing is linear in the file's size.

    Raises:
        ValueError: malformed XML, joints naming missing links, unsupported joint
            types (floating/planar), cycles, several roots, mimic joints naming a
            missing or locked joint, unknown locked joints, a non-finite (or
            non-numeric) joint origin ``xyz``/``rpy``, axis, limit or mimic attribute
            (naming the joint and attribute), a non-finite locked value, a file over
            ``max_bytes``.
    """
    import yourdfpy  # maintained URDF parser; imported lazily (it pulls in trimesh)

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    data = _read_urdf(path, int(max_bytes))
    _check_xml(path, data)
    locked = {}
    for name, value in dict(locked_joints or {}).items():
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = float("nan")
        if not np.isfinite(v):
            raise ValueError(f"locked joint {name!r} must be held at a finite value (radians or metres), "
                             f"got {value!r}")
        locked[name] = v
    # Comments dropped (ElementTree's default), so yourdfpy's lxml pass never meets a
    # huge one (lxml refuses comments over 10 MB and falls back to a slow recovery parse).
    urdf = yourdfpy.URDF.load(io.BytesIO(_without_comments(data)), build_scene_graph=False,
                              load_meshes=False, mesh_dir=str(path.parent))
    model = urdf.robot

    link_names_decl = [l.name for l in model.links]
    by_child = {}
    for j in model.joints:
        if j.type in ("floating", "planar"):
            raise ValueError(f"{path}: joint {j.name!r} of type {j.type!r} is not supported")
        if j.child in by_child:
            raise ValueError(f"{path}: link {j.child!r} has two parent joints")
        by_child[j.child] = j
    roots = [n for n in link_names_decl if n not in by_child]
    if len(roots) != 1:
        raise ValueError(f"{path}: expected exactly one root link, found {roots}")
    joint_by_name = {j.name: j for j in model.joints}
    for name in locked:
        if name not in joint_by_name or joint_by_name[name].type not in _MOVING:
            raise ValueError(f"locked joint {name!r} is not a moving joint of {path.name}; "
                             f"moving joints: {[j.name for j in model.joints if j.type in _MOVING]}")

    # A mimic of a locked joint is locked too, at the mimicked value.
    for j in model.joints:
        if j.mimic is not None and j.mimic.joint in locked and j.name not in locked:
            mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
            locked[j.name] = mult * locked[j.mimic.joint] + off

    children: dict[str, list] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j)

    # Breadth-first from the root: parents before children; detects cycles/orphans.
    order = [roots[0]]
    link_frame = {roots[0]: -1}
    T_frame_link = {roots[0]: np.eye(4)}
    frames: list[dict] = []
    k = 0
    while k < len(order):
        parent = order[k]
        k += 1
        for j in children.get(parent, []):
            origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
            axis = np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, dtype=float)
            if j.type in _MOVING:
                n = np.linalg.norm(axis)
                if not n > 0:
                    raise ValueError(f"{path}: joint {j.name!r} has a zero axis")
                axis = axis / n
            T_pj = T_frame_link[parent] @ origin  # joint origin in the parent's frame
            moving = j.type in _MOVING and j.name not in locked
            if moving:
                frames.append(dict(joint=j, parent=link_frame[parent], T=T_pj, axis=axis))
                link_frame[j.child] = len(frames) - 1
                T_frame_link[j.child] = np.eye(4)
            else:
                value = locked.get(j.name, 0.0)
                T_fixed = T_pj if j.type == "fixed" else T_pj @ _motion(axis, value, j.type == "prismatic")
                link_frame[j.child] = link_frame[parent]
                T_frame_link[j.child] = T_fixed
            order.append(j.child)
    if len(order) != len(link_names_decl):
        missing = sorted(set(link_names_decl) - set(order))
        raise ValueError(f"{path}: links not connected to the root {roots[0]!r}: {missing}")

    # Actuated joints: moving frames that are not mimics, in URDF declaration order.
    frame_joints = [f["joint"] for f in frames]
    actuated = [j for j in model.joints if j in frame_joints and j.mimic is None]
    q_index = {j.name: i for i, j in enumerate(actuated)}
    F, n_q = len(frames), len(actuated)
    q_map = np.zeros((F, n_q))
    q_offset = np.zeros(F)
    for f, j in enumerate(frame_joints):
        if j.mimic is None:
            q_map[f, q_index[j.name]] = 1.0
        else:
            src = j.mimic.joint
            mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
            if src in q_index:
                q_map[f, q_index[src]] = mult
                q_offset[f] = off
            else:
                raise ValueError(f"{path}: joint {j.name!r} mimics {src!r}, which is not an actuated joint")

    joints = []
    for j in actuated:
        if j.type == "continuous":
            lo, hi = -np.inf, np.inf
        else:
            lo, hi = float(j.limit.lower), float(j.limit.upper)
            if not lo <= hi:
                raise ValueError(f"{path}: joint {j.name!r} has lower limit {lo} > upper {hi}")
        vel = np.inf if j.limit is None or j.limit.velocity is None else float(j.limit.velocity)
        joints.append(JointInfo(j.name, j.type, lo, hi, vel))

    return KinematicTree(
        name=model.name,
        base_link=roots[0],
        joints=joints,
        link_names=order,
        link_frame=np.array([link_frame[n] for n in order], dtype=np.int64),
        T_frame_link=np.stack([T_frame_link[n] for n in order]),
        frame_parent=np.array([f["parent"] for f in frames], dtype=np.int64),
        T_parent_joint=np.stack([f["T"] for f in frames]) if frames else np.zeros((0, 4, 4)),
        frame_axis=np.stack([f["axis"] for f in frames]) if frames else np.zeros((0, 3)),
        frame_is_prismatic=np.array([f["joint"].type == "prismatic" for f in frames], dtype=bool),
        frame_joint_names=[j.name for j in frame_joints],
        q_map=q_map,
        q_offset=q_offset,
        locked=locked,
    )
