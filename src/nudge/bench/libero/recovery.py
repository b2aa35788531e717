"""``nudge bench libero-recovery``: does a policy recover from a displacement at the start of the carry?

The audit behind docs/libero.md's policy section: obstacle-free, at the start of the carry
the arm is displaced (5 and 10 cm, up and sideways) and the policy takes over again. A
policy that cannot recover from such a detour cannot profit from guidance, which makes
exactly these detours. Per episode (:func:`run_pushed`)::

    the benchmark's unguided episode (rollout.run_episode: 10 settling steps, replans every 5 steps)
    at the first control step of the carry (:class:`Push`: the object in the hand, at least
    3 cm above its settled height, and the lift over: the hand rose less than 3 mm in the
    last step, or moved more than twice as far sideways) the policy is interrupted:
        a full-scale OSC delta along the direction, the gripper closed, until the grip site
        has moved the displacement (the controller's lag included: it stops when the
        motion so far plus 1.5 x the last step's reaches it)
    the policy replans from the displaced state and runs to LIBERO's success or 280 steps

**Why through the controller.** The arm is moved the way guidance moves it: by OSC EEF
deltas, with the object held in the closed gripper, so the displaced state is one the arm
and the held object reach physically (the object stays in the fingers; a teleported mocap
or joint state would leave it behind or inside the fingers). ``up`` is +z; ``side`` is
horizontal, perpendicular to the grip site -> basket direction at the push's start, to
its left (``z x d``).

Cells: every policy x (unperturbed, direction x displacement) x task x init state; the
sampler noise is the benchmark's (``--noise-seed``, per (task, init)), so the unperturbed
cell is ``nudge bench libero --conditions none --methods unguided`` episode for episode.
Records go to ``<out>/episodes/task<k>.jsonl`` as they finish (a rerun resumes, and a
run with more policies adds their episodes; an episode is known by the checkpoint's
sha256, so a file renamed or shipped under a short name is not rerun); ``recovery.json`` (every record, summary,
command, machine) and ``recovery.md`` (the table: success and its ratio to the
unperturbed rate, the bars 90 % at 5 cm and 75 % at 10 cm) at the end.

    nudge bench libero-recovery --policies default,dart --out out/libero_recovery --workers 2
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..kit.executor import Executor, Progress, jsonl_counter
from ..kit.report import machine_info, markdown_table

__all__ = ["DIRECTIONS", "LIFT", "LIFT_DONE", "BARS", "Push", "RecoveryConfig", "cells", "run_pushed", "recovery_job",
           "summarize", "run"]

DIRECTIONS = ("up", "side")
LIFT = 0.03  # the object at least this far above its settled height, in the hand ...
LIFT_DONE = 0.003  # ... and the hand rising less than this per control step (or moving mostly sideways): the carry
HELD_FINGERS = 0.008  # the fingers stopped at least this far apart: something is between them
HELD_REACH = 0.10  # the object's origin within this distance of the grip site
LAG = 1.5  # the controller keeps moving about alpha / (1 - alpha) ~ 1.5 steps' worth after the command stops
MAX_PUSH_STEPS = 30
BARS = {0.05: 0.90, 0.10: 0.75}  # displacement -> the fraction of the unperturbed success rate to keep


class Push:
    """The recovery test's perturbation (module doc), for :func:`~.rollout.run_episode`'s
    ``perturbation``: ``push(task, obs) -> action [7] | None`` before every control step.

    Args:
        direction: ``"up"`` or ``"side"``; distance: the displacement in m (> 0).

    After the episode, :meth:`stats` gives ``pushed`` (the carry began), ``push_step``
    (the control step it began), ``push_steps``, ``displaced_end`` (the grip site's
    displacement along the direction when the command stops, m), ``displaced`` (its peak
    over the next 5 steps: the controller's overshoot, and the policy's own motion once it
    has taken over) and ``direction_vec``.
    """

    def __init__(self, direction: str, distance: float) -> None:
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
        if not (np.isfinite(distance) and distance > 0):
            raise ValueError(f"distance must be > 0 m, got {distance!r}")
        self.direction, self.distance = direction, float(distance)
        self.z0 = None
        self.calls = 0
        self.state = "waiting"
        self.start = self.prev = self.vec = self.last = None
        self.push_step, self.push_steps, self.peak, self.end, self.after = None, 0, 0.0, 0.0, 0

    def _vector(self, eef: np.ndarray, basket: np.ndarray) -> np.ndarray:
        if self.direction == "up":
            return np.array([0.0, 0.0, 1.0])
        d = basket[:2] - eef[:2]
        d = d / max(np.linalg.norm(d), 1e-9)
        return np.array([-d[1], d[0], 0.0])  # z x d: horizontal, to the left of the way to the basket

    def __call__(self, task, obs) -> np.ndarray | None:
        self.calls += 1
        eef = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        obj = np.asarray(obs[f"{task.target}_pos"], dtype=np.float64)
        if self.z0 is None:
            self.z0 = float(obj[2])  # the settled height (the first call follows the settling steps)
        if self.state == "done":
            if self.after < 5:  # the overshoot after the command stops
                self.after += 1
                self.peak = max(self.peak, float((eef - self.start) @ self.vec))
            return None
        if self.state == "waiting":
            q = np.asarray(obs["robot0_gripper_qpos"], dtype=np.float64)
            step, self.last = (None if self.last is None else eef - self.last), eef.copy()
            held = (float(q[0] - q[1]) >= HELD_FINGERS and np.linalg.norm(obj - eef) < HELD_REACH
                    and obj[2] >= self.z0 + LIFT)
            # the lift is over: the hand no longer rises (< 3 mm a step) or moves mostly sideways
            carrying = step is not None and (step[2] < LIFT_DONE or np.linalg.norm(step[:2]) > 2 * step[2])
            if not (held and carrying):
                return None
            self.state, self.start, self.prev, self.push_step = "pushing", eef.copy(), eef.copy(), self.calls - 1
            self.vec = self._vector(eef, np.asarray(obs[f"{task.basket}_pos"], dtype=np.float64))
        moved = float((eef - self.start) @ self.vec)
        self.peak = max(self.peak, moved)
        v = float((eef - self.prev) @ self.vec)
        self.prev = eef.copy()
        if moved + LAG * v >= self.distance or self.push_steps >= MAX_PUSH_STEPS:
            self.state, self.end = "done", moved
            return None
        self.push_steps += 1
        a = np.zeros(7)
        a[:3] = self.vec
        a[6] = 1.0  # keep the gripper closed
        return a

    def stats(self) -> dict:
        return {"pushed": self.push_step is not None, "push_step": self.push_step, "push_steps": self.push_steps,
                "displaced_end": round(self.end, 4), "displaced": round(self.peak, 4),
                "direction_vec": None if self.vec is None else [round(float(x), 4) for x in self.vec]}


@dataclass(frozen=True)
class RecoveryConfig:
    """One ``nudge bench libero-recovery`` run (the flags; module doc)."""

    out: Path = Path("out/libero_recovery")
    #: checkpoints: shipped names (:data:`~.policy.SHIPPED`) or files
    policies: tuple[str, ...] = ("default", "dart")
    tasks: tuple[int, ...] = tuple(range(10))
    inits: tuple[int, ...] = tuple(range(10))
    #: displacements in m
    displacements: tuple[float, ...] = (0.05, 0.10)
    directions: tuple[str, ...] = DIRECTIONS
    noise_seed: int = 0
    max_steps: int = 280
    exec_steps: int = 5
    workers: int = 1
    threads: int = 1


def cells(config: RecoveryConfig) -> list[tuple[str, float]]:
    """``[("none", 0.0), (direction, displacement), ...]``: the unperturbed cell first."""
    return [("none", 0.0)] + [(d, float(x)) for d in config.directions for x in config.displacements]


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def run_pushed(task, policy, init: int, direction: str, distance: float, noise_seed: int = 0,
               max_steps: int = 280, exec_steps: int = 5) -> dict:
    """One episode of the test (module doc): the unguided policy, obstacle-free, displaced by
    ``distance`` m along ``direction`` at the start of the carry (``"none"``: not displaced).
    Returns the :class:`~.rollout.EpisodeRecord` as a dict plus the push's :meth:`Push.stats`."""
    from .planners import Unguided
    from .rollout import run_episode

    push = None if direction == "none" else Push(direction, distance)
    rec = run_episode(task, Unguided(policy), policy, init, "none", 0, noise_seed, max_steps, exec_steps,
                      perturbation=push).to_dict()
    rec.update(direction=direction, distance=float(distance),
               **(push.stats() if push is not None else {"pushed": False}))
    return rec


def recovery_job(config: RecoveryConfig, task_index: int, todo: list, path: str) -> int:
    """One task's episodes ``todo = [(policy, sha, direction, distance, init)]``, each
    record appended to ``path`` as it finishes."""
    from .config import RunConfig
    from .run import worker_setup

    loaded = {}
    for name, sha, direction, distance, init in todo:
        if name not in loaded:
            task, loaded[name] = worker_setup(RunConfig(policy=name, threads=config.threads), task_index)
        rec = run_pushed(task, loaded[name], init, direction, distance, config.noise_seed, config.max_steps,
                         config.exec_steps)
        rec.update(policy=name, policy_sha=sha)
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return len(todo)


def _key(r: dict) -> tuple:
    """An episode's identity: the checkpoint's content (not its name), the cell, task and init."""
    return r["policy_sha"], r["direction"], round(float(r["distance"]), 4), r["task"], r["init"]


def summarize(records: list[dict], config: RecoveryConfig, shas: dict) -> list[dict]:
    """Per policy and cell: episodes, success % and its standard error, the ratio to the
    policy's unperturbed success, the bar (where one applies), pushed episodes and the
    median displacement reached."""
    rows = []
    for name in config.policies:
        base = None
        for direction, dist in cells(config):
            rs = [r for r in records if r["policy_sha"] == shas[name] and r["direction"] == direction and abs(float(r["distance"]) - dist) < 1e-9]
            if not rs:
                continue
            n = len(rs)
            sr = float(np.mean([r["success"] for r in rs]))
            if direction == "none":
                base = sr
            pushed = [r for r in rs if r.get("pushed")]
            ratio = sr / base if base else float("nan")
            bar = BARS.get(round(dist, 2)) if direction != "none" else None
            rows.append({"policy": name, "cell": "unperturbed" if direction == "none" else
                         f"{direction} {100 * dist:g} cm", "episodes": n, "success": 100 * sr,
                         "success_se": 100 * float(np.sqrt(sr * (1 - sr) / n)),
                         "ratio": ratio if direction != "none" else 1.0,
                         "bar": bar, "meets": None if bar is None else bool(ratio >= bar),
                         "pushed": len(pushed),
                         "displaced_cm": 100 * float(np.median([r["displaced"] for r in pushed])) if pushed else None,
                         "displaced_end_cm": (100 * float(np.median([r["displaced_end"] for r in pushed]))
                                              if pushed else None),
                         "push_steps": float(np.median([r["push_steps"] for r in pushed])) if pushed else None})
    return rows


def tables(rows: list[dict]) -> str:
    """The summary as markdown: one row per policy and cell."""
    out = []
    for r in rows:
        out.append({**r, "sr": f"{r['success']:.1f} ± {r['success_se']:.1f}",
                    "ratio_s": f"{100 * r['ratio']:.0f} %" if np.isfinite(r["ratio"]) else "-",
                    "bar_s": "-" if r["bar"] is None else f">= {100 * r['bar']:.0f} %: " + ("met" if r["meets"] else "missed"),
                    "disp": "-" if r["displaced_cm"] is None else f"{r['displaced_end_cm']:.1f} / {r['displaced_cm']:.1f}",
                    "steps_s": "-" if r["push_steps"] is None else f"{r['push_steps']:.0f}"})
    cols = [("Policy", "policy"), ("Cell", "cell"), ("Episodes", "episodes"), ("SR %", "sr"),
            ("of unperturbed", "ratio_s"), ("bar", "bar_s"), ("pushed", "pushed"),
            ("displacement at the push's end / peak, median cm", "disp"), ("push steps, median", "steps_s")]
    return markdown_table(out, cols, floats="{:.1f}")


def _records(out: Path) -> list[dict]:
    recs = []
    for f in sorted((Path(out) / "episodes").glob("task*.jsonl")):
        recs.extend(json.loads(line) for line in f.read_text().splitlines() if line.strip())
    return recs


def run(config: RecoveryConfig, command: str = "nudge bench libero-recovery") -> int:
    """Run (or resume) the test and write ``recovery.json`` and ``recovery.md`` (module doc)."""
    from .policy import policy_path
    from .run import _close_task

    shas = {name: _sha(policy_path(name)) for name in config.policies}
    out = Path(config.out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    done = {_key(r) for r in _records(out)}
    jobs, total = [], 0
    for t in config.tasks:
        todo = [(name, shas[name], d, x, i) for name in config.policies for d, x in cells(config) for i in config.inits
                if (shas[name], d, round(x, 4), t, i) not in done]
        if todo:
            jobs.append((config, t, todo, str(out / "episodes" / f"task{t}.jsonl")))
            total += len(todo)
    t0 = time.perf_counter()
    with Executor(min(config.workers, max(len(jobs), 1))) as ex:
        try:
            ex.map(recovery_job, jobs, Progress("libero recovery", total, jsonl_counter(out / "episodes")))
        finally:
            _close_task()
    keep = {(shas[n], d, round(x, 4), t, i) for n in config.policies for d, x in cells(config)
            for t in config.tasks for i in config.inits}
    names = {shas[n]: n for n in config.policies}
    records = [{**r, "policy": names[r["policy_sha"]]} for r in _records(out) if _key(r) in keep]
    rows = summarize(records, config, shas)
    m = machine_info()
    head = (f"Command: `{command}`  \nMachine: {m['cpu']} ({m['logical_cores']} logical cores), Python {m['python']}, "
            f"torch {m['torch']}, {m['date']}; {time.perf_counter() - t0:.0f} s for {total} new episodes.  \n"
            f"Obstacle-free, unguided; tasks {list(config.tasks)}, init states {list(config.inits)}, noise seed "
            f"{config.noise_seed}; the displacement at the first control step of the carry (the object in the hand, "
            f">= 3 cm above its settled height, the lift over), by full-scale OSC deltas (gripper closed); 'up' +z, 'side' horizontal, left of the "
            f"way to the basket. Policies: " + ", ".join(f"{n} ({policy_path(n).name}, sha256 {shas[n]})"
                                                          for n in config.policies) + ".\n\n")
    (out / "recovery.md").write_text(head + tables(rows) + "\n")
    (out / "recovery.json").write_text(json.dumps({"command": command, "machine": m, "config": {
        **asdict(config), "out": str(config.out)}, "policy_sha": shas, "summary": rows, "episodes": records},
        indent=1, default=str))
    print(head + tables(rows))
    print(f"wrote {out}/recovery.json, recovery.md", file=sys.stderr)
    return 0
