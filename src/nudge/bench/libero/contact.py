"""Contact between the robot (or the target object) and the obstacles, from MuJoCo itself.

Never from the guidance spheres: two independent readings of the simulator's own
geometry (the Panda's collision meshes, the gripper's pads, the object's collision geoms):

* :func:`contacts_now`: ``mj_geomDistance`` between every obstacle geom and every
  watched collision geom (after a bounding-sphere prefilter), at the current state.
  In contact when the signed distance is ``<= tol`` (:data:`CONTACT_TOL`, 0.1 mm):
  touching (distance ~0) and penetrating (negative) count, 1 mm apart does not.
* :class:`ContactMonitor`: MuJoCo's contact list ``data.contact`` read after every physics
  substep of a control step (25 at 500 Hz / 20 Hz), so a brush that the arm makes and
  leaves within one control step is still counted.

A control step is "in contact" (the paper's CR counts these steps) when either reading
says so. Watched geoms: every collision geom (``contype`` or ``conaffinity`` non-zero) of
the robot's bodies (``robot0_*``, ``gripper0_*``) and of the target object (held or not:
the obstacles float 10 cm or more above the floor, so the object meets one only when
carried).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mujoco_util import collides, in_subtree, robot_geom_mask

CONTACT_TOL = 1e-4


@dataclass(frozen=True)
class ContactGroups:
    """Geom ids: ``obstacle [N]``, ``robot [R]``, ``object [O]`` (collision geoms only)."""

    obstacle: np.ndarray
    robot: np.ndarray
    object: np.ndarray

    @property
    def watched(self) -> np.ndarray:
        return np.concatenate([self.robot, self.object])


@dataclass
class ContactReading:
    """``robot``/``object``: an obstacle touches a robot geom / the target object;
    ``min_distance``: the smallest signed distance between an obstacle and a watched
    geom seen (``inf`` when all are beyond the prefilter); ``pairs``: ``(obstacle geom,
    other geom, distance)`` names of the pairs in contact."""

    robot: bool = False
    object: bool = False
    min_distance: float = float("inf")
    pairs: list = field(default_factory=list)

    @property
    def any(self) -> bool:
        return self.robot or self.object

    def merge(self, other: "ContactReading") -> "ContactReading":
        return ContactReading(self.robot or other.robot, self.object or other.object,
                              min(self.min_distance, other.min_distance), self.pairs + other.pairs)


def contact_groups(model, obstacle_geoms, target_root_body: int) -> ContactGroups:
    """Collision geoms of the robot (:func:`~.mujoco_util.robot_geom_mask`) and of the
    target (the subtree of ``target_root_body``)."""
    is_robot = robot_geom_mask(model)
    robot = [g for g in range(model.ngeom) if is_robot[g]]
    obj = [g for g in range(model.ngeom) if not is_robot[g] and collides(model, g)
           and in_subtree(model, int(model.geom_bodyid[g]), target_root_body)]
    return ContactGroups(np.asarray(obstacle_geoms, dtype=np.int64), np.asarray(robot, dtype=np.int64),
                         np.asarray(obj, dtype=np.int64))


def contacts_now(model, data, groups: ContactGroups, active=None, tol: float = CONTACT_TOL,
                 distmax: float = 0.05) -> ContactReading:
    """Signed geom distances (``mj_geomDistance``) from the obstacles to the watched geoms.

    ``active``: obstacle slots to check (default all); distances beyond ``distmax`` are
    not resolved (``min_distance`` is then ``>= distmax`` or ``inf``). Needs positions
    (``mj_forward`` or a step) of the current state.
    """
    import mujoco

    out = ContactReading()
    obst = groups.obstacle if active is None else groups.obstacle[list(active)]
    watched = groups.watched
    n_robot = len(groups.robot)
    if len(obst) == 0 or len(watched) == 0:
        return out
    fromto = np.zeros(6)
    wpos, wr = data.geom_xpos[watched], model.geom_rbound[watched]
    for go in obst:
        centre_gap = np.linalg.norm(wpos - data.geom_xpos[go], axis=1) - wr - model.geom_rbound[go]
        for k in np.flatnonzero(centre_gap < distmax):
            g = int(watched[k])
            d = float(mujoco.mj_geomDistance(model, data, int(go), g, distmax, fromto))
            out.min_distance = min(out.min_distance, d)
            if d <= tol:
                if k < n_robot:
                    out.robot = True
                else:
                    out.object = True
                out.pairs.append((mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(go)),
                                  mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g), d))
    return out


def contacts_in_data(data, groups: ContactGroups, tol: float = CONTACT_TOL) -> ContactReading:
    """MuJoCo's own contact list (``data.contact``, from the last collision pass)."""
    out = ContactReading()
    n = int(data.ncon)
    if n == 0:
        return out
    geom = data.contact.geom[:n]
    dist = data.contact.dist[:n]
    a_obst = np.isin(geom[:, 0], groups.obstacle)
    b_obst = np.isin(geom[:, 1], groups.obstacle)
    other = np.where(a_obst, geom[:, 1], geom[:, 0])
    hit = (a_obst ^ b_obst) & (dist <= tol)
    if not hit.any():
        return out
    out.robot = bool(np.isin(other[hit], groups.robot).any())
    out.object = bool(np.isin(other[hit], groups.object).any())
    if out.robot or out.object:
        out.min_distance = float(dist[hit].min())
    return out


class ContactMonitor:
    """Accumulates :func:`contacts_in_data` over the substeps of one control step.

    :meth:`install` wraps the robosuite simulation's ``step`` (one MuJoCo step) so that
    every substep is read; :meth:`take` returns the accumulated reading and starts the
    next control step.
    """

    def __init__(self, groups: ContactGroups) -> None:
        self.groups = groups
        self._acc = ContactReading()
        self._orig = None

    def install(self, sim) -> None:
        if self._orig is not None:
            raise RuntimeError("ContactMonitor is already installed")
        orig = sim.step
        data = sim.data._data

        def step(*args, **kwargs):
            orig(*args, **kwargs)
            r = contacts_in_data(data, self.groups)
            if r.any:
                self._acc = self._acc.merge(r)

        self._orig = (sim, orig)
        sim.step = step

    def uninstall(self) -> None:
        if self._orig is not None:
            sim, orig = self._orig
            sim.step = orig
            self._orig = None

    def clear(self) -> None:
        self._acc = ContactReading()

    def take(self) -> ContactReading:
        r, self._acc = self._acc, ContactReading()
        return r
