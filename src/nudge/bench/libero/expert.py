"""A scripted, obstacle-free expert for the 10 LIBERO-Object tasks.

It reads the simulator's state (the end effector, the target's and the basket's poses from
LIBERO's observations, the target's collision geometry from the model at the episode's
start) and drives robosuite's OSC_POSE controller through LIBERO's normalized delta
actions ``[dx, dy, dz, rx, ry, rz, gripper]`` (position x0.05 m, axis-angle x0.5 rad,
gripper -1 open / +1 close). Phases::

    hover  above the target (approach height, xy offset)
    descend  to the grasp height (the object's top minus a depth, never into the floor)
    grasp  close the gripper, hold still
    lift  straight up to the carry height (the held object clears the basket's rim)
    carry  above the basket (xy offset), at the carry height
    lower  into the basket (the object's bottom a few cm above the basket's floor)
    release  open the gripper, wait until LIBERO's success rule holds

The orientation is held at the episode's initial one (gripper pointing down; its fingers
close along the world y axis, across every LIBERO-Object item). Position actions are a
saturated proportional law ``a = clip(k (goal - eef), -v, v)`` plus smooth (AR(1)) noise;
a phase ends when the end effector is within its tolerance of the goal (or after a
timeout). A missed grasp (the fingers closed on nothing, or the object did not rise
with the hand) goes back to ``hover`` (at most :data:`MAX_RETRIES` times).

**Variation.** :func:`draw_params` draws an episode's :class:`ExpertParams` (approach and
basket offsets, heights, gain, speed limit, noise, dwell times) from
``numpy.random.default_rng([seed, task, init, variant])``; the noise sequence comes from the same
generator. Given (seed, task, init, variant) an episode is deterministic (see :func:`run_expert`).
``spread="wide"`` (:func:`draw_params_wide`) widens every range (carry heights, approach and
release offsets, speeds, dwell).

**DART-style collection** (:class:`Collection`): disturbances are injected into the
*executed* actions while the expert labels the clean corrective action it would command
from the disturbed state (the recorded ``actions`` are the labels; the executed ones are
kept beside them). The disturbance is an AR(1) process on the position deltas (std
``dart`` in LIBERO's normalized units, coefficient ``dart_rho``: at the controller's
gain of about 1.2 cm per unit and step, ``dart = 0.3`` drifts the hand by 1-3 cm over a
few steps before the expert pulls it back) plus, with probability ``pushes`` per episode,
one larger push during the carry: a few steps of a full-scale delta up (+z) or sideways
(horizontal, random direction), 3-9 cm. Its generator is
``default_rng([seed, task, init, variant, 1])``, separate from the expert's own, so a
collection without disturbances draws exactly what it drew before. With a disturbance the
label is the expert's noise-free action and its own AR(1) noise is executed with the
disturbance.

Example::

    from nudge.bench.libero import LiberoTask
    from nudge.bench.libero.expert import run_expert
    task = LiberoTask(0)
    ep = run_expert(task, init_index=10, seed=0)   # Episode: actions, observations, success
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch

__all__ = ["ExpertParams", "ScriptedExpert", "Episode", "Collection", "Disturbance", "SPREADS", "draw_params",
           "draw_params_wide", "run_expert", "object_geometry", "PHASES", "MAX_STEPS", "MAX_RETRIES"]

PHASES = ("hover", "descend", "grasp", "lift", "carry", "lower", "release")
MAX_STEPS = 400
MAX_RETRIES = 2
SETTLE_STEPS = 10  # no-op steps before the expert starts: LIBERO's items pop out of the floor and settle
NOOP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
FLOOR_CLEARANCE = 0.015  # grip site above the floor at the lowest (the fingers reach 1.4 cm below it)
APPROACH_XY = 0.03  # descend to the hover point only within this xy distance of it
BASKET_FLOOR_GAP = 0.05  # object's bottom above the basket's bottom when released
OPEN, CLOSE = -1.0, 1.0
POS_SCALE, ROT_SCALE = 0.05, 0.5


@dataclass(frozen=True)
class ExpertParams:
    """One episode's draw (all lengths in metres, world frame)."""

    approach_offset: tuple[float, float] = (0.0, 0.0)  # hover point's xy offset from the grasp point
    grasp_offset: tuple[float, float] = (0.0, 0.0)  # grasp point's xy offset from the object's centre
    hover_height: float = 0.08  # hover above the object's top
    grasp_depth: float = 0.03  # grasp height below the object's top
    carry_margin: float = 0.05  # held object's bottom above the basket's rim while carrying
    basket_offset: tuple[float, float] = (0.0, 0.0)  # release point's xy offset from the basket's centre
    release_gap: float = BASKET_FLOOR_GAP  # object's bottom above the basket's bottom at release
    gain: float = 20.0  # normalized action per metre of error
    vmax: float = 1.0  # speed limit (normalized action)
    noise: float = 0.03  # std of the AR(1) noise on position actions
    noise_rho: float = 0.7  # its AR(1) coefficient
    grasp_steps: int = 12  # dwell with the gripper closing
    release_steps: int = 10  # dwell with the gripper opening before moving on
    tol: float = 0.01  # waypoint tolerance (m)
    tol_grasp: float = 0.006  # tolerance at the grasp point (m)


# The ranges each spread draws from, in draw order: (low, high) for uniform floats, and the
# integer dwell times as (low, high) with high exclusive (``rng.integers``).
_DEFAULT = dict(approach=0.02, grasp=(0.004, 0.003), hover=(0.05, 0.10), depth=(0.025, 0.04), carry=(0.04, 0.08),
                basket=0.02, release=(0.04, 0.07), gain=(15.0, 25.0), vmax=(0.7, 1.0), noise=(0.0, 0.06),
                noise_rho=(0.5, 0.85), grasp_steps=(10, 16), release_steps=(8, 14))
_WIDE = dict(approach=0.04, grasp=(0.005, 0.004), hover=(0.04, 0.14), depth=(0.025, 0.045), carry=(0.02, 0.16),
             basket=0.03, release=(0.03, 0.09), gain=(10.0, 30.0), vmax=(0.5, 1.0), noise=(0.0, 0.08),
             noise_rho=(0.5, 0.9), grasp_steps=(8, 20), release_steps=(6, 18))


def _draw(rng: np.random.Generator, r: dict) -> ExpertParams:
    """One episode's parameters from the ranges ``r`` (:data:`_DEFAULT` or :data:`_WIDE`)."""
    u = rng.uniform
    ang = u(0, 2 * np.pi)
    rad = u(0.0, r["approach"])
    return ExpertParams(
        approach_offset=(float(rad * np.cos(ang)), float(rad * np.sin(ang))),
        grasp_offset=(float(u(-r["grasp"][0], r["grasp"][0])), float(u(-r["grasp"][1], r["grasp"][1]))),
        hover_height=float(u(*r["hover"])),
        grasp_depth=float(u(*r["depth"])),
        carry_margin=float(u(*r["carry"])),
        basket_offset=(float(u(-r["basket"], r["basket"])), float(u(-r["basket"], r["basket"]))),
        release_gap=float(u(*r["release"])),
        gain=float(u(*r["gain"])),
        vmax=float(u(*r["vmax"])),
        noise=float(u(*r["noise"])),
        noise_rho=float(u(*r["noise_rho"])),
        grasp_steps=int(rng.integers(*r["grasp_steps"])),
        release_steps=int(rng.integers(*r["release_steps"])),
    )


def draw_params(rng: np.random.Generator) -> ExpertParams:
    """An episode's parameters (module doc: the variation the demonstrations carry)."""
    return _draw(rng, _DEFAULT)


def draw_params_wide(rng: np.random.Generator) -> ExpertParams:
    """A wider spread than :func:`draw_params`: carry heights (the held object 2-16 cm over
    the basket's rim), hover heights, approach (up to 4 cm) and basket (+-3 cm) offsets,
    release heights, gains and speed limits (0.5-1.0), dwell times."""
    return _draw(rng, _WIDE)


SPREADS = {"default": draw_params, "wide": draw_params_wide}


@dataclass(frozen=True)
class Collection:
    """How demonstrations are collected (module doc, "DART-style collection").

    ``dart``: std of the AR(1) disturbance on the executed position deltas (LIBERO units,
    0 = none); ``dart_rho``: its coefficient; ``pushes``: probability of one larger push
    during the carry per episode; ``spread``: a key of :data:`SPREADS`. The default is
    today's collection (no disturbance, the default spread)."""

    dart: float = 0.0
    dart_rho: float = 0.8
    pushes: float = 0.0
    spread: str = "default"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dart) and 0.0 <= self.dart <= 1.0):
            raise ValueError(f"dart (the disturbance's std in LIBERO units) must be in [0, 1], got {self.dart!r}")
        if not (np.isfinite(self.dart_rho) and 0.0 <= self.dart_rho < 1.0):
            raise ValueError(f"dart_rho must be in [0, 1), got {self.dart_rho!r}")
        if not (np.isfinite(self.pushes) and 0.0 <= self.pushes <= 1.0):
            raise ValueError(f"pushes (a probability per episode) must be in [0, 1], got {self.pushes!r}")
        if self.spread not in SPREADS:
            raise ValueError(f"spread must be one of {', '.join(SPREADS)}, got {self.spread!r}")

    @property
    def disturbed(self) -> bool:
        return self.dart > 0 or self.pushes > 0

    @property
    def is_default(self) -> bool:
        return self == Collection()

    def to_dict(self) -> dict:
        return asdict(self)


class Disturbance:
    """The executed-action disturbance of one DART episode (module doc); ``rng`` its own generator.

    :meth:`__call__` ``(phase, eef [3]) -> [3]`` is added to the executed position deltas
    of each step. The push (if the episode draws one) starts 0-8 steps into the carry phase
    (``lift`` or ``carry``) and lasts 3-7 steps at full scale: up, or sideways in a random
    horizontal direction."""

    def __init__(self, c: Collection, rng: np.random.Generator) -> None:
        self.c, self.rng = c, rng
        self.state = np.zeros(3)
        self.push_dir = None
        if c.pushes > 0 and rng.uniform() < c.pushes:
            if rng.uniform() < 0.4:
                self.push_dir = np.array([0.0, 0.0, 1.0])
            else:
                a = rng.uniform(0, 2 * np.pi)
                self.push_dir = np.array([np.cos(a), np.sin(a), 0.0])
            self.push_delay, self.push_len = int(rng.integers(0, 9)), int(rng.integers(3, 8))
        self.carry_t = 0
        self.pushed = []  # the steps of the push

    def __call__(self, phase: str, step: int) -> np.ndarray:
        c = self.c
        self.state = c.dart_rho * self.state + np.sqrt(1 - c.dart_rho ** 2) * c.dart * self.rng.standard_normal(3)
        d = self.state.copy()
        if self.push_dir is not None and phase in ("lift", "carry"):
            k = self.carry_t - self.push_delay
            self.carry_t += 1
            if 0 <= k < self.push_len:
                self.pushed.append(step)
                return self.push_dir.copy()  # the push replaces the noise: a full-scale delta
        return d


# --------------------------------------------------------------------------- geometry
def object_geometry(model, data, body: str) -> dict:
    """World AABB of a body's meshes (visual and collision; vertices posed at the current
    state), or of its collision geoms' boxes where it has no mesh: ``{"lo", "hi", "center"}``.

    Call it after the objects have settled (:data:`SETTLE_STEPS`): LIBERO's init states
    leave some items slightly inside the floor, and they pop up during the first steps.
    """
    import mujoco

    from .mujoco_util import subtree_geoms

    pts, boxes = [], []
    for g in subtree_geoms(model, body):
        R = data.geom_xmat[g].reshape(3, 3)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            a, n = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            pts.append(model.mesh_vert[a:a + n] @ R.T + data.geom_xpos[g])
        elif model.geom_contype[g] or model.geom_conaffinity[g]:
            c = data.geom_xpos[g] + R @ model.geom_aabb[g, :3]
            h = np.abs(R) @ model.geom_aabb[g, 3:]
            boxes.append(np.stack([c - h, c + h]))
    if pts:
        v = np.concatenate(pts)
        lo, hi = v.min(0), v.max(0)
    elif boxes:
        b = np.stack(boxes)
        lo, hi = b[:, 0].min(0), b[:, 1].max(0)
    else:
        raise ValueError(f"body {body!r} has no geometry")
    lo = lo.astype(np.float64).copy()
    lo[2] = max(lo[2], 0.0)
    return {"lo": lo, "hi": hi.astype(np.float64), "center": 0.5 * (lo + hi)}


def body_vertices(model, data, body: str, collision_only: bool = False, max_points: int = 3000) -> np.ndarray:
    """``[N, 3]`` world positions of a body subtree's mesh vertices (every k-th, at most
    ``max_points``) and the corners of its box / other geoms' bounding boxes."""
    import mujoco

    from .mujoco_util import subtree_geoms

    pts = []
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    for g in subtree_geoms(model, body):
        coll = bool(model.geom_contype[g] or model.geom_conaffinity[g])
        if collision_only and not coll:
            continue
        R = data.geom_xmat[g].reshape(3, 3)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            a, n = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            pts.append(model.mesh_vert[a:a + n].astype(np.float64) @ R.T + data.geom_xpos[g])
        elif coll:
            c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            pts.append((c + corners * h) @ R.T + data.geom_xpos[g])
    if not pts:
        return np.zeros((0, 3))
    v = np.concatenate(pts)
    return v[:: max(1, len(v) // max_points)]


def _rotz(th: float) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


YAWS = tuple(np.deg2rad(np.arange(-90, 90, 15)))
MAX_GRASP_WIDTH = 0.072  # across the fingers (the Panda opens to 8 cm)
YAW_CLEARANCE = 0.015  # keep yaw 0 when the hand clears the other items by this much


def choose_yaw(grip_pts_site: np.ndarray, R0: np.ndarray, grasp_p: np.ndarray, target_pts: np.ndarray,
               others: np.ndarray) -> tuple[float, float]:
    """The gripper yaw (about world z, from the initial orientation ``R0``) for a grasp at
    ``grasp_p``: the object must fit between the fingers (:data:`MAX_GRASP_WIDTH` across
    them) and the hand, lowered from above, must clear the other items' vertices
    ``others [M, 3]``. Yaw 0 when it clears them by :data:`YAW_CLEARANCE`, else the
    candidate of :data:`YAWS` with the largest clearance. Returns ``(yaw, clearance)``."""
    best = None
    for th in sorted(YAWS, key=abs):
        R = _rotz(th) @ R0
        finger_axis = R @ np.array([1.0, 0.0, 0.0])  # the grip site's x: the fingers' closing axis
        w = target_pts[:, :2] @ finger_axis[:2]
        if w.max() - w.min() > MAX_GRASP_WIDTH:
            continue
        g = grip_pts_site @ R.T + grasp_p
        if len(others):
            d = np.linalg.norm(g[:, None, :2] - others[None, :, :2], axis=-1)
            above = others[None, :, 2] >= g[:, None, 2] - 0.005
            clr = float(np.where(above, d, np.inf).min())
        else:
            clr = float("inf")
        if th == 0.0 and clr >= YAW_CLEARANCE:
            return 0.0, clr
        if best is None or clr > best[1] + 1e-9:
            best = (float(th), clr)
    return best if best is not None else (0.0, float("nan"))


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """robosuite's quaternion ``[4]`` (xyzw, any non-zero norm) -> ``R [3, 3]`` (float64),
    through :func:`nudge.rotations.quaternion_to_matrix` (wxyz)."""
    from nudge.rotations import quaternion_to_matrix

    x, y, z, w = (float(v) for v in q)
    return quaternion_to_matrix(torch.tensor([w, x, y, z], dtype=torch.float64)).numpy()


def rotation_log(R: np.ndarray) -> np.ndarray:
    """``Log(R) [3]``: the rotation vector of ``R [3, 3]`` (:func:`nudge.rotations.matrix_to_axis_angle`)."""
    from nudge.rotations import matrix_to_axis_angle

    return matrix_to_axis_angle(torch.as_tensor(np.asarray(R, dtype=np.float64))).numpy()


# --------------------------------------------------------------------------- the expert
class ScriptedExpert:
    """The phase machine of one episode (module doc).

    Args:
        target_geom, basket_geom: :func:`object_geometry` of the target and the basket at
            the episode's start.
        eef_quat0: the initial ``robot0_eef_quat`` (xyzw), the orientation held.
        params: :class:`ExpertParams`; rng: the episode's generator (noise).
        target, basket: LIBERO object names (the observation keys ``<name>_pos``).
        yaw: the grasp's rotation about world z from the initial orientation (:func:`choose_yaw`).
    """

    def __init__(self, target: str, basket: str, target_geom: dict, basket_geom: dict, eef_quat0,
                 params: ExpertParams, rng: np.random.Generator, yaw: float = 0.0) -> None:
        self.target, self.basket, self.p, self.rng = target, basket, params, rng
        self.R0 = quat_xyzw_to_matrix(eef_quat0)
        self.yaw = float(yaw)
        self.R_goal = _rotz(self.yaw) @ self.R0
        self.tgeom, self.bgeom = target_geom, basket_geom
        self.phase, self.t_phase, self.retries = "hover", 0, 0
        self.noise = np.zeros(3)
        self.grasp_z = self.hang = None
        self.obj_z0 = None
        self.log: list[str] = []
        self._plan_grasp(target_geom)

    def _plan_grasp(self, g: dict) -> None:
        p = self.p
        top = float(g["hi"][2])
        self.top = top
        self.grasp_z = max(top - p.grasp_depth, FLOOR_CLEARANCE)
        self.hang = self.grasp_z - float(g["lo"][2])  # object's bottom below the grip site
        self.grasp_xy = g["center"][:2] + np.asarray(p.grasp_offset)

    def _goto(self, eef, goal) -> np.ndarray:
        p = self.p
        self.noise = p.noise_rho * self.noise + np.sqrt(1 - p.noise_rho ** 2) * p.noise * self.rng.standard_normal(3)
        self.clean_pos = np.clip(p.gain * (goal - eef), -p.vmax, p.vmax)  # the label of a DART episode
        return np.clip(p.gain * (goal - eef) + self.noise, -p.vmax, p.vmax)

    def _set(self, phase: str) -> None:
        self.log.append(phase)
        self.phase, self.t_phase = phase, 0

    def act(self, obs: dict) -> np.ndarray:
        """The action ``[7]`` for the observation ``obs`` (LIBERO's dict)."""
        p = self.p
        eef = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        R = quat_xyzw_to_matrix(obs["robot0_eef_quat"])
        obj = np.asarray(obs[f"{self.target}_pos"], dtype=np.float64)
        bsk = np.asarray(obs[f"{self.basket}_pos"], dtype=np.float64)
        fingers = float(obs["robot0_gripper_qpos"][0] - obs["robot0_gripper_qpos"][1])
        if self.obj_z0 is None:
            self.start(obs)
        # the target may have been nudged: follow its centre's motion since the start
        grasp_xy = self.grasp_xy + (obj[:2] - self._obj_xy0)
        basket_top = float(self.bgeom["hi"][2])
        carry_z = max(basket_top + self.hang + p.carry_margin, self.top + p.hover_height)
        release_xy = self.bgeom["center"][:2] + (bsk[:2] - self._bxy0) + np.asarray(p.basket_offset)
        release_z = float(self.bgeom["lo"][2]) + p.release_gap + self.hang
        grip = OPEN
        self.t_phase += 1
        ph = self.phase
        if ph == "hover":
            goal = np.r_[grasp_xy + np.asarray(p.approach_offset), self.top + p.hover_height]
            if np.linalg.norm(goal[:2] - eef[:2]) > APPROACH_XY:
                goal[2] = max(goal[2], eef[2])  # over the object first, then down
            if np.linalg.norm(goal - eef) < p.tol or self.t_phase > 120:
                self._set("descend")
        elif ph == "descend":
            goal = np.r_[grasp_xy, self.grasp_z]
            if np.linalg.norm(goal - eef) < p.tol_grasp or self.t_phase > 60:
                self._set("grasp")
        elif ph == "grasp":
            goal = np.r_[grasp_xy, self.grasp_z]
            grip = CLOSE
            if self.t_phase >= p.grasp_steps:
                if fingers < 0.004 and self.retries < MAX_RETRIES:  # closed on nothing
                    self.retries += 1
                    self._set("hover")
                    grip = OPEN
                else:
                    self._set("lift")
        elif ph == "lift":
            goal = np.r_[eef[:2] if self.t_phase == 1 else self._lift_xy, carry_z]
            if self.t_phase == 1:
                self._lift_xy = eef[:2].copy()
            grip = CLOSE
            if self.t_phase > 15 and float(obj[2]) < self.obj_z0 + 0.02 and self.retries < MAX_RETRIES:
                self.retries += 1  # the object stayed on the floor
                self._set("hover")
                grip = OPEN
            elif abs(carry_z - eef[2]) < p.tol or self.t_phase > 80:
                self._set("carry")
        elif ph == "carry":
            goal = np.r_[release_xy, carry_z]
            grip = CLOSE
            if np.linalg.norm(goal - eef) < p.tol or self.t_phase > 120:
                self._set("lower")
        elif ph == "lower":
            goal = np.r_[release_xy, release_z]
            grip = CLOSE
            if np.linalg.norm(goal - eef) < p.tol or self.t_phase > 60:
                self._set("release")
        else:  # release, then back up
            grip = OPEN
            if self.t_phase <= p.release_steps:
                goal = np.r_[release_xy, release_z]
            else:
                goal = np.r_[release_xy, carry_z]
        a = np.zeros(7)
        a[:3] = self._goto(eef, goal)
        a[3:6] = np.clip(3.0 * rotation_log(self.R_goal @ R.T), -0.5, 0.5)
        a[6] = grip
        self.clean = a.copy()
        self.clean[:3] = self.clean_pos
        return a

    def start(self, obs: dict) -> None:
        """Record the episode's initial object and basket positions (call once, before act)."""
        self._obj_xy0 = np.asarray(obs[f"{self.target}_pos"], dtype=np.float64)[:2].copy()
        self.obj_z0 = float(obs[f"{self.target}_pos"][2])
        self._bxy0 = np.asarray(obs[f"{self.basket}_pos"], dtype=np.float64)[:2].copy()


@dataclass
class Episode:
    """One expert rollout: per step ``t`` the observation before the action, the flattened
    MuJoCo state before it (``[time, qpos, qvel]``, LIBERO's ``states``), the action;
    ``success`` (LIBERO's rule held at the last step), ``phases`` (the phase log)."""

    task: int
    init: int
    seed: int
    params: ExpertParams
    actions: np.ndarray
    states: np.ndarray
    obs: dict[str, np.ndarray]
    success: bool
    retries: int
    phases: list[str] = field(default_factory=list)
    seconds: float = 0.0
    executed: np.ndarray | None = None  # [T, 7] the executed actions of a DART episode (None: = actions)
    pushed: list[int] = field(default_factory=list)  # the steps of its push

    def __len__(self) -> int:
        return len(self.actions)

    def params_dict(self) -> dict:
        return asdict(self.params)


def plan_yaw(task, expert: "ScriptedExpert") -> tuple[float, float]:
    """:func:`choose_yaw` at the current (settled) state of ``task`` for ``expert``'s grasp."""
    import mujoco

    m, d = task.model, task.data
    site = m.site("gripper0_grip_site").id
    R_site, p_site = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    grip = np.concatenate([body_vertices(m, d, n, collision_only=True, max_points=400)
                           for n in ("gripper0_right_gripper",)])
    grip_site = (grip - p_site) @ R_site  # in the grip site's frame
    R0 = R_site  # the site's orientation is the one held (up to the controller's small error)
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(m.nbody)]
    others = [n for n in names if n.endswith("_main") and n != task.target_body]
    pts = [body_vertices(m, d, n, max_points=800) for n in others]
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    target_pts = body_vertices(m, d, task.target_body)
    p = np.r_[expert.grasp_xy, expert.grasp_z]
    return choose_yaw(grip_site, R0, p, target_pts, pts)


def reset_episode(task, init_index: int) -> dict:
    """``task.reset(init_index)`` with no obstacles (which also clears what an earlier
    episode of the same process left: the solver's warm start, robosuite's integrated
    gripper command). The caller then steps :data:`SETTLE_STEPS` no-op actions
    (:data:`NOOP`), as LIBERO's evaluations do."""
    return task.reset(init_index, n_obstacles=0)


def run_expert(task, init_index: int, seed: int = 0, variant: int = 0, max_steps: int = MAX_STEPS,
               params: ExpertParams | None = None, extra_steps: int = 0, record: bool = True,
               step_hook=None, collection: Collection = Collection()) -> Episode:
    """Roll the expert out on ``task`` (a :class:`~nudge.bench.libero.env.LiberoTask`) from
    init state ``init_index``, after :data:`SETTLE_STEPS` no-op steps (not recorded); stops at LIBERO's success (after ``extra_steps`` more) or at
    ``max_steps``. Parameters and noise come from ``default_rng([seed, task, init, variant])``
    (``params`` replaces the drawn parameters; the noise still comes from that generator).
    ``step_hook(task, t, action, obs)``, if given, is called after every recorded step
    with the observation after it (``action`` the executed one). ``collection`` sets the
    parameter spread and the DART disturbance (module doc; its generator is
    ``default_rng([seed, task, init, variant, 1])``); the default is the plain expert."""
    import time

    t0 = time.perf_counter()
    rng = np.random.default_rng([int(seed), int(task.index), int(init_index), int(variant)])
    drawn = SPREADS[collection.spread](rng)
    params = drawn if params is None else params
    disturb = (Disturbance(collection, np.random.default_rng([int(seed), int(task.index), int(init_index),
                                                               int(variant), 1]))
               if collection.disturbed else None)
    obs = reset_episode(task, init_index)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = task.env.step(np.asarray(NOOP))
    tgeom = object_geometry(task.model, task.data, task.target_body)
    bgeom = object_geometry(task.model, task.data, task.basket_body)
    expert = ScriptedExpert(task.target, task.basket, tgeom, bgeom, obs["robot0_eef_quat"], params, rng)
    expert.yaw, clearance = plan_yaw(task, expert)
    expert.R_goal = _rotz(expert.yaw) @ expert.R0
    expert.start(obs)
    sim = task.env.env.sim
    acts, executed, states, obs_log = [], [], [], {k: [] for k in obs} if record else {}
    success, after = False, 0
    for _ in range(int(max_steps)):
        a = expert.act(obs)
        if record:
            states.append(sim.get_state().flatten())
            for k, v in obs.items():
                obs_log[k].append(np.asarray(v))
        if disturb is not None:  # DART: record the clean label, execute the disturbed action
            label, a = expert.clean, a.copy()
            a[:3] = np.clip(a[:3] + disturb(expert.phase, len(acts)), -1.0, 1.0)
            acts.append(label)
            executed.append(a)
        else:
            acts.append(a)
        obs, _, _, _ = task.env.step(a)
        if step_hook is not None:
            step_hook(task, len(acts) - 1, a, obs)
        if success or task.check_success():
            success = True
            if after >= extra_steps:
                break
            after += 1
    return Episode(int(task.index), int(init_index), int(seed), params, np.asarray(acts),
                   np.asarray(states) if record else np.zeros((0,)),
                   {k: np.stack(v) for k, v in obs_log.items()} if record else {}, success, expert.retries,
                   expert.log, time.perf_counter() - t0,
                   np.asarray(executed) if disturb is not None else None,
                   list(disturb.pushed) if disturb is not None else [])
