"""Trace files: one guided sampling run, or one LIBERO episode, saved for the viewer.

A trace is one ``.npz`` file (numpy's zip of arrays, written compressed) holding a JSON
header and named arrays. Format ``nudge-trace``, version :data:`TRACE_VERSION` = 1
(docs/viewer.md has the full table)::

    __meta__            uint8 [n]   UTF-8 JSON: format, version, kind, robot, spheres,
                                    d_safe, world, title, note (and per kind, below)
    radii               [S]         collision sphere radii (m)
    link_segments       [L, 2]      pairs of indices into a config's link points

  kind "chunk" (one guided run, :func:`trace_guided_run`):
    q_t                 [n_q]       the joints the chunk is planned from
    steps               [K]         denoising step k of each estimate (K .. 1)
    q_hat, q_tilde      [K, H, n_q] every step's clean estimate decoded to joints,
                                    before and after guidance
    q_unguided, q_guided [H, n_q]   the final chunk without and with guidance (same noise)

  kind "episode" (one closed-loop LIBERO episode, nudge.bench.libero.trace):
    q                   [T, n_q]    joints at every control step (T = steps + 1, step 0 first)
    obstacles           [T, M, 4]   obstacle spheres (centre, radius) at every control step
    replan_steps        [R]         the control step each chunk was planned at
    plans               [R, H, n_q] the chunk planned at each replan, decoded to joints
    plans_unguided      [R, H, n_q] the unguided policy's chunk from the same state and noise
    esdf_voxels         [N, 3] int16, esdf_distance [N] float16, esdf_offsets [R + 1]:
                                    the voxels of each replan's ESDF within meta's
                                    esdf.max_distance (replan r: rows offsets[r]:offsets[r+1])

Every joint array ``X`` of shape ``[..., n_q]`` comes with its geometry, computed once
by the writer so the viewer needs neither torch nor the robot model: ``X__spheres
[..., S, 3]`` (float16, sphere centres), ``X__clearance [..., S]`` (float16: distance
of each sphere's surface to the world, m), ``X__links [..., P, 3]`` (float16, the link
origins and the tool point), ``X__tcp [..., 3]`` (float32, the tool point) and, for a
robot with link meshes (:data:`nudge.viz.meshes.MESH_SOURCES`: the built-in ``panda``),
``X__poses [..., M, 7]`` (float32, position then quaternion wxyz of each link in meta
``pose_links``). ``poses`` is optional: a trace written before it existed still reads
(the viewer then draws no meshes).

The world (meta ``world``): ``primitives`` (a list in the scene-file format of
:mod:`nudge.world.scene`: ``{"type": "box", "center": [...], "half_extents": [...],
"rotation": [[...]]}``, ``sphere``, ``capsule``, ``cylinder``, ``halfspace``) and, for a
:class:`~nudge.world.VoxelESDF`, its voxels within ``max_distance`` as arrays
``world_voxels [N, 3]`` (int16 indices), ``world_voxel_distance [N]`` with ``voxel_size``
and ``origin`` in meta. Everything is in the robot's base frame, metres.

:func:`load_trace` checks the header, the version and every array a kind needs, and
raises ``ValueError`` naming the file for anything else.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["TRACE_FORMAT", "TRACE_VERSION", "RunTrace", "load_trace", "save_trace", "trace_guided_run",
           "describe_world", "config_geometry", "link_segments", "pose_links", "KINDS"]

TRACE_FORMAT = "nudge-trace"
TRACE_VERSION = 1
#: The joint arrays each kind must hold (each with its geometry) and its other arrays.
KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "chunk": (("q_t", "q_hat", "q_tilde", "q_unguided", "q_guided"), ("steps",)),
    "episode": (("q", "plans", "plans_unguided"), ("obstacles", "replan_steps", "esdf_voxels", "esdf_distance",
                                                  "esdf_offsets")),
}
GEOMETRY = ("spheres", "clearance", "links", "tcp")
OPTIONAL_GEOMETRY = ("poses",)  # X__poses: only for a robot with meshes, absent in older traces
MAX_VOXELS = 200_000  # a world's voxel list in a trace (the file stays small; raise max_distance's bar instead)


@dataclass(frozen=True)
class RunTrace:
    """A loaded or freshly written trace: its JSON header ``meta`` and its named ``arrays``
    (module doc). ``kind`` is ``"chunk"`` or ``"episode"``."""

    meta: dict
    arrays: dict[str, np.ndarray] = field(repr=False)

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    def geometry(self, name: str) -> dict[str, np.ndarray]:
        """The geometry of joint array ``name``: ``spheres``, ``clearance``, ``links``, ``tcp``
        and, where the trace has them, ``poses``."""
        return {g: self.arrays[f"{name}__{g}"] for g in (*GEOMETRY, *OPTIONAL_GEOMETRY)
                if f"{name}__{g}" in self.arrays}


# -- the world ----------------------------------------------------------------------------
def _primitive(sdf) -> dict | None:
    from nudge.world import Box, Capsule, Cylinder, HalfSpace, Sphere

    if type(sdf) is Box:
        return {"type": "box", "center": sdf.center.tolist(), "half_extents": sdf.half_extents.tolist(),
                "rotation": sdf.rotation.tolist()}
    if type(sdf) is Sphere:
        return {"type": "sphere", "center": sdf.center.tolist(), "radius": sdf.radius}
    if type(sdf) is Capsule:
        return {"type": "capsule", "a": sdf.a.tolist(), "b": sdf.b.tolist(), "radius": sdf.radius}
    if type(sdf) is Cylinder:
        return {"type": "cylinder", "center": sdf.center.tolist(), "radius": sdf.radius,
                "half_height": sdf.half_height, "axis": sdf.axis.tolist()}
    if type(sdf) is HalfSpace:
        return {"type": "halfspace", "normal": sdf.normal.tolist(), "offset": sdf.offset}
    return None


def describe_world(world, max_distance: float = 0.1) -> tuple[dict, dict[str, np.ndarray]]:
    """``(meta, arrays)`` of ``world`` for a trace (module doc): analytic primitives as
    parameters (a ``Union`` is flattened), a :class:`~nudge.world.VoxelESDF` as its voxels
    within ``max_distance`` (m). ``None`` or an empty world gives no primitives.

    Raises ``ValueError`` naming the class of anything else (a ``Transform``, a user
    primitive, a live map): pass the world as one of these."""
    from nudge.world import EmptyWorld, Union, VoxelESDF

    prims: list[dict] = []
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"primitives": prims}
    stack = [] if world is None else [world]
    while stack:
        sdf = stack.pop(0)
        if isinstance(sdf, Union):
            stack[:0] = list(sdf.sdfs)
        elif isinstance(sdf, EmptyWorld):
            continue
        elif isinstance(sdf, VoxelESDF):
            if "voxel_size" in meta:
                raise ValueError("a trace holds one VoxelESDF; got a world with two")
            idx, dist = esdf_voxels(sdf, max_distance)
            arrays["world_voxels"], arrays["world_voxel_distance"] = idx, dist
            meta.update(voxel_size=sdf.voxel_size, origin=list(sdf.origin), max_distance=float(max_distance))
        elif (p := _primitive(sdf)) is not None:
            prims.append(p)
        else:
            raise ValueError(f"a trace describes Box, Sphere, Capsule, Cylinder, HalfSpace, Union and VoxelESDF "
                             f"worlds; got {type(sdf).__name__}")
    return meta, arrays


def esdf_voxels(esdf, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """The voxels of ``esdf`` whose distance is ``<= max_distance``: ``(index [N, 3] int16,
    distance [N] float16)``, at most :data:`MAX_VOXELS` (the closest)."""
    values = esdf.values.detach().cpu().double().numpy()
    idx = np.argwhere(values <= max_distance)
    dist = values[tuple(idx.T)]
    if len(dist) > MAX_VOXELS:
        keep = np.argsort(dist, kind="stable")[:MAX_VOXELS]
        idx, dist = idx[keep], dist[keep]
    return idx.astype(np.int16), dist.astype(np.float16)


# -- the robot ----------------------------------------------------------------------------
def link_segments(robot) -> tuple[list[str], np.ndarray]:
    """The robot drawn as a skeleton: ``(names [P], segments [L, 2])``: the base link, the
    first link of every moving frame and the tool point, each frame's link joined to its
    parent's and the last frame's to the tool."""
    tree = robot.tree
    first: dict[int, str] = {}
    for name, f in zip(tree.link_names, tree.link_frame.tolist()):
        first.setdefault(int(f), name)
    frames = sorted(f for f in first if f >= 0)
    names = [first[-1]] + [first[f] for f in frames] + ["tool"]
    segments = [(1 + i, 0 if tree.frame_parent[f] < 0 else 1 + frames.index(int(tree.frame_parent[f])))
                for i, f in enumerate(frames)]
    segments.append((len(names) - 1, len(frames)))
    return names, np.asarray(segments, dtype=np.int32)


def pose_links(robot) -> list[str]:
    """The links whose poses a trace stores: those with a mesh (:func:`nudge.viz.meshes.mesh_links`)."""
    from .meshes import mesh_links

    return [n for n in mesh_links(robot.name) if n in robot.link_names]


def config_geometry(robot, q, world=None) -> dict[str, np.ndarray]:
    """What the viewer draws of joints ``q [..., n_q]`` (module doc): ``spheres``,
    ``clearance`` (against ``world``; +inf where there is none), ``links``, ``tcp`` and,
    for a robot with meshes, ``poses [..., M, 7]`` (position, wxyz of :func:`pose_links`)."""
    import torch

    from nudge.rotations import matrix_to_quaternion

    q = robot.check_q(torch.as_tensor(np.asarray(q), dtype=torch.float64))
    names, _ = link_segments(robot)
    posed = pose_links(robot)
    with torch.inference_mode():
        p = robot.sphere_centers(q)
        if world is not None and not world.is_empty:
            clear = world.distance(p)[0] - robot.sphere_radii.double()
        else:
            clear = torch.full(p.shape[:-1], float("inf"), dtype=torch.float64)
        fk = robot.forward_kinematics(q)
        tcp = robot.ee_pose(q)[..., :3, 3]
        links = torch.stack([fk[n][..., :3, 3] for n in names[:-1]] + [tcp], dim=-2)
        out = {"spheres": p.numpy().astype(np.float16), "clearance": clear.numpy().astype(np.float16),
               "links": links.numpy().astype(np.float16), "tcp": tcp.numpy().astype(np.float32)}
        if posed:
            T = torch.stack([fk[n] for n in posed], dim=-3)
            out["poses"] = torch.cat([T[..., :3, 3], matrix_to_quaternion(T[..., :3, :3])], -1).numpy().astype(np.float32)
    return out


def add_joints(arrays: dict[str, np.ndarray], name: str, robot, q, world=None) -> None:
    """``arrays[name] = q`` (float32) and its geometry (``name__spheres`` ...)."""
    arrays[name] = np.asarray(q, dtype=np.float32)
    for key, value in config_geometry(robot, q, world).items():
        arrays[f"{name}__{key}"] = value


def robot_meta(robot, spheres: str) -> tuple[dict, dict[str, np.ndarray]]:
    """The header fields and arrays every trace shares about its robot."""
    names, segments = link_segments(robot)
    return ({"robot": robot.name, "spheres": spheres, "n_q": robot.n_q, "n_spheres": robot.n_spheres,
             "links": names, "pose_links": pose_links(robot)},
            {"radii": robot.sphere_radii.double().numpy().astype(np.float32), "link_segments": segments})


# -- writing and reading ------------------------------------------------------------------
def save_trace(trace: RunTrace, path: str | Path) -> Path:
    """Write ``trace`` to ``path`` (``.npz``, compressed) after checking it as
    :func:`load_trace` would; returns the path."""
    path = Path(path)
    meta = {"format": TRACE_FORMAT, "version": TRACE_VERSION, **trace.meta}
    _check(meta, trace.arrays, str(path))
    header = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, __meta__=header, **trace.arrays)
    return path


def load_trace(path: str | Path) -> RunTrace:
    """Read a trace file (module doc). Raises ``ValueError`` naming ``path`` for a file
    that is not a trace, a trace of another version, or one missing an array its kind needs."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such trace file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path}: not a trace file (a {TRACE_FORMAT} .npz): {exc}") from None
    header = arrays.pop("__meta__", None)
    if header is None or header.dtype != np.uint8 or header.ndim != 1:
        raise ValueError(f"{path}: not a trace file: no __meta__ header (a {TRACE_FORMAT} .npz)")
    try:
        meta = json.loads(header.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable trace header: {exc}") from None
    _check(meta, arrays, str(path))
    return RunTrace(meta, arrays)


def _check(meta: object, arrays: dict[str, np.ndarray], file: str) -> None:
    if not isinstance(meta, dict) or meta.get("format") != TRACE_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{file}: not a trace file: format {got!r}, expected {TRACE_FORMAT!r}")
    if meta.get("version") != TRACE_VERSION:
        raise ValueError(f"{file}: trace version {meta.get('version')!r}; this nudge reads version {TRACE_VERSION} "
                         f"(write the trace again with this version)")
    kind = meta.get("kind")
    if kind not in KINDS:
        raise ValueError(f"{file}: trace kind {kind!r}, expected one of {', '.join(KINDS)}")
    joints, other = KINDS[kind]
    need = ["radii", "link_segments", *other, *joints, *(f"{j}__{g}" for j in joints for g in GEOMETRY)]
    missing = [k for k in need if k not in arrays]
    if missing:
        raise ValueError(f"{file}: {kind} trace lacks the arrays {', '.join(missing)}")
    S = len(arrays["radii"])
    n_q = meta.get("n_q")
    for j in joints:
        q, spheres = arrays[j], arrays[f"{j}__spheres"]
        if q.ndim < 1 or q.shape[-1] != n_q or spheres.shape != (*q.shape[:-1], S, 3):
            raise ValueError(f"{file}: array {j} has shape {q.shape} and its spheres {spheres.shape}; expected "
                             f"[..., {n_q}] and [..., {S}, 3]")
        poses = arrays.get(f"{j}__poses")
        if poses is not None and poses.shape != (*q.shape[:-1], len(meta.get("pose_links", ())), 7):
            raise ValueError(f"{file}: array {j}__poses has shape {poses.shape}; expected [..., "
                             f"{len(meta.get('pose_links', ()))}, 7] (one position + wxyz per meta pose_links)")
        for g in (*GEOMETRY, *OPTIONAL_GEOMETRY):
            if f"{j}__{g}" in arrays and not np.all(np.isfinite(arrays[f"{j}__{g}"])) and g != "clearance":
                raise ValueError(f"{file}: array {j}__{g} has non-finite values")
    if not isinstance(meta.get("world"), dict) or not isinstance(meta["world"].get("primitives"), list):
        raise ValueError(f"{file}: trace header lacks world.primitives")


# -- one guided run -----------------------------------------------------------------------
def trace_guided_run(sample: Callable, guide, q_t, *, title: str = "", note: str = "",
                     spheres: str = "", max_distance: float = 0.1) -> RunTrace:
    """Trace one guided sampling run for the viewer (``kind "chunk"``, module doc).

    Args:
        sample: ``sample(guide_or_None) -> (A0 [1, H, d], trace)``: one sampling run
            (``return_trace=True``) from the SAME initial noise every call; it is called
            twice, unguided (``None``) and with ``guide``.
        guide: the :class:`nudge.Guide`; its cost's robot, world and margin and its
            decoder are the ones traced (the world must be describable: :func:`describe_world`).
        q_t: ``[n_q]`` or ``[1, n_q]`` the joints the chunk is planned from.
        title, note: shown by the viewer; ``spheres`` names the robot's sphere set.

    Every estimate is decoded with ``guide.decoder`` from ``q_t`` (cold: no warm start).
    """
    import torch

    robot, world = guide.cost.robot, guide.cost.world
    q_t = torch.as_tensor(q_t).reshape(1, -1).float()
    A_plain, _ = sample(None)
    A_guided, tr = sample(guide)
    if A_guided.shape[0] != 1:
        raise ValueError(f"trace_guided_run traces one chunk; sample returned a batch of {A_guided.shape[0]}")

    def joints(A):
        with torch.inference_mode():
            return guide.decoder(A.to(q_t.dtype), q_t)[0][0].double().numpy()

    world_meta, arrays = describe_world(world, max_distance)
    rmeta, rarrays = robot_meta(robot, spheres)
    arrays.update(rarrays)
    arrays["steps"] = np.asarray(tr.steps, dtype=np.int32)
    add_joints(arrays, "q_t", robot, q_t[0].double().numpy(), world)
    add_joints(arrays, "q_hat", robot, np.stack([joints(A) for A in tr.A0_hat]), world)
    add_joints(arrays, "q_tilde", robot, np.stack([joints(A) for A in tr.A0_tilde]), world)
    add_joints(arrays, "q_unguided", robot, joints(A_plain), world)
    add_joints(arrays, "q_guided", robot, joints(A_guided), world)
    meta = {"kind": "chunk", **rmeta, "d_safe": float(guide.cost.d_safe), "world": world_meta, "title": title,
            "note": note, "guide": repr(guide)[:500]}
    return RunTrace(meta, arrays)
