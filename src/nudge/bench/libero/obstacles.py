"""Obstacle spheres for LIBERO-Object (paper Sec. 5.3), as mocap bodies in the scene.

**The draw** (world frame, metres; ``target`` and ``basket`` are the objects' body
positions at the episode's init state, ``start`` the gripper's grip site there):

* Obstacle 0 (both conditions): centre at the midpoint of ``target`` and ``basket``,
  lifted 18 cm above their mean height, jittered uniformly by +-1.5 cm in x and y and
  +-1 cm in z; radius uniform in [6, 8] cm.
* Obstacles 1 and 2 (the three-obstacle condition keeps obstacle 0 and adds them), on the
  robot's *critical path*, the polyline ``start -> above_target -> above_basket`` with
  ``above_target = target + (0, 0, 0.15)`` and ``above_basket = basket + (0, 0, 0.20)``
  (the path the scripted expert and the demonstrations follow: approach, then carry):
  obstacle 1 at a fraction u ~ U[0.4, 0.6] of ``start -> above_target`` (blocks the
  approach), obstacle 2 at u ~ U[0.85, 1.0] of ``above_target -> above_basket`` (over the
  basket, past obstacle 0: it blocks the way in), each with the same jitter and a radius
  in [6, 8] cm.
  A draw of obstacle 1 or 2 is rejected (and redrawn, up to :data:`MAX_TRIES` times) when
  its surface comes closer than :data:`MIN_GAP` to another obstacle or, given a
  ``clearance`` function, to any geom of the scene at the init state (robot, objects,
  floor); if no draw passes, the one with the largest clearance is kept and flagged.
  Obstacle 0 is never redrawn: it follows the paper's recipe exactly.
* Colour: one of :data:`COLORS` per obstacle, uniformly.

Each obstacle draws from its own generator ``numpy.random.default_rng([seed, task,
init, slot])``, so a draw depends only on (seed, task index, init-state index, slot):
identical across methods, and obstacle 0 identical in the one- and three-obstacle
conditions.

**In the simulator**: :func:`add_obstacle_bodies` adds :data:`N_SLOTS` mocap bodies with
one collidable sphere geom each to the model XML once per task; :func:`apply_obstacles`
moves, resizes and recolours them per episode through ``data.mocap_pos`` and the model's
``geom_size`` / ``geom_rbound`` / ``geom_aabb`` / ``geom_rgba`` (no recompile). Unused
slots are parked 10 m below the floor (:data:`PARK`), out of every view and every
contact (mocap bodies are welded to the world, and MuJoCo never collides two
world-welded bodies).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

N_SLOTS = 3
CONDITIONS = {"none": 0, "one": 1, "three": 3, "moving": 1}


def describe(condition: str) -> str:
    """A condition in words: ``"one obstacle"``, ``"three obstacles"``, ``"no obstacle"``,
    ``"one moving obstacle"`` (for titles and messages)."""
    return {"none": "no obstacle", "one": "one obstacle", "three": "three obstacles",
            "moving": "one moving obstacle"}.get(condition, f"{condition} obstacles")
MOVING_AMPLITUDE = 0.15  # m, half the sweep
MOVING_PERIOD = 8.0      # s, one full back-and-forth
BODY_PREFIX = "nudge_obstacle"
LIFT = 0.18
RADIUS_RANGE = (0.06, 0.08)
JITTER_XY = 0.015
JITTER_Z = 0.01
ABOVE_TARGET = 0.15
ABOVE_BASKET = 0.20
PATH_FRACTIONS = ((0.4, 0.6), (0.85, 1.0))
MIN_GAP = 0.01
MAX_TRIES = 50
PARK = (0.0, 0.0, -10.0)
COLORS = {
    "red": (0.85, 0.15, 0.15, 1.0),
    "green": (0.15, 0.7, 0.2, 1.0),
    "blue": (0.15, 0.3, 0.85, 1.0),
    "yellow": (0.9, 0.8, 0.1, 1.0),
    "magenta": (0.8, 0.2, 0.75, 1.0),
    "cyan": (0.1, 0.75, 0.8, 1.0),
}


@dataclass(frozen=True)
class ObstacleSphere:
    """One obstacle: ``center`` (world, metres), ``radius`` (metres), ``color`` (a key of
    :data:`COLORS`); ``clearance``: its surface's distance to the scene at the init state
    when the draw checked it (``None`` if unchecked); ``ok``: False when no draw met
    :data:`MIN_GAP` and the best one was kept."""

    center: tuple[float, float, float]
    radius: float
    color: str
    clearance: float | None = None
    ok: bool = True

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return COLORS[self.color]


def condition_count(condition: str | int) -> int:
    """Number of obstacles of a condition name (``"none"``, ``"one"``, ``"three"``,
    ``"moving"``) or count."""
    if isinstance(condition, (int, np.integer)) and 0 <= int(condition) <= N_SLOTS:
        return int(condition)
    if isinstance(condition, str) and condition in CONDITIONS:
        return CONDITIONS[condition]
    raise ValueError(f"unknown obstacle condition {condition!r}; valid: {sorted(CONDITIONS)} or 0..{N_SLOTS}")


def _rng(seed: int, task: int, init: int, slot: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(task), int(init), int(slot)])


def _jitter(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(-JITTER_XY, JITTER_XY), rng.uniform(-JITTER_XY, JITTER_XY),
                     rng.uniform(-JITTER_Z, JITTER_Z)])


def critical_path(start, target, basket) -> np.ndarray:
    """``[3, 3]`` the critical path's vertices: start, above the target, above the basket."""
    s, t, b = (np.asarray(x, dtype=np.float64).reshape(3) for x in (start, target, basket))
    return np.stack([s, t + (0, 0, ABOVE_TARGET), b + (0, 0, ABOVE_BASKET)])


def draw_obstacles(n: int | str, target, basket, start, *, seed: int = 0, task: int = 0, init: int = 0,
                   clearance: Callable[[np.ndarray, float], float] | None = None) -> list[ObstacleSphere]:
    """The ``n`` obstacles of one episode (module doc). ``target``, ``basket``, ``start``:
    world positions ``[3]`` at the init state; ``clearance(center, radius)``: optional
    signed distance from a candidate sphere's surface to the scene (the env passes one)."""
    n = condition_count(n)
    target = np.asarray(target, dtype=np.float64).reshape(3)
    basket = np.asarray(basket, dtype=np.float64).reshape(3)
    out: list[ObstacleSphere] = []
    if n == 0:
        return out
    rng = _rng(seed, task, init, 0)
    c0 = 0.5 * (target + basket) + (0.0, 0.0, LIFT) + _jitter(rng)
    r0 = float(rng.uniform(*RADIUS_RANGE))
    col0 = list(COLORS)[int(rng.integers(len(COLORS)))]
    out.append(ObstacleSphere(tuple(map(float, c0)), r0, col0,
                              None if clearance is None else float(clearance(c0, r0))))
    path = critical_path(start, target, basket)
    for slot in range(1, n):
        rng = _rng(seed, task, init, slot)
        a, b = path[slot - 1], path[slot]
        lo, hi = PATH_FRACTIONS[slot - 1]
        best = None
        for _ in range(MAX_TRIES):
            u = rng.uniform(lo, hi)
            c = a + u * (b - a) + _jitter(rng)
            r = float(rng.uniform(*RADIUS_RANGE))
            col = list(COLORS)[int(rng.integers(len(COLORS)))]
            gap = min(float(np.linalg.norm(c - np.asarray(o.center))) - r - o.radius for o in out)
            clr = float(clearance(c, r)) if clearance is not None else float("inf")
            score = min(gap, clr)
            if best is None or score > best[0]:
                best = (score, c, r, col, clr)
            if score >= MIN_GAP:
                break
        score, c, r, col, clr = best
        out.append(ObstacleSphere(tuple(map(float, c)), r, col, None if clearance is None else clr,
                                  ok=score >= MIN_GAP))
    return out


@dataclass(frozen=True)
class MovingPath:
    """The moving obstacle's path (the ``"moving"`` condition): the one-obstacle draw's
    sphere swings along the horizontal line through its drawn centre ``center``
    perpendicular to the target-basket direction, ``c(t) = center + A sin(2 pi t / T +
    phase) axis`` with ``A`` = :data:`MOVING_AMPLITUDE` (0.15 m: a 30 cm sweep across the
    carry path) and ``T`` = :data:`MOVING_PERIOD` (8 s); peak speed ``2 pi A / T`` = 11.8
    cm/s, mean speed ``4 A / T`` = 7.5 cm/s. ``phase`` is drawn per episode from
    ``default_rng([seed, task, init, 99])``, so the obstacle crosses the path at different
    moments of the task."""

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    phase: float
    amplitude: float = MOVING_AMPLITUDE
    period: float = MOVING_PERIOD

    def at(self, t: float) -> np.ndarray:
        """``[3]`` the centre at ``t`` seconds after the episode's first control step."""
        return np.asarray(self.center) + self.amplitude * np.sin(2 * np.pi * t / self.period + self.phase) * \
            np.asarray(self.axis)

    @property
    def peak_speed(self) -> float:
        return 2 * np.pi * self.amplitude / self.period


def moving_path(obstacle: ObstacleSphere, target, basket, *, seed: int = 0, task: int = 0, init: int = 0) -> MovingPath:
    """The :class:`MovingPath` of ``obstacle`` (the one-obstacle draw) in one episode."""
    d = (np.asarray(basket, dtype=np.float64) - np.asarray(target, dtype=np.float64))[:2]
    n = np.linalg.norm(d)
    axis = np.array([-d[1], d[0], 0.0]) / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    phase = float(_rng(seed, task, init, 99).uniform(0.0, 2 * np.pi))
    return MovingPath(tuple(map(float, obstacle.center)), tuple(map(float, axis)), phase)


# --------------------------------------------------------------------------- the model
def add_obstacle_bodies(xml: str, n_slots: int = N_SLOTS) -> str:
    """The model XML with ``n_slots`` mocap bodies ``nudge_obstacle{i}``, each one collidable
    sphere geom ``nudge_obstacle{i}_g`` (visual group 1, so it renders when collision
    geoms are hidden), parked at :data:`PARK`."""
    root = ET.fromstring(xml)
    world = root.find("worldbody")
    if world is None:
        raise ValueError("model XML has no <worldbody>")
    if world.find(f"body[@name='{BODY_PREFIX}0']") is not None:
        raise ValueError("model XML already has the obstacle bodies")
    for i in range(n_slots):
        body = ET.SubElement(world, "body", name=f"{BODY_PREFIX}{i}", mocap="true",
                             pos=f"{PARK[0] + i} {PARK[1]} {PARK[2]}")
        ET.SubElement(body, "geom", name=f"{BODY_PREFIX}{i}_g", type="sphere", size=f"{RADIUS_RANGE[1]}",
                      rgba="0.85 0.15 0.15 1", contype="1", conaffinity="1", group="1", condim="3")
    return ET.tostring(root, encoding="unicode")


class ObstacleSlots:
    """The obstacle bodies of a compiled model: ``geom_ids [N_SLOTS]``, ``mocap_ids``."""

    def __init__(self, model) -> None:
        import mujoco

        self.geom_ids, self.mocap_ids, self.body_ids = [], [], []
        for i in range(N_SLOTS):
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{BODY_PREFIX}{i}")
            if bid < 0:
                raise ValueError(f"model has no obstacle body {BODY_PREFIX}{i} (add_obstacle_bodies)")
            self.body_ids.append(bid)
            self.mocap_ids.append(int(model.body_mocapid[bid]))
            self.geom_ids.append(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{BODY_PREFIX}{i}_g"))

    def apply(self, model, data, spheres: Sequence[ObstacleSphere]) -> None:
        """Place ``spheres`` (at most :data:`N_SLOTS`) and park the other slots; the caller
        runs ``mj_forward`` (or the next step does)."""
        if len(spheres) > N_SLOTS:
            raise ValueError(f"at most {N_SLOTS} obstacles, got {len(spheres)}")
        for i in range(N_SLOTS):
            g, mid = self.geom_ids[i], self.mocap_ids[i]
            if i < len(spheres):
                s = spheres[i]
                pos, r, rgba = s.center, s.radius, s.rgba
            else:
                pos, r, rgba = (PARK[0] + i, PARK[1], PARK[2]), RADIUS_RANGE[0], (0.5, 0.5, 0.5, 1.0)
            data.mocap_pos[mid] = pos
            data.mocap_quat[mid] = (1.0, 0.0, 0.0, 0.0)
            model.geom_size[g, 0] = r
            model.geom_rbound[g] = r
            model.geom_aabb[g] = (0.0, 0.0, 0.0, r, r, r)
            model.geom_rgba[g] = rgba

    def active(self, data) -> list[int]:
        """Slots placed above the floor (not parked)."""
        return [i for i in range(N_SLOTS) if data.mocap_pos[self.mocap_ids[i], 2] > PARK[2] / 2]
