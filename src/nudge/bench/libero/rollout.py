"""Closed-loop LIBERO-Object episodes: observe, sample a chunk, execute part of it, replan.

One episode on a :class:`~nudge.bench.libero.env.LiberoTask` with a planner
(:mod:`.planners`, the kit's :class:`~nudge.bench.kit.planner.Planner` protocol)::

    obs = task.reset(init, condition, seed)            # obstacles drawn from the seed
    10 no-op steps (the items settle, as before every demonstration; not counted)
    planner.begin(task)
    every EXEC_STEPS control steps:
        s = state_vector(obs, ...)                      # the policy's low-dimensional state
        A = planner.plan(s, noise)                      # [10, 7] LIBERO actions
    execute A[j], j = 0 .. EXEC_STEPS - 1                # task.step: contact from MuJoCo
    stop at LIBERO's success (task.check_success()) or MAX_STEPS
    record.extra = planner.stats()

**Executed steps.** ``EXEC_STEPS = 5`` of the ``H = 10`` actions run before replanning
(openpi's LIBERO setting, ``replan_steps = 5``): at 20 Hz that is a new chunk, a new
depth view and a new ESDF every 0.25 s, while the executed half is the part of the chunk
the EEF-delta decoder predicts best (its error against the controller grows along the
chunk) and the half the guide's cost still covers with five steps of look-ahead.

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

import numpy as np
import torch

from ..kit.planner import Planner
from .policy import HORIZON, LiberoPolicy, state_vector

__all__ = ["EXEC_STEPS", "MAX_STEPS", "EpisodeRecord", "run_episode", "noise_seed"]

EXEC_STEPS = 5
MAX_STEPS = 280  # LIBERO's own evaluation budget for libero_object (openpi uses the same)


def noise_seed(seed: int, task: int, init: int) -> int:
    """The generator seed of one episode's replan noise (module doc)."""
    return int(np.random.SeedSequence([int(seed), int(task), int(init)]).generate_state(1, np.uint64)[0] >> 1)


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
                on_replan=None, on_step=None, perturbation=None) -> EpisodeRecord:
    """Run one closed-loop episode (module doc). ``on_replan(task, state, chunk)`` is
    called with every planned chunk (calibration uses it), ``on_step(task, step, info)``
    after every control step (the videos use it). ``perturbation(task, obs) ->
    action [7] | None`` (the recovery test's, :mod:`.recovery`) is asked before every
    control step: an action it returns runs instead of the policy's, and the policy
    replans at the first step it returns None again.

    The record's ``end`` is ``"success"``, ``"time limit"`` or ``"frozen"`` (the planner
    set ``stop``: a filter that rejected too many chunks in a row); ``fallback_steps``
    counts executed steps of chunks the planner marked ``last_fallback``; ``timing_ms``
    the mean milliseconds per replan of the planner's ``timing`` entries and per control
    step of the simulator (``step``); ``extra`` the planner's ``stats()``.
    """
    if not 1 <= int(exec_steps) <= HORIZON:
        raise ValueError(f"exec_steps must be in 1..{HORIZON}, got {exec_steps}")
    t_start = time.perf_counter()
    from .expert import NOOP, SETTLE_STEPS

    obs = task.reset(init, n_obstacles=condition, seed=seed)
    for _ in range(SETTLE_STEPS):  # the items settle first, as in the demonstrations (not counted)
        obs, _, _, _ = task.step(np.asarray(NOOP))
    planner.begin(task)
    gen = torch.Generator().manual_seed(noise_seed(noise_seed_, task.index, init))
    success, contact_steps, first_contact, replans, plan_s, step_s = False, 0, None, 0, 0.0, 0.0
    step, chunk, fallback, fallback_steps, end = 0, None, False, 0, "time limit"
    k = 0  # the executed steps of the current chunk
    while step < max_steps:
        pushed = None if perturbation is None else perturbation(task, obs)
        if pushed is not None:
            action, k = np.asarray(pushed), 0  # the policy replans once the push is over
        elif k % exec_steps == 0:
            k = 0
            if getattr(planner, "stop", False):
                end = "frozen"
                break
            state = state_vector(obs, task.target, task.basket, task.index)
            noise = torch.randn(1, HORIZON, 7, generator=gen)
            t0 = time.perf_counter()
            chunk = planner.plan(state, noise)
            plan_s += time.perf_counter() - t0
            fallback = bool(getattr(planner, "last_fallback", False))
            replans += 1
            if on_replan is not None:
                on_replan(task, state, chunk)
        if pushed is None:
            action = chunk[k]
            k += 1
        t0 = time.perf_counter()
        obs, _, _, info = task.step(action)
        step_s += time.perf_counter() - t0
        step += 1
        fallback_steps += int(fallback and pushed is None)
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
    extra = planner.stats()
    return EpisodeRecord(int(task.index), int(init), str(condition), planner.name, int(seed), success, step,
                         contact_steps, first_contact, replans, round(1000 * plan_s / max(replans, 1), 2),
                         round(time.perf_counter() - t_start, 2), obstacles, end, fallback_steps, timing_ms, extra)
