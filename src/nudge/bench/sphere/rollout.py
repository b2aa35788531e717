"""Batched closed-loop rollouts of the kinematic Panda and the benchmark's metrics.

All ``E`` episodes advance together: every ``exec_steps = 8`` control steps the planner
is asked for a chunk of ``H = 16`` joint deltas for every episode at once, and the first
8 are executed for ``max_steps = 72`` steps: ``q_{t+1} = clip(q_t + clip(delta_q, -m, m),
limits)`` with ``m`` the joint-velocity limit times the control period
(:meth:`~nudge.bench.sphere.task.SphereTask.max_joint_step`;
:func:`nudge.safety.execute_deltas`, the execution model the safety filter verifies).
The initial noise of each replan comes from one generator seeded per run, drawn in the
same order for every method, so all methods see identical starts, goals, boxes and noise.

The planner (a :class:`~nudge.bench.kit.planner.Planner`, :mod:`nudge.bench.sphere.methods`)
sees the whole batch: ``planner.begin(episodes)`` once with the
:class:`~nudge.bench.sphere.task.Episodes`, then at every replan
``planner.plan(Observation(q [E, 7], p_goal [E, 3]), noise [E, H, 7]) -> deltas [E, H, 7]``
(radians; an :class:`Observation` unpacks as ``q, p_goal = obs``), and
``planner.stats()`` at the end, kept as :attr:`Rollout.stats`.

Metrics (SPEC section 7), over control steps ``1..T``:

* Reach: final joint distance to the goal ``||q_T - q_goal|| < 0.3`` rad.
* Coll. Ep.: episodes with contact at any step (:class:`~nudge.bench.sphere.contact.BoxContactChecker`,
  Bullet on the collision meshes). A step is in contact when the robot touches the box
  at the step's joints or at the two configurations interpolated on the way to them (so
  a method that jumps through the box between control steps is caught). Coll. Rate:
  steps in contact, over all steps.
* Success: reach and no contact.
* On-Sphere: steps with the TCP within 5 cm of the sphere surface. Sphere Err.: mean
  TCP distance to the surface (cm).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from tqdm import tqdm

from nudge.safety import execute_deltas

from ..kit.planner import Planner
from .task import Episodes, SphereTask

__all__ = ["Observation", "Rollout", "rollout", "replan_noise", "evaluate", "motion_substeps", "METRICS", "SUBSTEPS"]

METRICS = ("success", "reach", "coll_ep", "coll_rate", "on_sphere", "sphere_err_cm")


class Observation(NamedTuple):
    """What a planner sees at a replan: the joints ``q [E, 7]`` and the goal TCP positions ``p_goal [E, 3]``."""

    q: torch.Tensor
    p_goal: torch.Tensor


@dataclass
class Rollout:
    """Joints ``q [E, T + 1, 7]`` (row 0 the start), every chunk planned ``chunks [R, E, H, 7]``,
    ``limited [E, T]`` bool: control steps whose commanded delta exceeded the velocity limit on some
    joint, and the planner's ``stats()`` after the run."""

    q: torch.Tensor
    chunks: torch.Tensor
    limited: torch.Tensor | None = None
    stats: dict = field(default_factory=dict)

    def limited_pct(self) -> float:
        """Percentage of control steps the velocity limit clipped."""
        return 100.0 * float(self.limited.double().mean()) if self.limited is not None else 0.0


def _noise_draws(E: int, task: SphereTask, n_q: int, seed: int):
    """The initial noise of replan 0, 1, ... for ``E`` episodes (the order every rollout uses)."""
    gen = torch.Generator().manual_seed(seed)
    while True:
        yield torch.randn(E, task.horizon, n_q, generator=gen)


def replan_noise(E: int, task: SphereTask, n_q: int, seed: int, r: int) -> torch.Tensor:
    """``[E, H, n_q]``: the noise :func:`rollout` with ``seed`` gives the planner at replan ``r``."""
    draws = _noise_draws(E, task, n_q, seed)
    for _ in range(r):
        next(draws)
    return next(draws)


def rollout(planner: Planner, episodes: Episodes, task: SphereTask, robot, seed: int = 0,
            progress: bool = True) -> Rollout:
    """Run ``planner`` on every episode for ``task.max_steps`` control steps (module doc)."""
    E = len(episodes)
    lo, hi = robot.lower_limits.float(), robot.upper_limits.float()
    max_step = task.max_joint_step(robot).float()
    draws = _noise_draws(E, task, robot.n_q, seed)
    q = episodes.q_start.float().clone()
    goal = episodes.p_goal.float()
    planner.begin(episodes)
    qs, chunks, limited = [q.clone()], [], []
    n_plans = -(-task.max_steps // task.exec_steps)
    bar = tqdm(total=n_plans, desc=getattr(planner, "name", "planner"), unit="plan", disable=None if progress else True, leave=False)  # None: only on a terminal
    for step in range(task.max_steps):
        if step % task.exec_steps == 0:
            noise = next(draws)
            chunk = planner.plan(Observation(q, goal), noise).float()
            chunks.append(chunk)
            bar.update(1)
        i = step % task.exec_steps
        limited.append((chunk[:, i].abs() > max_step).any(-1))
        q = execute_deltas(q, chunk[:, i:i + 1], lo, hi, max_step)[:, 0]
        qs.append(q.clone())
    bar.close()
    return Rollout(torch.stack(qs, dim=1), torch.stack(chunks), torch.stack(limited, dim=1), planner.stats())


SUBSTEPS = 3  # configurations checked for contact per control step: two on the way and the step itself


def motion_substeps(q_all: torch.Tensor) -> torch.Tensor:
    """``q_all [..., T + 1, n_q]`` (row 0 the start) -> ``[..., T, 3, n_q]``: the motion into
    each step, the two configurations at 1/3 and 2/3 of the way and the step itself (the
    configurations :func:`evaluate` checks for contact)."""
    s = torch.tensor([1 / 3, 2 / 3, 1.0], dtype=q_all.dtype)
    return q_all[..., :-1, None, :] + s[:, None] * (q_all[..., 1:, :] - q_all[..., :-1, :])[..., None, :]


def evaluate(result: Rollout, episodes: Episodes, task: SphereTask, robot, checker) -> dict:
    """Per-episode records and the summary metrics of SPEC section 7.

    Returns ``{"summary": {metric: value}, "per_episode": {...lists...}}``; percentages
    are in percent, the sphere error in cm.
    """
    q_all = result.q.double()
    q = q_all[:, 1:]                                                       # steps 1..T
    E, T = q.shape[:2]
    q_sub = motion_substeps(q_all).reshape(E, SUBSTEPS * T, -1)
    sub = checker.in_contact(q_sub, episodes.box_center, episodes.box_half)  # [E, 3T]
    contact = sub.view(E, T, SUBSTEPS).any(-1)                                    # [E, T]
    p = robot.ee_pose(q)[..., :3, 3]
    err = task.sphere_error(p)                                             # [E, T] metres
    final_dist = (result.q[:, -1].double() - episodes.q_goal).norm(dim=-1)
    reach = final_dist < task.reach_tol
    coll = contact.any(dim=1)
    success = reach & ~coll
    summary = {
        "success": 100.0 * float(success.double().mean()),
        "reach": 100.0 * float(reach.double().mean()),
        "coll_ep": 100.0 * float(coll.double().mean()),
        "coll_rate": 100.0 * float(contact.double().mean()),
        "on_sphere": 100.0 * float((err < task.on_sphere_tol).double().mean()),
        "sphere_err_cm": 100.0 * float(err.mean()),
    }
    per_episode = {
        "success": success.tolist(), "reach": reach.tolist(), "collided": coll.tolist(),
        "contact_steps": contact.sum(1).tolist(), "final_joint_dist": final_dist.tolist(),
        "mean_sphere_err_cm": (100 * err.mean(1)).tolist(),
        "first_contact": [int(torch.nonzero(c)[0]) + 1 if c.any() else None for c in contact],
        "touching_links": checker.touching_links(q_sub, episodes.box_center, episodes.box_half, sub),
    }
    return {"summary": summary, "per_episode": per_episode, "contact": contact, "tcp": p}
