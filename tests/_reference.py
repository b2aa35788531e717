"""Independent references for the tests: FK, sphere centres, closed-form SDFs, the cost, and the
third-party reference files' folder (``reference_dir``, ``NUDGE_REFERENCE_DIR``).

Nothing here imports ``nudge``. The kinematic chain is rebuilt from the URDF as parsed
by yourdfpy (joint origins, axes, types, mimic tags) and evaluated with plain torch
float64 ops (Rodrigues' formula, matrix products), so ``torch.autograd`` through it gives
gradients that owe nothing to the package's analytic Jacobians or custom autograd
Functions. Sphere data are read straight from the cuRobo-format YAML files; distances
are the textbook closed forms. The chain itself is checked against MuJoCo in
``tests/robot/test_kinematics.py`` (``test_reference_chain_matches_mujoco``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

D = torch.float64
ASSETS = Path(__file__).resolve().parents[1] / "src" / "nudge" / "robot" / "assets"

# Third-party files used for comparison only (never shipped): NVIDIA cuRobo's Panda URDF and
# spheres in ``<reference dir>/curobo_franka/``. The folder is ``shared/reference`` beside the
# repository unless the environment variable names another.
REFERENCE_ENV = "NUDGE_REFERENCE_DIR"
DEFAULT_REFERENCE_DIR = Path(__file__).resolve().parents[2] / "shared" / "reference"


def reference_dir() -> Path:
    """The reference-files folder: ``$NUDGE_REFERENCE_DIR``, else ``../shared/reference``."""
    return Path(os.environ.get(REFERENCE_ENV) or DEFAULT_REFERENCE_DIR)


def reference_file(*parts: str) -> Path:
    """``reference_dir() / parts`` (a test that reads it carries :func:`needs_reference`)."""
    return reference_dir().joinpath(*parts)


def needs_reference(*parts: str):
    """A ``skipif`` mark: skip the test when ``reference_file(*parts)`` is absent.

    The skip reason names the file and ``NUDGE_REFERENCE_DIR``, the variable to point at it.
    """
    import pytest

    path = reference_file(*parts)
    return pytest.mark.skipif(not path.is_file(), reason=f"reference file {path} absent (set {REFERENCE_ENV} "
                                                         f"to the folder holding {Path(*parts)})")


def _rotation_about(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues: ``[..., 3, 3]`` rotation by ``angle [...]`` about the unit ``axis [3]``."""
    x, y, z = axis.tolist()
    K = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=D)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3, dtype=D) + s * K + (1 - c) * (K @ K)


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: torch.Tensor  # T_parent_joint [4, 4]
    axis: torch.Tensor  # unit [3]
    mimic: tuple[str, float, float] | None  # (master, multiplier, offset)


class ReferenceChain:
    """FK of a URDF tree in torch float64, relative to its root link.

    ``joint_names`` are the free joints in URDF order: movable, not mimic, not locked.
    ``forward_kinematics(q)`` takes ``q [..., n_q]`` in that order and returns
    ``{link: T_root_link [..., 4, 4]}`` for every link.
    """

    def __init__(self, urdf: Path | str, locked: dict[str, float] | None = None) -> None:
        import yourdfpy

        model = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_scene_graph=False,
                                   build_collision_scene_graph=False).robot
        self.locked = dict(locked or {})
        self.joints: list[_Joint] = []
        for j in model.joints:
            origin = torch.eye(4, dtype=D) if j.origin is None else torch.as_tensor(j.origin, dtype=D)
            axis = torch.tensor([1.0, 0.0, 0.0], dtype=D) if j.axis is None else torch.as_tensor(j.axis, dtype=D)
            mimic = None if j.mimic is None else (j.mimic.joint, float(j.mimic.multiplier or 1.0),
                                                  float(j.mimic.offset or 0.0))
            self.joints.append(_Joint(j.name, j.type, j.parent, j.child, origin, axis / axis.norm(), mimic))
        children = {j.child for j in self.joints}
        roots = [link.name for link in model.links if link.name not in children]
        assert len(roots) == 1, roots
        self.root = roots[0]
        self.link_names = [link.name for link in model.links]
        self.joint_names = [j.name for j in self.joints
                            if j.type != "fixed" and j.mimic is None and j.name not in self.locked]

    def forward_kinematics(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        q = q.to(D)
        batch = q.shape[:-1]
        value = {n: q[..., i] for i, n in enumerate(self.joint_names)}
        for n, v in self.locked.items():
            value[n] = torch.full(batch, float(v), dtype=D)
        for j in self.joints:
            if j.mimic is not None:
                master, mult, off = j.mimic
                value[j.name] = mult * value[master] + off
        poses = {self.root: torch.eye(4, dtype=D).expand(*batch, 4, 4)}
        pending = list(self.joints)
        while pending:  # parents before children, whatever the URDF order
            rest = []
            for j in pending:
                if j.parent not in poses:
                    rest.append(j)
                    continue
                motion = torch.eye(4, dtype=D).expand(*batch, 4, 4).clone()
                if j.type in ("revolute", "continuous"):
                    motion[..., :3, :3] = _rotation_about(j.axis, value[j.name])
                elif j.type == "prismatic":
                    motion[..., :3, 3] = value[j.name][..., None] * j.axis
                elif j.type != "fixed":
                    raise NotImplementedError(j.type)
                poses[j.child] = poses[j.parent] @ j.origin @ motion
            assert len(rest) < len(pending), "URDF is not a tree"
            pending = rest
        return poses


def read_spheres(path: Path | str) -> tuple[list[str], torch.Tensor, torch.Tensor]:
    """A cuRobo-format sphere file: ``(links [S], centres_link [S, 3], radii [S])``.

    File order (link by link, sphere by sphere); entries with radius <= 0 are unused slots.
    """
    data = yaml.safe_load(Path(path).read_text())
    block = data["robot_cfg"]["kinematics"]["collision_spheres"] if "robot_cfg" in data else data["collision_spheres"]
    links, centres, radii = [], [], []
    for link, entries in block.items():
        for e in entries:
            if float(e["radius"]) > 0:
                links.append(link)
                centres.append([float(c) for c in e["center"]])
                radii.append(float(e["radius"]))
    return links, torch.tensor(centres, dtype=D), torch.tensor(radii, dtype=D)


class ReferenceRobot:
    """A chain plus its collision spheres; ``sphere_centers(q) -> [..., S, 3]``."""

    def __init__(self, urdf: Path | str, spheres: Path | str, locked: dict[str, float] | None = None,
                 ee_link: str | None = None) -> None:
        self.chain = ReferenceChain(urdf, locked)
        self.sphere_links, self.local_centers, self.sphere_radii = read_spheres(spheres)
        self.ee_link = ee_link

    @classmethod
    def builtin(cls, name: str) -> "ReferenceRobot":
        folder = ASSETS / name
        cfg = yaml.safe_load((folder / "robot.yml").read_text())
        return cls(folder / cfg["urdf"], folder / cfg["spheres"], cfg.get("locked_joints") or {},
                   cfg.get("ee_link"))

    @property
    def joint_names(self) -> list[str]:
        return self.chain.joint_names

    def forward_kinematics(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.chain.forward_kinematics(q)

    def sphere_centers(self, q: torch.Tensor) -> torch.Tensor:
        poses = self.forward_kinematics(q)
        out = []
        for link in dict.fromkeys(self.sphere_links):
            idx = [i for i, n in enumerate(self.sphere_links) if n == link]
            T = poses[link]
            c = self.local_centers[idx]  # [k, 3]
            out.append(torch.einsum("...ij,kj->...ki", T[..., :3, :3], c) + T[..., None, :3, 3])
        return torch.cat(out, dim=-2)


# ------------------------------------------------------------------ closed-form SDFs
def sphere_sdf(p: torch.Tensor, center, radius: float) -> torch.Tensor:
    """``|p - c| - r``."""
    return (p - torch.as_tensor(center, dtype=p.dtype)).norm(dim=-1) - radius


def box_sdf(p: torch.Tensor, center, half_extents, R=None) -> torch.Tensor:
    """Solid box, ``R = R_world_box``: ``|max(q, 0)| + min(max_i q_i, 0)``, ``q = |p_box| - h``."""
    local = p - torch.as_tensor(center, dtype=p.dtype)
    if R is not None:
        local = local @ torch.as_tensor(R, dtype=p.dtype)  # R^T (p - c), row vectors
    q = local.abs() - torch.as_tensor(half_extents, dtype=p.dtype)
    return q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)


def hinge_cost_per_step(centres: torch.Tensor, radii: torch.Tensor, sdf, d_safe: float) -> torch.Tensor:
    """SPEC section 3 per configuration: ``sum_j [d_safe - phi(c_j) + r_j]_+^2`` -> ``[...]``."""
    return (d_safe - sdf(centres) + radii).clamp(min=0).pow(2).sum(-1)
