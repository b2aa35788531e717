"""Closed-loop LIBERO-Object episodes: observe, sample a chunk, execute part of it, replan.

One episode on a :class:`~nudge.bench.libero.env.LiberoTask`::

    obs = task.reset(init, condition, seed)            # obstacles drawn from the seed
    10 no-op steps (the items settle, as before every demonstration; not counted)
    every EXEC_STEPS control steps:
        s = state_vector(obs, ...)                      # the policy's low-dimensional state
        A = method.plan(task, s, noise)                  # [10, 7] LIBERO actions
    execute A[j], j = 0 .. EXEC_STEPS - 1                # task.step: contact from MuJoCo
    stop at LIBERO's success (task.check_success()) or MAX_STEPS

**Executed steps.** ``EXEC_STEPS = 5`` of the ``H = 10`` actions run before replanning
(openpi's LIBERO setting, ``replan_steps = 5``): at 20 Hz that is a new chunk, a new
depth view and a new ESDF every 0.25 s, while the executed half is the part of the chunk
the EEF-delta decoder predicts best (its error against the controller grows along the
chunk) and the half the guide's cost still covers with five steps of look-ahead.

**Methods.** :class:`Unguided` samples the policy; :class:`Nudge` renders one depth view
(``task.render()``), builds the ESDF (``task.esdf(view)``: 2 cm voxels, the paper's mask,
self-filtered, in the robot's base frame), and samples with
``Guide(CollisionCost(task.robot, esdf, d_safe), policy.decoder(...), rho=, kappa=)`` and
``q_t`` = the simulator's joints. The gripper action is its sign (the expert only
ever commands -1 or +1); all actions are clipped to [-1, 1].

**Noise.** Replan ``r`` of an episode draws its initial noise ``[1, 10, 7]`` from
``torch.Generator`` seeded by :func:`noise_seed` ``(noise_seed, task, init)``, in order:
identical across methods and obstacle conditions (up to where their episodes diverge in
length). Obstacles come from ``seed`` through the task's own draw, identical across methods.

**Metrics** per episode (:func:`run_episode`): ``success`` (LIBERO's rule at any step),
``steps``, ``contact_steps`` (control steps whose ``info["contact"].any``: an obstacle
touching a robot geom or the target, from MuJoCo), ``first_contact``, ``replans``, the
mean planning time.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Protocol, Sequence

import numpy as np
import torch

import nudge

from .policy import HORIZON, NOMINAL_SCALE, LiberoPolicy, state_vector

__all__ = ["EXEC_STEPS", "D_SAFE", "MAX_STEPS", "Planner", "PlannerBase", "finish_chunk", "Unguided", "Nudge", "EpisodeRecord", "run_episode", "noise_seed",
           "calibrate", "grad_norms"]

EXEC_STEPS = 5
D_SAFE = 0.02  # the cost's margin (m), chosen on calibration episodes among 0.01 / 0.02 / 0.03 (docs/libero.md)
MAX_STEPS = 280  # LIBERO's own evaluation budget for libero_object (openpi uses the same)


def noise_seed(seed: int, task: int, init: int) -> int:
    """The generator seed of one episode's replan noise (module doc)."""
    return int(np.random.SeedSequence([int(seed), int(task), int(init)]).generate_state(1, np.uint64)[0] >> 1)


class Planner(Protocol):
    """A method under test: one chunk of LIBERO actions ``[10, 7]`` per replan.

    Optional (:class:`PlannerBase` gives the defaults): ``begin_episode(task)`` before an
    episode, ``episode_stats() -> dict`` after it (stored in the record's ``extra``),
    ``stop`` (True ends the episode, ``end = "frozen"``), ``last_fallback`` (the last
    chunk is a fallback, not the method's plan; its executed steps are counted) and
    ``timing`` (seconds summed over replans, see :func:`run_episode`).
    """

    name: str

    def plan(self, task, state: np.ndarray, noise: torch.Tensor) -> np.ndarray: ...


def finish_chunk(policy: LiberoPolicy, A: torch.Tensor) -> np.ndarray:
    """Normalized chunk ``[1, H, 7]`` -> LIBERO actions ``[H, 7]``: clipped to [-1, 1], the
    gripper its sign (the expert only ever commands -1 or +1)."""
    a = policy.actions(A)[0].double().numpy().copy()
    a[:, 6] = np.where(a[:, 6] >= 0, 1.0, -1.0)
    return a


class PlannerBase:
    """Defaults of the optional :class:`Planner` members."""

    name = "planner"
    stop = False
    last_fallback = False

    def __init__(self) -> None:
        self.timing = {"view_s": 0.0, "esdf_s": 0.0, "sample_s": 0.0, "check_s": 0.0, "n": 0}

    def begin_episode(self, task) -> None:
        self.timing = {k: 0 if k == "n" else 0.0 for k in self.timing}

    def episode_stats(self) -> dict:
        return {}


class Unguided(PlannerBase):
    """The policy alone."""

    name = "Unguided"

    def __init__(self, policy: LiberoPolicy) -> None:
        super().__init__()
        self.policy = policy

    def plan(self, task, state, noise):
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise)
        self.timing["sample_s"] += time.perf_counter() - t0
        self.timing["n"] += 1
        return finish_chunk(self.policy, A)


class Nudge(PlannerBase):
    """NUDGE with a fresh one-view ESDF per replan (module doc).

    Args:
        policy: the LIBERO policy.
        rho, kappa: the normalized weight and the calibrated gradient scale (or ``w`` alone).
        d_safe: the hinge's margin (m).
        action_scale: the decoder's metres / radians per unit action (default nominal;
            ``nudge bench libero`` passes :data:`~.policy.FITTED_SCALE`).
        schedule: the guide's schedule (``"all"`` or ``("last", n)``).
        held: a :class:`~.held.HeldObject`: the grasped object's fitted spheres ride on the
            hand while it is held (instead of ``robot``'s fixed payload sphere; pass a
            robot without payload, :func:`~.robot.libero_robot` ``(payload=False)``).
    """

    def __init__(self, policy: LiberoPolicy, rho: float | None = None, kappa: float | None = None, *,
                 w: float | None = None, d_safe: float = D_SAFE, action_scale: Sequence[float] = NOMINAL_SCALE,
                 schedule="all", robot=None, held=None) -> None:
        from .robot import libero_robot

        super().__init__()
        self.policy, self.rho, self.kappa, self.w, self.d_safe, self.schedule = policy, rho, kappa, w, d_safe, schedule
        self.robot = robot if robot is not None else libero_robot()
        self.decoder = policy.decoder(self.robot, action_scale=action_scale)
        self.held = held
        self.name = (f"NUDGE rho={rho:g}" if rho is not None else f"NUDGE w={w:g}") + \
            (" + object spheres" if held is not None else "")

    def begin_episode(self, task) -> None:
        super().begin_episode(task)
        if self.held is not None:
            self.held.begin_episode(task)

    def episode_stats(self) -> dict:
        return {} if self.held is None else self.held.episode_stats()

    def sense(self, task):
        """One depth view of the current scene and its ESDF (timed)."""
        t0 = time.perf_counter()
        view = task.render()
        t1 = time.perf_counter()
        esdf = task.esdf(view)
        self.timing["view_s"] += t1 - t0
        self.timing["esdf_s"] += time.perf_counter() - t1
        return esdf

    def make_guide(self, esdf, robot) -> nudge.Guide:
        """The guide on ``esdf`` for ``robot`` (this replan's geometry: the payload sphere,
        or the held object's spheres)."""
        cost = nudge.CollisionCost(robot, esdf, d_safe=self.d_safe)
        if self.rho is not None:
            return nudge.Guide(cost, self.decoder, rho=self.rho, kappa=self.kappa, schedule=self.schedule)
        return nudge.Guide(cost, self.decoder, w=self.w, schedule=self.schedule)

    def guide(self, task) -> nudge.Guide:
        """The guide of the current scene: one view, its ESDF, the cost."""
        robot = self.robot if self.held is None else self.held.robot(task, self.robot)
        return self.make_guide(self.sense(task), robot)

    def guided(self, task, state, noise) -> tuple[torch.Tensor, object]:
        """The guided chunk ``[1, H, 7]`` (normalized) and the ESDF it was guided on."""
        guide = self.guide(task)
        q = torch.as_tensor(task.q, dtype=torch.float32)[None]
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise, guide=guide, q_t=q)
        self.timing["sample_s"] += time.perf_counter() - t0
        self.timing["n"] += 1
        return A, guide.cost.world

    def plan(self, task, state, noise):
        A, _ = self.guided(task, state, noise)
        return finish_chunk(self.policy, A)


@dataclass
class EpisodeRecord:
    """One episode's outcome (module doc)."""

    task: int
    init: int
    condition: str
    method: str
    seed: int
    success: bool
    steps: int
    contact_steps: int
    first_contact: int | None
    replans: int
    plan_ms: float
    seconds: float
    obstacles: list = field(default_factory=list)
    end: str = "time limit"
    fallback_steps: int = 0
    timing_ms: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def run_episode(task, planner: Planner, policy: LiberoPolicy, init: int, condition: str = "none", seed: int = 0,
                noise_seed_: int = 0, max_steps: int = MAX_STEPS, exec_steps: int = EXEC_STEPS,
                on_replan=None, on_step=None) -> EpisodeRecord:
    """Run one closed-loop episode (module doc). ``on_replan(task, state, chunk)`` is
    called with every planned chunk (calibration uses it), ``on_step(task, step, info)``
    after every control step (the videos use it).

    The record's ``end`` is ``"success"``, ``"time limit"`` or ``"frozen"`` (the planner
    set ``stop``: a filter that rejected too many chunks in a row); ``fallback_steps``
    counts executed steps of chunks the planner marked ``last_fallback``; ``timing_ms``
    the mean milliseconds per replan of the planner's ``timing`` entries and per control
    step of the simulator (``step``); ``extra`` the planner's ``episode_stats()``.
    """
    if not 1 <= int(exec_steps) <= HORIZON:
        raise ValueError(f"exec_steps must be in 1..{HORIZON}, got {exec_steps}")
    t_start = time.perf_counter()
    from .expert import NOOP, SETTLE_STEPS

    obs = task.reset(init, n_obstacles=condition, seed=seed)
    for _ in range(SETTLE_STEPS):  # the items settle first, as in the demonstrations (not counted)
        obs, _, _, _ = task.step(np.asarray(NOOP))
    if hasattr(planner, "begin_episode"):
        planner.begin_episode(task)
    gen = torch.Generator().manual_seed(noise_seed(noise_seed_, task.index, init))
    success, contact_steps, first_contact, replans, plan_s, step_s = False, 0, None, 0, 0.0, 0.0
    step, chunk, fallback, fallback_steps, end = 0, None, False, 0, "time limit"
    while step < max_steps:
        if step % exec_steps == 0:
            if getattr(planner, "stop", False):
                end = "frozen"
                break
            state = state_vector(obs, task.target, task.basket, task.index)
            noise = torch.randn(1, HORIZON, 7, generator=gen)
            t0 = time.perf_counter()
            chunk = planner.plan(task, state, noise)
            plan_s += time.perf_counter() - t0
            fallback = bool(getattr(planner, "last_fallback", False))
            replans += 1
            if on_replan is not None:
                on_replan(task, state, chunk)
        t0 = time.perf_counter()
        obs, _, _, info = task.step(chunk[step % exec_steps])
        step_s += time.perf_counter() - t0
        step += 1
        fallback_steps += int(fallback)
        if info["contact"].any:
            contact_steps += 1
            if first_contact is None:
                first_contact = step
        if on_step is not None:
            on_step(task, step, info)
        if task.check_success():
            success, end = True, "success"
            break
    obstacles = [[*map(float, o.center), float(o.radius)] for o in task.obstacles]
    timing = dict(getattr(planner, "timing", {}))
    n = max(int(timing.pop("n", replans)), 1)
    timing_ms = {k.removesuffix("_s"): round(1000 * v / n, 3) for k, v in timing.items()}
    timing_ms["step"] = round(1000 * step_s / max(step, 1), 3)
    extra = planner.episode_stats() if hasattr(planner, "episode_stats") else {}
    return EpisodeRecord(int(task.index), int(init), str(condition), planner.name, int(seed), success, step,
                         contact_steps, first_contact, replans, round(1000 * plan_s / max(replans, 1), 2),
                         round(time.perf_counter() - t_start, 2), obstacles, end, fallback_steps, timing_ms, extra)


# --------------------------------------------------------------------------- kappa
def grad_norms(cost: "nudge.CollisionCost", decoder, A: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
    """``l_inf`` norms of ``dC/dA`` per chunk (what :func:`nudge.calibrate_kappa` takes the median of)."""
    with torch.inference_mode():
        _, g = nudge.Guide(cost, decoder, w=1.0).gradient(A, q_t)
    return g.reshape(g.shape[0], -1).abs().amax(-1)


def calibrate(task, policy: LiberoPolicy, inits: Sequence[int], condition: str = "one", seed: int = 0,
              noise_seed_: int = 0, d_safe: float = D_SAFE, action_scale: Sequence[float] = NOMINAL_SCALE,
              max_steps: int = MAX_STEPS) -> tuple["nudge.KappaCalibration", list[EpisodeRecord], torch.Tensor]:
    """kappa (SPEC section 3) on calibration episodes of one task: the unguided policy's
    rollouts from ``inits`` (never test init states), every planned chunk scored against
    that replan's own one-view ESDF. Returns the calibration, the episodes' records and
    every chunk's gradient norm ``[N]`` (to pool several tasks' norms before the median)."""
    from .env import is_test_init

    bad = [i for i in inits if is_test_init(i)]
    if bad:
        raise ValueError(f"calibration must not use the test init states {bad}")
    nudger = Nudge(policy, w=1.0, d_safe=d_safe, action_scale=action_scale, robot=task.robot)
    norms, records = [], []

    def score(task_, state, chunk):
        guide = nudger.guide(task_)
        A = policy.normalizer.normalize(torch.as_tensor(chunk, dtype=torch.float32))[None]
        q = torch.as_tensor(task_.q, dtype=torch.float32)[None]
        norms.append(grad_norms(guide.cost, nudger.decoder, A, q))

    for i in inits:
        records.append(run_episode(task, Unguided(policy), policy, i, condition, seed, noise_seed_, max_steps,
                                   on_replan=score))
    allv = torch.cat(norms) if norms else torch.zeros(0)
    nz = allv[allv > 0]
    meta = {"task": int(task.index), "inits": list(map(int, inits)), "condition": condition, "seed": seed,
            "d_safe": d_safe, "action_scale": list(map(float, action_scale))}
    kappa = float(nz.double().median()) if nz.numel() else float("nan")
    return nudge.KappaCalibration(kappa, int(allv.numel()), int(nz.numel()), d_safe, meta), records, allv
