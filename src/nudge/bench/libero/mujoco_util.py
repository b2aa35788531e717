"""The MuJoCo helpers of the LIBERO benchmark, in one place: names, poses, subtrees, robot geoms.

Everything takes the raw ``mujoco.MjModel`` / ``mujoco.MjData`` (``task.model``,
``task.data``); an unknown name is a one-line ``ValueError`` naming it. Poses are world
frame ``[4, 4]`` (float64) from the current ``data`` (after ``mj_forward`` or a step).
:class:`~.env.LiberoTask` caches what depends on its model only (``target_body``,
``basket_body``, :attr:`~.env.LiberoTask.robot_geoms`) so that no other module stores
anything on the task.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ROBOT_PREFIXES", "body_id", "site_id", "body_name", "body_pos", "body_pose", "site_pose", "collides",
           "in_subtree", "subtree_geoms", "robot_geom_mask"]

#: body-name prefixes of robosuite's robot (the arm, ``robot0_*``, and the gripper, ``gripper0_*``)
ROBOT_PREFIXES = ("robot0_", "gripper0_")


def body_id(model, name: str) -> int:
    """The id of body ``name``; a ``ValueError`` naming it if the model has none."""
    import mujoco

    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if b < 0:
        raise ValueError(f"model has no body {name!r}")
    return int(b)


def site_id(model, name: str) -> int:
    """The id of site ``name``; a ``ValueError`` naming it if the model has none."""
    import mujoco

    s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if s < 0:
        raise ValueError(f"model has no site {name!r}")
    return int(s)


def body_name(model, b: int) -> str:
    """The name of body ``b`` (``""`` for an unnamed body)."""
    import mujoco

    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(b)) or ""


def body_pos(model, data, name: str) -> np.ndarray:
    """``[3]`` world position of body ``name`` (a copy)."""
    return data.xpos[body_id(model, name)].copy()


def _pose(xmat: np.ndarray, xpos: np.ndarray) -> np.ndarray:
    """``[4, 4]`` from MuJoCo's row-major ``xmat [9]`` and ``xpos [3]``."""
    T = np.eye(4)
    T[:3, :3] = xmat.reshape(3, 3)
    T[:3, 3] = xpos
    return T


def body_pose(model, data, name: str) -> np.ndarray:
    """``[4, 4]`` world pose of body ``name`` (from ``xpos`` / ``xmat``)."""
    b = body_id(model, name)
    return _pose(data.xmat[b], data.xpos[b])


def site_pose(model, data, name: str) -> np.ndarray:
    """``[4, 4]`` world pose of site ``name``."""
    s = site_id(model, name)
    return _pose(data.site_xmat[s], data.site_xpos[s])


def collides(model, g: int) -> bool:
    """True for a collision geom (non-zero ``contype`` or ``conaffinity``)."""
    return bool(model.geom_contype[g] or model.geom_conaffinity[g])


def in_subtree(model, b: int, root: int) -> bool:
    """True when body ``b`` is ``root`` or one of its descendants (the world body 0 is in none)."""
    b = int(b)
    while b > 0:
        if b == root:
            return True
        b = int(model.body_parentid[b])
    return False


def subtree_geoms(model, root: int | str, collision_only: bool = False) -> list[int]:
    """The geoms of body ``root``'s subtree (an id or a name), ascending; only the collision
    geoms with ``collision_only``."""
    root = body_id(model, root) if isinstance(root, str) else int(root)
    return [g for g in range(model.ngeom) if in_subtree(model, int(model.geom_bodyid[g]), root)
            and (not collision_only or collides(model, g))]


def robot_geom_mask(model) -> np.ndarray:
    """``[ngeom]`` bool: the robot's collision geoms (bodies named :data:`ROBOT_PREFIXES`)."""
    return np.array([collides(model, g) and body_name(model, int(model.geom_bodyid[g])).startswith(ROBOT_PREFIXES)
                     for g in range(model.ngeom)], dtype=bool)
