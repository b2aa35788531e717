"""The grasped object's own spheres on the hand, from the grasp until release.

The paper's robot model carries one 7 cm payload sphere on the grip site, always on. A
tall or wide object (the tomato-sauce jar, the milk carton) sticks out of it, and the
paper names that as the cause of its worst task. LIBERO ships every object's geometry, so
here the convex hull of the target's collision geoms (read from the MuJoCo model) is fitted with spheres
by :func:`nudge.robot.spherize.fit_spheres` (what ``nudge spherize`` runs) once per task,
in the object's body frame, and ride on ``panda_hand`` while the object is held.

**When an object counts as held** (:meth:`HeldObject.update`, checked at every replan):
the gripper was last commanded closed, the fingers stopped apart (opening at least
:data:`MIN_OPENING`: something is between them; an empty grip closes to about 0) and
the target's body origin lies within :data:`MAX_REACH` of the grip site. From the first
replan this holds, the object's pose in the hand frame is read from the simulator once
and kept fixed until the gripper is commanded open again (release). Before the grasp and
after the release the hand carries no payload at all (the arm, hand and finger spheres
only); the fixed payload sphere is the comparison.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_OPENING", "MAX_REACH", "MAX_SPHERES", "INFLATION", "object_mesh", "fit_object_spheres", "HeldObject"]

MIN_OPENING = 0.008   # m between the finger pads (robosuite's two finger joints summed)
MAX_REACH = 0.10      # m from the grip site to the target's body origin
MAX_SPHERES = 10
INFLATION = 0.01     # m a sphere may reach beyond the hull (covers the gaps between spheres)

_FITS: dict = {}


def object_mesh(model, data, body: str):
    """The convex hull of a body subtree's collision geoms (boxes, meshes, other shapes by
    their bounding boxes) as a ``trimesh.Trimesh`` in the body's frame: what MuJoCo's
    contacts see of the object (LIBERO's grocery items collide through a few boxes each)."""
    import mujoco
    import trimesh

    from .mujoco_util import body_id, subtree_geoms

    root = body_id(model, body)
    R0, p0 = data.xmat[root].reshape(3, 3), data.xpos[root]
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    pts = []
    for g in subtree_geoms(model, root, collision_only=True):
        R, p = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            v = model.mesh_vert[int(model.mesh_vertadr[m]):int(model.mesh_vertadr[m]) + int(model.mesh_vertnum[m])]
            local = v.astype(np.float64)
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            local = corners * model.geom_size[g]
        else:
            c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            local = c + corners * h
        pts.append(((local @ R.T + p) - p0) @ R0)
    if not pts:
        raise ValueError(f"body {body!r} has no collision geom to fit spheres to")
    return trimesh.convex.convex_hull(np.concatenate(pts))


def fit_object_spheres(task, max_spheres: int = MAX_SPHERES):
    """The target's spheres ``(centres [N, 3] in its body frame, radii [N])`` and the fit's
    report, cached per task (one fit per process)."""
    from nudge.robot.spherize import FitConfig, fit_spheres

    key = (task.index, int(max_spheres))
    if key not in _FITS:
        mesh = object_mesh(task.model, task.data, task.target_body)
        fit = fit_spheres(mesh, link="object", config=FitConfig(max_spheres=int(max_spheres), inflation=INFLATION, n_candidates=1500,
                                                                n_volume=20000))
        c = np.array([s.center for s in fit.spheres], dtype=np.float64)
        r = np.array([s.radius for s in fit.spheres], dtype=np.float64)
        _FITS[key] = (c, r, fit.report)
    return _FITS[key]


class HeldObject:
    """Attach the target's fitted spheres to ``panda_hand`` while it is held (module doc)."""

    def __init__(self, max_spheres: int = MAX_SPHERES) -> None:
        self.max_spheres = int(max_spheres)
        self.begin(None)

    def begin(self, task) -> None:
        """Before an episode: nothing held, counts zeroed."""
        self.T_hand_obj: np.ndarray | None = None
        self.held_replans = 0
        self.grasps = 0

    def update(self, task) -> bool:
        """Decide whether the target is held now (module doc); returns it."""
        from .mujoco_util import body_pose, site_pose
        from .robot import GRIP_SITE

        model, data = task.model, task.data
        closing = float(task.last_action[6]) > 0   # LIBERO's gripper action: +1 close, -1 open
        if not closing:
            self.T_hand_obj = None
            return False
        if self.T_hand_obj is not None:
            return True
        fingers = [data.qpos[model.joint(j).qposadr[0]] for j in ("gripper0_finger_joint1", "gripper0_finger_joint2")]
        opening = abs(float(fingers[0]) - float(fingers[1]))
        grip = site_pose(model, data, GRIP_SITE)[:3, 3]
        T_obj = body_pose(model, data, task.target_body)
        if opening >= MIN_OPENING and np.linalg.norm(T_obj[:3, 3] - grip) <= MAX_REACH:
            T_hand = body_pose(model, data, "robot0_right_hand")
            self.T_hand_obj = np.linalg.inv(T_hand) @ T_obj
            self.grasps += 1
        return self.T_hand_obj is not None

    def robot(self, task, base):
        """``base`` (a robot without payload) plus the object's spheres on ``panda_hand``
        while held (else ``base`` itself)."""
        from nudge.robot.spheres import CollisionSphere

        if not self.update(task):
            return base
        self.held_replans += 1
        c, r, _ = fit_object_spheres(task, self.max_spheres)
        # robosuite's hand frame is our panda_hand to 0.5 mm (robot.py); the spheres go on panda_hand
        c_hand = c @ self.T_hand_obj[:3, :3].T + self.T_hand_obj[:3, 3]
        extra = [CollisionSphere("panda_hand", tuple(map(float, ci)), float(ri)) for ci, ri in zip(c_hand, r)]
        return base.with_spheres(list(base.spheres) + extra)

    def stats(self) -> dict:
        """The episode's counts: replans with the object held, grasps."""
        return {"held_replans": self.held_replans, "grasps": self.grasps}
