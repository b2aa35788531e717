"""The :class:`Robot`: kinematics plus collision spheres, and :func:`load_robot`.

Frames: every pose and point is in the robot's base frame (``T_base_link``,
``p_base``). Joint order is ``robot.joint_names`` (actuated joints in URDF order;
locked and mimic joints are not in ``q``).
"""

from __future__ import annotations

import functools

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
import yaml

from .._checks import FLOAT_DTYPES, check_tensor
from .description import MAX_URDF_BYTES, JointInfo, KinematicTree, parse_urdf
from .._consts import ConstCache
from .ee import EndEffector
from .kinematics import Kinematics, SphereCentersFunction
from .spheres import Payload, CollisionSphere, load_spheres, save_spheres

__all__ = ["Robot", "load_robot", "builtin_robots"]

_ASSETS = "assets"


class Robot:
    """A kinematic tree with collision spheres.

    Build with :func:`load_robot`. Robots are immutable: :meth:`with_spheres` and
    :meth:`with_payload` return new robots sharing the tree.

    Attributes:
        name: robot name.
        joint_names: actuated joints, in ``q`` order.
        link_names: every link, parents first.
        base_link: the frame all poses are expressed in.
        ee_link: the end-effector (TCP) link used by :meth:`ee_pose`.
        T_link_ee: ``[4, 4]`` a tool frame on ``ee_link`` that is the end effector
            (:meth:`with_tool`), or None (the link frame itself).
        spheres: the collision spheres, in order.
        subsets: named sphere subsets ``{name: [link, ...]}``.
        poses: named joint configurations (menagerie-style keyframes), a copy
            ``{name: {joint: value}}``, read by :meth:`pose`; a built-in robot's come from
            the ``poses:`` mapping of its ``robot.yml``.
    """

    def __init__(
        self,
        tree: KinematicTree,
        spheres: Sequence[CollisionSphere] = (),
        ee_link: str | None = None,
        subsets: dict[str, list[str]] | None = None,
        source: str | None = None,
        T_link_ee: np.ndarray | None = None,
        poses: Mapping[str, Mapping[str, float]] | None = None,
    ):
        self.tree = tree
        self.spheres: tuple[CollisionSphere, ...] = tuple(spheres)
        self.subsets = dict(subsets or {})
        self.source = source
        ee = ee_link or tree.link_names[-1]
        if ee not in tree.link_names:
            raise ValueError(f"ee_link {ee!r} is not a link of {tree.name!r}; links: {tree.link_names}")
        self.ee_link = ee
        self.T_link_ee = _check_tool(T_link_ee)
        self._poses = _check_poses(tree, poses or {})
        self.kinematics = Kinematics(tree, list(self.spheres))
        self._ee_index = tree.link_names.index(ee)
        self._link_frames = tuple(int(f) for f in tree.link_frame)
        self._T_link_ee = None if self.T_link_ee is None else ConstCache(functools.partial(_cast, self.T_link_ee))
        self._ee = EndEffector(self) if int(tree.link_frame[self._ee_index]) >= 0 else None

    # ----------------------------------------------------------------- description
    @property
    def name(self) -> str:
        return self.tree.name

    @property
    def joints(self) -> list[JointInfo]:
        return self.tree.joints

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.tree.joints]

    @property
    def n_q(self) -> int:
        return self.tree.n_q

    @property
    def link_names(self) -> list[str]:
        return self.tree.link_names

    @property
    def base_link(self) -> str:
        return self.tree.base_link

    @property
    def lower_limits(self) -> torch.Tensor:
        """``[n_q]`` float64 lower joint limits (``-inf`` for continuous joints)."""
        return torch.tensor([j.lower for j in self.tree.joints], dtype=torch.float64)

    @property
    def upper_limits(self) -> torch.Tensor:
        """``[n_q]`` float64 upper joint limits (``+inf`` for continuous joints)."""
        return torch.tensor([j.upper for j in self.tree.joints], dtype=torch.float64)

    @property
    def sphere_radii(self) -> torch.Tensor:
        """``[S]`` float64 sphere radii, metres."""
        return torch.tensor([s.radius for s in self.spheres], dtype=torch.float64)

    @property
    def sphere_links(self) -> list[str]:
        """``[S]`` the link each sphere rides on."""
        return [s.link for s in self.spheres]

    @property
    def n_spheres(self) -> int:
        return len(self.spheres)

    def radii(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """Sphere radii ``[S]`` in ``dtype`` on ``device`` (cached; for hot paths)."""
        return self.kinematics.consts(dtype, device).sphere_r

    def __repr__(self) -> str:
        return (f"Robot({self.name!r}, n_q={self.n_q}, spheres={self.n_spheres}, "
                f"ee_link={self.ee_link!r}, base_link={self.base_link!r})")

    @property
    def poses(self) -> dict[str, dict[str, float]]:
        return {name: dict(values) for name, values in self._poses.items()}

    def pose(self, name: str, dtype: torch.dtype = torch.float64,
             device: torch.device | str | None = None) -> torch.Tensor:
        """The named joint configuration ``q [n_q]`` (see :attr:`poses`), e.g. ``"ready"``.

        Raises:
            ValueError: an unknown name (lists the robot's poses), or a pose that gives no
                value for one of :attr:`joint_names` (a joint unlocked by the caller that
                the pose does not know).
        """
        if name not in self._poses:
            known = f"poses: {sorted(self._poses)}" if self._poses else "it has no named poses"
            raise ValueError(f"unknown pose {name!r} for {self.name!r}; {known}")
        values = self._poses[name]
        missing = [j for j in self.joint_names if j not in values]
        if missing:
            raise ValueError(f"pose {name!r} of {self.name!r} gives no value for joints {missing}")
        return torch.tensor([values[j] for j in self.joint_names], dtype=dtype, device=device)

    # ----------------------------------------------------------------- checks
    def check_q(self, q: object, name: str = "q") -> torch.Tensor:
        """Validate joints ``[..., n_q]`` (floating, finite); returns ``q``."""
        return check_tensor(q, name, last_dims=(self.n_q,), min_ndim=1, dtypes=FLOAT_DTYPES,
                            expected=f"[..., {self.n_q}] (joints {self.joint_names})")

    # ----------------------------------------------------------------- kinematics
    def forward_kinematics(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """``q [..., n_q]`` -> ``{link name: T_base_link [..., 4, 4]}`` for every link."""
        q = self.check_q(q)
        return dict(zip(self.link_names, self.kinematics.link_poses(q).unbind(-3)))

    def link_pose(self, q: torch.Tensor, link: str) -> torch.Tensor:
        """``q [..., n_q]`` -> ``T_base_link [..., 4, 4]`` of one link."""
        q = self.check_q(q)
        if link not in self.link_names:
            raise ValueError(f"unknown link {link!r}; links: {self.link_names}")
        return self._link_pose(q, self.link_names.index(link))

    def _link_pose(self, q: torch.Tensor, li: int) -> torch.Tensor:
        T_frame_link = self.kinematics.consts(q.dtype, q.device).T_frame_link[li]
        f = self._link_frames[li]  # a Python int: nothing numpy is read under torch.compile
        if f < 0:
            return T_frame_link.expand(*q.shape[:-1], 4, 4)
        return self.kinematics.frame_poses(q)[..., f, :, :] @ T_frame_link

    def ee_pose(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> ``T_base_ee [..., 4, 4]`` of :attr:`ee_link`."""
        return self.ee_pose_unchecked(self.check_q(q))

    def ee_pose_unchecked(self, q: torch.Tensor) -> torch.Tensor:
        """The kernel of :meth:`ee_pose` (``q [..., n_q]`` trusted: nothing checked)."""
        T = self._link_pose(q, self._ee_index)
        return T if self._T_link_ee is None else T @ self._T_link_ee(q.dtype, q.device)

    @property
    def end_effector(self) -> EndEffector:
        """Pose and Jacobian kernels of :attr:`ee_link` (:class:`~nudge.robot.ee.EndEffector`).

        Raises:
            ValueError: the EE link is fixed to the base (no joint moves it).
        """
        if self._ee is None:
            raise ValueError(f"ee_link {self.ee_link!r} of {self.name!r} is fixed to the base: "
                             f"no joint moves it, so its Jacobian and IK are undefined")
        return self._ee

    def ee_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian of :attr:`ee_link`, ``[..., 6, n_q]``, base frame.

        Rows 0-2: linear velocity of the EE origin; rows 3-5: angular velocity
        (``z_k`` for revolute ancestors, 0 for prismatic ones); zero for an EE fixed to
        the base. Computed by :meth:`EndEffector.jacobian_t` (the kernel IK uses too).
        """
        q = self.check_q(q)
        if self._ee is None:
            return q.new_zeros(*q.shape[:-1], 6, self.n_q)
        ee = self._ee
        c = ee.consts(q.dtype, q.device)
        Jt = ee.jacobian_t(c, *ee.pose(q.reshape(-1, self.n_q), c))
        return Jt.transpose(-1, -2).reshape(*q.shape[:-1], 6, self.n_q)

    def sphere_centers(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> sphere centres ``p_base [..., S, 3]``.

        Differentiable: with autograd on and ``q.requires_grad``, the backward pass
        is the analytic pull-back (:class:`~nudge.robot.kinematics.SphereCentersFunction`).
        """
        q = self.check_q(q)
        if torch.is_grad_enabled() and q.requires_grad:
            return SphereCentersFunction.apply(q, self.kinematics)
        return self.kinematics.sphere_centers_and_frames(q)[0]

    def sphere_jacobians(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> ``dp/dq [..., S, 3, n_q]`` for every sphere centre."""
        return self.kinematics.sphere_jacobians(self.check_q(q))

    def pullback(self, q: torch.Tensor, grad_centers: torch.Tensor) -> torch.Tensor:
        """``J^T g``: ``dC/dp [..., S, 3]`` at joints ``q [..., n_q]`` -> ``dC/dq [..., n_q]``."""
        q = self.check_q(q)
        check_tensor(grad_centers, "grad_centers", last_dims=(self.n_spheres, 3))
        p, T = self.kinematics.sphere_centers_and_frames(q)
        return self.kinematics.pullback(T, p, grad_centers)

    # ----------------------------------------------------------------- variants
    def sphere_subset(self, name: str) -> list[CollisionSphere]:
        """Spheres of the named subset (links listed in :attr:`subsets`)."""
        if name not in self.subsets:
            raise ValueError(f"unknown sphere subset {name!r} for {self.name!r}; "
                             f"available: {sorted(self.subsets)}")
        links = set(self.subsets[name])
        return [s for s in self.spheres if s.link in links]

    def with_spheres(self, spheres: str | Path | Iterable[CollisionSphere]) -> "Robot":
        """A robot with another sphere set: a subset name, a YAML path, or spheres.

        A string that is neither a subset nor a path (no ``/``, no ``.yml``/``.yaml``
        suffix, no such file) raises ``ValueError`` listing the subsets.
        """
        if isinstance(spheres, str) and spheres in self.subsets:
            new = self.sphere_subset(spheres)
        elif isinstance(spheres, str) and not _looks_like_path(spheres):
            raise ValueError(f"unknown sphere subset {spheres!r} for {self.name!r}: subsets are "
                             f"{sorted(self.subsets)}; or give the path of a sphere YAML file")
        elif isinstance(spheres, (str, Path)):
            new = load_spheres(spheres)
        else:
            new = list(spheres)
        return Robot(self.tree, new, self.ee_link, self.subsets, self.source, self.T_link_ee, self._poses)

    def with_payload(self, payload: Payload) -> "Robot":
        """A robot that also carries ``payload`` (extra spheres on ``payload.link``).

        The payload's spheres are reported on ``payload.link``; add ``payload.link``
        to a subset to keep them when taking subsets.
        """
        if payload.link not in self.link_names:
            raise ValueError(f"payload link {payload.link!r} is not a link of {self.name!r}")
        return Robot(self.tree, [*self.spheres, *payload.to_spheres()], self.ee_link,
                     self.subsets, self.source, self.T_link_ee, self._poses)

    def with_tool(self, link: str, T_link_tool) -> "Robot":
        """A robot whose end effector is a tool frame rigidly attached to ``link``.

        ``T_link_tool [4, 4]`` (metres; rotation orthonormal) is the tool frame in the
        link's frame, e.g. a simulator's grip site. :meth:`ee_pose`,
        :meth:`ee_jacobian`, IK and the EEF decoders then act on the tool frame; the
        spheres are unchanged.
        """
        if link not in self.link_names:
            raise ValueError(f"unknown link {link!r}; links: {self.link_names}")
        return Robot(self.tree, self.spheres, link, self.subsets, self.source, T_link_tool, self._poses)

    def save_spheres(self, path: str | Path, header: str | None = None) -> None:
        """Write this robot's spheres as a cuRobo-compatible YAML file."""
        save_spheres(path, self.spheres, header=header)


def _looks_like_path(s: str) -> bool:
    p = Path(s)
    return p.exists() or p.suffix.lower() in (".yml", ".yaml") or "/" in s or "\\" in s


def _check_tool(T) -> np.ndarray | None:
    """``T_link_ee`` as a float64 ``[4, 4]`` rigid transform, or None."""
    if T is None:
        return None
    T = np.array(T.detach().cpu().numpy() if isinstance(T, torch.Tensor) else T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"T_link_tool must be a finite [4, 4] transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6 or \
            np.abs(T[3] - [0, 0, 0, 1]).max() > 0:
        raise ValueError("T_link_tool must be a rigid transform: orthonormal rotation (det 1) and last row 0 0 0 1")
    return T


def _check_poses(tree: KinematicTree, poses: Mapping[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """``{name: {joint: value}}`` checked (finite numbers within the joints' limits), copied.

    A pose may also name joints that are not in ``q`` (locked ones); only the robot's
    actuated joints are checked against their limits.
    """
    limits = {j.name: (j.lower, j.upper) for j in tree.joints}
    out = {}
    for name, values in poses.items():
        if not isinstance(name, str) or not isinstance(values, Mapping):
            raise ValueError(f"pose {name!r} of {tree.name!r} must be a name and a {{joint: value}} mapping")
        clean = {}
        for joint, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"pose {name!r} of {tree.name!r}: joint {joint!r} = {v!r} is not a finite number")
            if joint in limits and not limits[joint][0] <= v <= limits[joint][1]:
                lo, hi = limits[joint]
                raise ValueError(f"pose {name!r} of {tree.name!r}: joint {joint!r} = {v} is outside "
                                 f"its limits [{lo}, {hi}]")
            clean[str(joint)] = float(v)
        out[name] = clean
    return out


def _builtin_poses(name: str, joints: list[JointInfo], meta: dict) -> dict[str, dict[str, float]]:
    """The ``poses:`` mapping of a built-in's ``robot.yml`` as ``{name: {joint: value}}``.

    Each pose lists one value per joint of ``joints``, the built-in's default ``q`` (its own
    ``locked_joints``), in ``q`` order; the locked joints keep their ``robot.yml`` values,
    so a pose still applies when the caller unlocks them.
    """
    poses = meta.get("poses") or {}
    if not poses:
        return {}
    locked = meta.get("locked_joints") or {}
    out = {}
    for pose, values in poses.items():
        if not isinstance(values, list) or len(values) != len(joints):
            raise ValueError(f"pose {pose!r} in {name!r}'s robot.yml must list {len(joints)} values "
                             f"(joints {[j.name for j in joints]}), got {values!r}")
        out[pose] = {**dict(zip((j.name for j in joints), values)), **locked}
    return out


def _cast(T: np.ndarray, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(T, dtype=dtype, device=device)


# --------------------------------------------------------------------- loading
def builtin_robots() -> list[str]:
    """Names of the robots shipped in ``nudge/robot/assets``."""
    root = resources.files("nudge.robot") / _ASSETS
    return sorted(p.name for p in root.iterdir() if (p / "robot.yml").is_file())


def _builtin_dir(name: str) -> Path:
    return Path(str(resources.files("nudge.robot") / _ASSETS / name))


def load_robot(
    name_or_urdf: str | Path,
    spheres: str | Path | Iterable[CollisionSphere] | None = None,
    ee_link: str | None = None,
    locked_joints: dict[str, float] | None = None,
    payload: Payload | None = None,
    max_urdf_bytes: int = MAX_URDF_BYTES,
) -> Robot:
    """Load a built-in robot by name (``"panda"``, ``"ur5e"``) or any URDF file.

    Args:
        name_or_urdf: built-in name (see :func:`builtin_robots`) or a URDF path.
        spheres: ``None`` (built-in default set; no spheres for a bare URDF), a
            subset name of a built-in robot (``"arm"``), a cuRobo-style YAML path,
            or a list of :class:`CollisionSphere`.
        ee_link: end-effector link (default: the built-in's TCP, else the last link).
        locked_joints: ``{joint: value}`` held fixed and removed from ``q``
            (default for built-ins: their ``robot.yml``, e.g. the Panda's fingers open).
        payload: an object held by the robot, added as extra spheres.
        max_urdf_bytes: refuse a URDF file larger than this (default 32 MiB,
            :data:`nudge.robot.description.MAX_URDF_BYTES`).

    Raises:
        ValueError: unknown built-in name (lists the available ones), malformed URDF
            (non-finite numbers included, naming the joint and attribute), a URDF over
            ``max_urdf_bytes``, a non-finite locked joint value, a sphere file that is
            unreadable or holds non-finite numbers, spheres on a missing link, unknown
            ``ee_link`` or subset (lists the subsets), a built-in's named pose with the
            wrong number of values or outside the joint limits.
    """
    subsets: dict[str, list[str]] = {}
    name = str(name_or_urdf)
    if not name.endswith(".urdf") and not Path(name).exists():
        if name not in builtin_robots():
            raise ValueError(f"unknown robot {name!r}: give a URDF path or one of {builtin_robots()}")
        folder = _builtin_dir(name)
        meta = yaml.safe_load((folder / "robot.yml").read_text())
        tree = parse_urdf(folder / meta["urdf"],
                          meta.get("locked_joints") or {} if locked_joints is None else locked_joints,
                          max_bytes=max_urdf_bytes)
        if meta.get("subsets") and (folder / meta["subsets"]).is_file():
            subsets = yaml.safe_load((folder / meta["subsets"]).read_text()).get("subsets", {})
        wants_default = spheres is None or (isinstance(spheres, str) and spheres in subsets)
        default = load_spheres(folder / meta["spheres"]) if wants_default and meta.get("spheres") else []
        ee_link = ee_link or meta.get("ee_link")
        default_joints = (tree if locked_joints is None else
                          parse_urdf(folder / meta["urdf"], meta.get("locked_joints") or {})).joints
        poses = _builtin_poses(name, default_joints, meta)
        source = name
    else:
        tree = parse_urdf(name, locked_joints, max_bytes=max_urdf_bytes)
        default = []
        poses = {}
        source = name
    robot = Robot(tree, default, ee_link, subsets, source, poses=poses)
    if spheres is not None:
        robot = robot.with_spheres(spheres)
    if payload is not None:
        robot = robot.with_payload(payload)
    return robot
