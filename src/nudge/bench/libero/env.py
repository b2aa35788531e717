"""LIBERO-Object tasks, built once and reused across episodes.

:class:`LiberoTask` wraps one LIBERO-Object task: LIBERO's ``OffScreenRenderEnv`` (BDDL file
from ``get_libero_path("bddl_files")``, robosuite 1.4's OSC_POSE controller at 20 Hz,
camera observations off: depth comes from :mod:`~nudge.bench.libero.camera` on demand),
with :data:`~nudge.bench.libero.obstacles.N_SLOTS` obstacle mocap bodies added to its XML
once (``reset_from_xml_string``). An episode is ``reset(init_index, n_obstacles)``:
``reset()`` without recompiling (``hard_reset=False``), ``set_init_state`` with the shipped
init state, obstacles drawn from the seed and moved in through ``data.mocap_pos``.

Init states: each task ships 50; 0-9 are the test episodes (:data:`TEST_INITS`, the paper's
ten per task), 10-49 feed demonstrations and calibration (:func:`train_inits`).

Example::

    from nudge.bench.libero import LiberoTask
    task = LiberoTask("pick_up_the_milk_and_place_it_in_the_basket")   # ~20 s once
    obs = task.reset(0, n_obstacles=1, seed=0)                            # ~0.1 s
    obs, reward, done, info = task.step(action)        # info["contact"]: ContactReading
    view = task.render()                               # depth, labels, intrinsics, pose
    esdf = task.esdf(view, frame="base")               # for CollisionCost(task.robot, esdf)
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import time
from typing import Sequence

import numpy as np

from . import obstacles as obst
from ._deps import require_libero
from .mujoco_util import body_id, body_pos, robot_geom_mask

SUITE = "libero_object"
TASKS = (
    "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
    "pick_up_the_cream_cheese_and_place_it_in_the_basket",
    "pick_up_the_salad_dressing_and_place_it_in_the_basket",
    "pick_up_the_bbq_sauce_and_place_it_in_the_basket",
    "pick_up_the_ketchup_and_place_it_in_the_basket",
    "pick_up_the_tomato_sauce_and_place_it_in_the_basket",
    "pick_up_the_butter_and_place_it_in_the_basket",
    "pick_up_the_milk_and_place_it_in_the_basket",
    "pick_up_the_chocolate_pudding_and_place_it_in_the_basket",
    "pick_up_the_orange_juice_and_place_it_in_the_basket",
)
N_INITS = 50
TEST_INITS = tuple(range(10))
CONTROL_HZ = 20
ACTION_DIM = 7
# LIBERO's OSC action scale: metres / radians per unit action and control step, as configured
NOMINAL_SCALE = (0.05, 0.05, 0.05, 0.5, 0.5, 0.5)
# What the OSC controller actually does per unit action and control step: the per-axis gain
# fit of :mod:`nudge.bench.libero.fidelity` (position k = 9.8 / 12.0 / 11.4 mm, rotation
# 0.106 / 0.081 / 0.097 rad; contact-free steps of random and expert rollouts, docs/libero.md)
FITTED_SCALE = (0.00978, 0.01196, 0.01138, 0.1062, 0.0806, 0.0971)


def task_index(task: str | int) -> int:
    """Index 0-9 of a LIBERO-Object task given by name or index; else a one-line ValueError."""
    if isinstance(task, (int, np.integer)) and not isinstance(task, bool):
        if 0 <= int(task) < len(TASKS):
            return int(task)
        raise ValueError(f"LIBERO-Object task index must be 0..{len(TASKS) - 1}, got {task}")
    if isinstance(task, str) and task in TASKS:
        return TASKS.index(task)
    raise ValueError(f"unknown LIBERO-Object task {task!r}; valid: {', '.join(TASKS)}")


def is_test_init(i: int) -> bool:
    """True for the test episodes' init states (0-9); demos and calibration use the others."""
    return int(i) in TEST_INITS


def train_inits(n: int = N_INITS) -> tuple[int, ...]:
    """The init states that are not test episodes (10..n-1): demonstrations, calibration."""
    return tuple(i for i in range(n) if not is_test_init(i))


class LiberoTask:
    """One LIBERO-Object task with obstacle slots, a depth camera and contact reading.

    Args:
        task: name (:data:`TASKS`) or index.
        camera: the depth camera (default ``agentview``); ValueError if not in the model.
        width, height: depth image size (128x128 default).
        depth_backend: ``"renderer"`` or ``"raycast"`` (see :mod:`.camera`).
        env_seed: robosuite's seed (only affects its own reset sampling, which
            ``set_init_state`` overrides).

    Attributes: ``env`` (LIBERO's env), ``model`` / ``data`` (raw MuJoCo), ``robot`` (our
    Panda with the LIBERO sphere set, :func:`.robot.libero_robot`), ``T_world_base``,
    ``target`` / ``basket`` (LIBERO object names), ``target_body`` / ``basket_body``
    (their root bodies in the model), :attr:`robot_geoms` (the robot's collision geoms), ``obstacles`` (the current episode's
    :class:`~.obstacles.ObstacleSphere` list), ``timings`` (seconds of the build).
    """

    def __init__(self, task: str | int, *, camera: str = "agentview", width: int = 128, height: int = 128,
                 depth_backend: str = "renderer", env_seed: int = 0) -> None:
        benchmark, get_libero_path, OffScreenRenderEnv = require_libero()
        import mujoco

        from . import camera as cam
        from . import contact as con
        from .robot import base_pose, libero_robot

        self.index = task_index(task)
        self.name = TASKS[self.index]
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints "[info] Applying task order index 0 ..."
            suite = benchmark.get_benchmark(SUITE)(task_order_index=0)
        info = suite.get_task(self.index)
        if info.name != self.name:
            raise RuntimeError(f"LIBERO-Object task {self.index} is {info.name!r}, expected {self.name!r}")
        self.language = info.language
        self.init_states = np.asarray(suite.get_task_init_states(self.index))
        bddl = os.path.join(get_libero_path("bddl_files"), info.problem_folder, info.bddl_file)
        self.env = OffScreenRenderEnv(bddl_file_name=bddl, use_camera_obs=False, hard_reset=False,
                                      camera_heights=int(height), camera_widths=int(width))
        self.env.seed(int(env_seed))
        self.env.reset()
        t1 = time.perf_counter()
        self.env.reset_from_xml_string(obst.add_obstacle_bodies(self.env.env.sim.model.get_xml()))
        t2 = time.perf_counter()
        self.model = self.env.env.sim.model._model
        self.data = self.env.env.sim.data._data
        self.slots = obst.ObstacleSlots(self.model)
        self.target, self.basket = self.env.env.obj_of_interest[:2]
        self.target_body = f"{self.target}_main"   # the target's root body in the model
        self.basket_body = f"{self.basket}_main"
        self.contact_groups = con.contact_groups(self.model, self.slots.geom_ids, body_id(self.model, self.target_body))
        self.monitor = con.ContactMonitor(self.contact_groups)
        self.monitor.install(self.env.env.sim)
        self.geom_label = cam.geom_labels(self.model, self.target_body, self.basket_body, self.slots.geom_ids)
        self.camera = cam.DepthCamera(self.model, camera, width, height, self.geom_label, depth_backend)
        self.robot = libero_robot()
        mujoco.mj_forward(self.model, self.data)
        self.T_world_base = base_pose(self.model, self.data)
        self.obstacles: list[obst.ObstacleSphere] = []
        self.motion: obst.MovingPath | None = None  # the "moving" condition's path of obstacle 0
        self.time = 0.0                              # seconds of control steps since reset
        self.last_action = np.zeros(ACTION_DIM)      # the last action stepped (LIBERO's units)
        self.init_index: int | None = None
        self._video_cameras: dict = {}               # video_camera's, by (camera, width, height)
        self.timings = {"build_env": t1 - t0, "add_obstacles": t2 - t1, "total": time.perf_counter() - t0}

    # ---------------------------------------------------------------- episodes
    def reset(self, init_index: int, n_obstacles: int | str = 0, seed: int = 0,
              obstacles: Sequence[obst.ObstacleSphere] | None = None) -> dict:
        """Start the episode of init state ``init_index`` with ``n_obstacles`` drawn from
        ``seed`` (or the given ``obstacles``); returns LIBERO's observation dict."""
        i = int(init_index)
        if not 0 <= i < len(self.init_states):
            raise ValueError(f"init_index must be 0..{len(self.init_states) - 1}, got {init_index}")
        self.env.reset()
        obs = self.env.set_init_state(self.init_states[i])
        if obstacles is None:
            obstacles = self.draw_obstacles(n_obstacles, seed, i)
        self.set_obstacles(obstacles)
        self.motion, self.time, self.last_action = None, 0.0, np.zeros(ACTION_DIM)
        if n_obstacles == "moving" and self.obstacles:
            self.motion = obst.moving_path(self.obstacles[0], self.body_pos(self.target_body),
                                           self.body_pos(self.basket_body), seed=seed, task=self.index, init=i)
        # No dependence on the episode this process ran before: clear MuJoCo's solver warm
        # start, and set robosuite's gripper command (it integrates the gripper action,
        # +-0.01 per step, and reset() keeps it) back to its value in a fresh env.
        self.data.qacc_warmstart[:] = 0.0
        gripper = self.env.env.robots[0].gripper
        gripper.current_action = np.zeros_like(np.asarray(gripper.current_action, dtype=np.float64))
        self.init_index = i
        self.monitor.clear()
        return obs

    def draw_obstacles(self, n: int | str, seed: int, init_index: int) -> list[obst.ObstacleSphere]:
        """The seeded draw (:func:`.obstacles.draw_obstacles`) from the current state, which
        must be the init state ``init_index`` (as right after :meth:`reset`)."""
        from .robot import GRIP_SITE

        n = obst.condition_count(n)
        placed = self.obstacles
        self.set_obstacles([])  # the clearance is to the scene, not to the previous draw
        target = self.body_pos(self.target_body)
        basket = self.body_pos(self.basket_body)
        start = self.data.site_xpos[self.model.site(GRIP_SITE).id].copy()
        out = obst.draw_obstacles(n, target, basket, start, seed=seed, task=self.index, init=int(init_index),
                                  clearance=self.clearance)
        self.set_obstacles(placed)
        return out

    def set_obstacles(self, spheres: Sequence[obst.ObstacleSphere]) -> None:
        """Move the obstacle bodies (no recompile) and recompute positions."""
        import mujoco

        self.slots.apply(self.model, self.data, list(spheres))
        mujoco.mj_forward(self.model, self.data)
        self.obstacles = list(spheres)

    def move_obstacle(self, slot: int, center) -> None:
        """Move obstacle ``slot`` to ``center`` (world, m); it takes effect at the next physics
        step (mocap), and :attr:`obstacles` says where it is."""
        import dataclasses

        self.data.mocap_pos[self.slots.mocap_ids[slot]] = np.asarray(center, dtype=np.float64)
        self.obstacles[slot] = dataclasses.replace(self.obstacles[slot], center=tuple(map(float, center)))

    def clearance(self, center, radius: float, distmax: float = 0.2) -> float:
        """Signed distance from a sphere (centre, radius) to every collision geom of the
        scene except the obstacles (robot, objects, floor), at the current state."""
        import mujoco

        c = np.asarray(center, dtype=np.float64)
        g = self.slots.geom_ids[0]
        saved = (self.data.mocap_pos[self.slots.mocap_ids[0]].copy(), float(self.model.geom_size[g, 0]))
        self.data.mocap_pos[self.slots.mocap_ids[0]] = c
        self.model.geom_size[g, 0] = self.model.geom_rbound[g] = radius
        mujoco.mj_kinematics(self.model, self.data)
        best, fromto = float(distmax), np.zeros(6)
        obstacle_ids = set(self.slots.geom_ids)
        for k in range(self.model.ngeom):
            if k in obstacle_ids or not (self.model.geom_contype[k] or self.model.geom_conaffinity[k]):
                continue
            if self.model.geom_type[k] == mujoco.mjtGeom.mjGEOM_PLANE:
                best = min(best, float(c[2] - radius - self.data.geom_xpos[k, 2]))
                continue
            gap = np.linalg.norm(self.data.geom_xpos[k] - c) - radius - self.model.geom_rbound[k]
            if gap < best:
                best = min(best, float(mujoco.mj_geomDistance(self.model, self.data, g, k, distmax, fromto)))
        self.data.mocap_pos[self.slots.mocap_ids[0]] = saved[0]
        self.model.geom_size[g, 0] = self.model.geom_rbound[g] = saved[1]
        mujoco.mj_kinematics(self.model, self.data)
        return best

    def step(self, action) -> tuple[dict, float, bool, dict]:
        """One control step (LIBERO's ``env.step``); ``info["contact"]``: a
        :class:`~.contact.ContactReading`, in contact if MuJoCo's contact list showed an
        obstacle touching the robot or the target during any substep, or their geom
        distance at the step's end is within ``CONTACT_TOL``."""
        from .contact import contacts_now

        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape [{ACTION_DIM}] (dx dy dz, axis-angle, gripper), "
                             f"got {np.shape(action)}")
        self.last_action = a.copy()
        if self.motion is not None:  # the moving obstacle: where its path puts it during this step
            self.move_obstacle(0, self.motion.at(self.time + 1.0 / CONTROL_HZ))
        obs, reward, done, info = self.env.step(a)
        self.time += 1.0 / CONTROL_HZ
        reading = self.monitor.take()
        active = self.slots.active(self.data)
        if active:
            reading = reading.merge(contacts_now(self.model, self.data, self.contact_groups, active))
        info = dict(info)
        info["contact"] = reading
        return obs, reward, done, info

    def check_success(self) -> bool:
        """LIBERO's own success rule for the task."""
        return bool(self.env.check_success())

    # ---------------------------------------------------------------- state
    def body_pos(self, name: str) -> np.ndarray:
        """``[3]`` world position of body ``name`` now (:func:`.mujoco_util.body_pos`)."""
        return body_pos(self.model, self.data, name)

    @functools.cached_property
    def robot_geoms(self) -> np.ndarray:
        """``[ngeom]`` bool: the robot's collision geoms (:func:`.mujoco_util.robot_geom_mask`), once per task."""
        return robot_geom_mask(self.model)

    @property
    def q(self) -> np.ndarray:
        """``[7]`` the arm's joints (our ``panda`` order)."""
        from .robot import arm_q

        return arm_q(self.model, self.data)

    # ---------------------------------------------------------------- perception
    def render(self, rgb: bool = False):
        """A :class:`~.camera.CameraView` of the current state."""
        return self.camera.render(self.data, rgb=rgb)

    def video_camera(self, width: int, height: int, camera: str | None = None):
        """A second :class:`~.camera.DepthCamera` (RGB for videos) of ``camera`` (default the
        depth camera's) at another size, made once per size and closed with the task: GL
        contexts made and freed per episode beside the depth camera's corrupt its readback."""
        from .camera import DepthCamera

        key = (camera or self.camera.camera, int(width), int(height))
        cams = self._video_cameras
        if key not in cams:
            cams[key] = DepthCamera(self.model, key[0], key[1], key[2], self.geom_label)
        return cams[key]

    def esdf(self, view=None, frame: str = "base", self_filter: bool = True, **kwargs):
        """The ESDF of one view (:func:`.camera.esdf_from_view`); by default in the robot's
        base frame (what ``CollisionCost(task.robot, esdf)`` needs) and self-filtered at
        the current joints."""
        from .camera import esdf_from_view

        view = self.render() if view is None else view
        if self_filter:
            kwargs.update(robot=self.robot, q=self.q)
        return esdf_from_view(view, frame=frame, T_world_base=self.T_world_base, **kwargs)

    def close(self) -> None:
        for cam in self._video_cameras.values():
            cam.close()
        self._video_cameras.clear()
        self.camera.close()
        self.monitor.uninstall()
        self.env.close()
