"""Our Panda model placed in the LIBERO-Object simulator.

* **Base.** The simulated Panda is robosuite's model on a mount; our ``panda`` FK is in
  the frame of ``panda_link0``, which is the simulator's body ``robot0_link0``:
  :func:`base_pose` reads ``T_world_base`` from the simulation (in LIBERO-Object a pure
  translation (-0.6, 0, 0)). Sphere centres and link poses in the world frame are
  ``T_world_base @ p_base``.
* **Joints.** ``q = qpos[robot0_joint1..7]`` in the order of ``panda_joint1..7``
  (:func:`arm_q`); the fingers of our model stay locked open (0.04 m), the simulator's
  gripper joints are not part of ``q``.
* **Tool point.** robosuite's end-effector point (``robot0_eef_pos``) is the site
  ``gripper0_grip_site``: from our ``panda_hand``, :data:`T_HAND_GRIP` (0.0965 m along
  the hand's z, a rotation of -90 degrees about z), i.e. 6.9 mm closer to the flange than
  our ``panda_hand_tcp``. :func:`grip_pose` gives it from our FK.
* **Link correspondence** (:data:`LINKS`): ``panda_link{i}`` <-> ``robot0_link{i}``,
  ``panda_hand`` <-> ``robot0_right_hand`` (the simulator's hand frame sits 0.5 mm
  closer to link 7 along z and 0.03 degrees off in yaw: a rounded quaternion in the MJCF).
* **Spheres** (:func:`libero_robot`): the built-in ``arm_hand`` subset (57 spheres: the
  seven moving links, the hand and both fingers; ``panda_link0``'s spheres are dropped
  because the base never moves, so guidance can do nothing about them, and they sit
  on the mount below the workspace) plus the paper's payload, one sphere of 7 cm
  diameter (:data:`PAYLOAD`, radius 3.5 cm) centred on the grip site: it stands for
  the held object and is always on (the cost does not know whether the gripper holds
  anything).
"""

from __future__ import annotations

import numpy as np
import torch

from .mujoco_util import body_pose, site_pose

ARM_JOINTS = tuple(f"robot0_joint{i}" for i in range(1, 8))
LINKS = {**{f"panda_link{i}": f"robot0_link{i}" for i in range(1, 8)}, "panda_hand": "robot0_right_hand"}
GRIP_SITE = "gripper0_grip_site"
BASE_BODY = "robot0_link0"
_c, _s = np.cos(np.deg2rad(-90.0)), np.sin(np.deg2rad(-90.0))
T_HAND_GRIP = np.array([[_c, -_s, 0.0, 0.0], [_s, _c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0965], [0.0, 0.0, 0.0, 1.0]])
PAYLOAD_RADIUS = 0.035
SPHERE_SUBSET = "arm_hand"


def _payload():
    from nudge.robot.spheres import Payload

    return Payload(link="panda_hand", offset=(0.0, 0.0, float(T_HAND_GRIP[2, 3])), radius=PAYLOAD_RADIUS,
                   name="held_object")


def libero_robot(payload: bool = True, spheres: str = SPHERE_SUBSET):
    """``nudge.load_robot("panda")`` with the ``arm_hand`` spheres and the payload (module doc),
    whose end effector is robosuite's grip site (``panda_hand`` with :data:`T_HAND_GRIP`,
    :meth:`nudge.Robot.with_tool`): the point LIBERO's OSC deltas move, so the EEF
    decoders and IK act on it."""
    from nudge import load_robot

    robot = load_robot("panda").with_spheres(spheres).with_tool("panda_hand", T_HAND_GRIP)
    return robot.with_payload(_payload()) if payload else robot


def base_pose(model, data) -> np.ndarray:
    """``T_world_base [4, 4]``: the world pose of ``robot0_link0`` (our ``panda_link0``)."""
    return body_pose(model, data, BASE_BODY)


def arm_q(model, data) -> np.ndarray:
    """``[7]`` the arm's joint positions (``robot0_joint1..7``), our ``panda_joint1..7``."""
    return np.array([data.qpos[model.joint(j).qposadr[0]] for j in ARM_JOINTS])


def grip_pose(robot, q, T_world_base=None) -> torch.Tensor:
    """``q [..., 7]`` -> ``[..., 4, 4]`` pose of robosuite's grip site from our FK (in the
    world frame when ``T_world_base`` is given, else in the base frame)."""
    q = torch.as_tensor(q, dtype=torch.float64)
    T = robot.link_pose(q, "panda_hand") @ torch.as_tensor(T_HAND_GRIP, dtype=q.dtype)  # = libero_robot().ee_pose
    if T_world_base is not None:
        T = torch.as_tensor(T_world_base, dtype=q.dtype) @ T
    return T


def _rot_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def fk_errors(robot, model, data, forward: bool = True) -> dict[str, tuple[float, float]]:
    """Our FK against the simulator at its current state: ``{frame: (position error m,
    rotation error deg)}`` for every link of :data:`LINKS` and the grip site.

    ``forward``: recompute the body poses from ``qpos`` first (``mj_kinematics``): after
    ``mj_step`` the poses in ``data`` belong to the state before the last integration.
    """
    if forward:
        import mujoco

        mujoco.mj_kinematics(model, data)
    T_wb = base_pose(model, data)
    q = torch.as_tensor(arm_q(model, data), dtype=torch.float64)
    fk = robot.forward_kinematics(q)
    out = {}
    for ours, sim in LINKS.items():
        T = T_wb @ fk[ours].numpy()
        S = body_pose(model, data, sim)
        out[ours] = (float(np.linalg.norm(T[:3, 3] - S[:3, 3])), _rot_deg(T[:3, :3], S[:3, :3]))
    T = grip_pose(robot, q, T_wb).numpy()
    S = site_pose(model, data, GRIP_SITE)
    out["grip_site"] = (float(np.linalg.norm(T[:3, 3] - S[:3, 3])), _rot_deg(T[:3, :3], S[:3, :3]))
    return out
