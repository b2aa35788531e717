"""Every LIBERO planner: the policy alone, NUDGE, OmniGuide-style, the RAIL-style filter, NUDGE + verifier.

All of them implement the kit's one :class:`~nudge.bench.kit.planner.Planner` protocol
(:mod:`nudge.bench.kit.planner`) through :class:`LiberoPlanner`::

    planner.begin(task)              # the LiberoTask, reset to the episode; the planner keeps it
    chunk = planner.plan(state, noise)   # state [27] (policy.state_vector), noise [1, 10, 7] -> actions [10, 7]
    record.extra = planner.stats()

They plan with the same policy, noise and decoder; what differs is what is done to the chunk.

* :class:`Unguided`: the policy alone.
* :class:`Nudge`: one depth view per replan (``task.render()``), its ESDF (``task.esdf(view)``:
  2 cm voxels, the paper's mask, self-filtered, in the robot's base frame), and sampling
  with ``Guide(CollisionCost(robot, esdf, d_safe), policy.decoder(...), rho=, kappa=)`` and
  ``q_t`` = the simulator's joints.
* :class:`OmniGuideStyle`: the paper's OmniGuide settings (``nudge.baselines.omniguide_style``:
  five probe points near the end effector, guidance scale 0.4, EEF / wrist thresholds
  0.2 / 0.1 m, the gradient's norm clipped to 1) on the **same one-view ESDF** as NUDGE,
  sharing NUDGE's EEF decoder. OmniGuide itself reconstructs the scene with VGGT from three
  RGB views; VGGT is not available here, so both guides read the same map.
* :class:`ChunkFilter` (the RAIL-style baseline and the verifier): the chunk, decoded to
  joints by the EEF decoder from the simulator's joints, is checked (the robot's spheres,
  the payload sphere and, while the target is held, its fitted spheres, :mod:`.held`) with
  :class:`nudge.safety.SafetyFilter` (every robot sphere clears the obstacles by
  ``margin`` at every step and ``substeps`` interpolated configurations between steps).
  The threshold is ``min(margin, clearance now)`` (``relative=True``): LIBERO's obstacle
  is drawn next to the start pose, and a robot whose conservative spheres already sit
  within the margin may keep that clearance but not lose more (else it could never
  move). The check reads the simulator's **ground-truth** obstacle spheres (:func:`obstacle_world`;
  as the paper ran RAIL) or the replan's ESDF. LIBERO executes EEF-delta actions through
  OSC, not joints, so the fallback is in action space: a rejected chunk is replaced by the
  unexecuted tail of the last accepted chunk (already checked), then by holding still
  (zero deltas, the gripper as last commanded). After :data:`HOLD_LIMIT` rejected replans
  in a row the episode ends (``end = "frozen"``: RAIL's exhausted backup search).
* :class:`RailStyle`: the unguided chunk through the ground-truth filter.
* :class:`NudgeVerified`: the NUDGE-guided chunk through the filter (the paper's future
  work): the fallback runs only where guidance did not clear the chunk, and it is the
  chunk's checked prefix (``fallback="prefix"``: the steps before the first unsafe one,
  then hold), so the robot keeps moving up to where the check stops it.

The gripper action of every chunk is its sign (the expert only ever commands -1 or +1);
all actions are clipped to [-1, 1] (:func:`finish_chunk`). Every planner keeps ``timing``
(seconds summed over replans: ``view_s``, ``esdf_s``, ``sample_s``, ``check_s``; ``n``
replans) and, for the filters, per-episode counts (:meth:`ChunkFilter.stats`): rejected
replans, steps executed from a fallback.

A new method subclasses one of these (or :class:`LiberoPlanner`) and registers a
:class:`~.methods.Method` whose factory builds it (:mod:`.methods`).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
import torch

import nudge
from nudge.baselines import omniguide_style
from nudge.safety import ActionHold, SafetyFilter

from ..kit.planner import PlannerBase
from .policy import NOMINAL_SCALE, LiberoPolicy

__all__ = ["D_SAFE", "HOLD_LIMIT", "finish_chunk", "obstacle_world", "LiberoPlanner", "Unguided", "Nudge",
           "OmniGuideStyle", "ChunkFilter", "RailStyle", "NudgeVerified"]

D_SAFE = 0.02  # the cost's margin (m), chosen on calibration episodes among 0.01 / 0.02 / 0.03 (docs/libero.md)
HOLD = ActionHold(keep=[6], initial=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])  # zero deltas, the gripper as last commanded (open at the start)
HOLD_LIMIT = 12  # rejected replans in a row (12 x 5 steps = 3 s of holding) before the episode ends


def finish_chunk(policy: LiberoPolicy, A: torch.Tensor) -> np.ndarray:
    """Normalized chunk ``[1, H, 7]`` -> LIBERO actions ``[H, 7]``: clipped to [-1, 1], the
    gripper its sign (the expert only ever commands -1 or +1)."""
    a = policy.actions(A)[0].double().numpy().copy()
    a[:, 6] = np.where(a[:, 6] >= 0, 1.0, -1.0)
    return a


def obstacle_world(task, frame: str = "base") -> "nudge.world.SDF":
    """The simulator's obstacle spheres as an analytic SDF (ground truth), in the robot's
    base frame (``frame="base"``) or the world frame."""
    from nudge.world import EmptyWorld, Sphere, Union

    T = np.linalg.inv(task.T_world_base) if frame == "base" else np.eye(4)
    spheres = [Sphere(T[:3, :3] @ np.asarray(o.center) + T[:3, 3], float(o.radius)) for o in task.obstacles]
    return Union(spheres) if spheres else EmptyWorld()


class LiberoPlanner(PlannerBase):
    """A LIBERO planner (module doc): :meth:`begin` keeps the episode's task in :attr:`task`
    (to render views and read the joints); subclasses write ``plan(state, noise)``."""

    def __init__(self) -> None:
        super().__init__()
        self.task = None

    def begin(self, task) -> None:
        super().begin(task)
        self.task = task

    def _task(self):
        if self.task is None:
            raise RuntimeError(f"{type(self).__name__}.plan before begin(task): call begin with the episode's task")
        return self.task


class Unguided(LiberoPlanner):
    """The policy alone."""

    name = "Unguided"

    def __init__(self, policy: LiberoPolicy) -> None:
        super().__init__()
        self.policy = policy

    def plan(self, state, noise):
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise)
        self.timing["sample_s"] += time.perf_counter() - t0
        self.timing["n"] += 1
        return finish_chunk(self.policy, A)


class Nudge(LiberoPlanner):
    """NUDGE with a fresh one-view ESDF per replan (module doc).

    Args:
        policy: the LIBERO policy.
        rho, kappa: the normalized weight and the calibrated gradient scale (or ``w`` alone).
        d_safe: the hinge's margin (m).
        action_scale: the decoder's metres / radians per unit action (default nominal;
            ``nudge bench libero`` passes :data:`~.policy.FITTED_SCALE`).
        schedule: the guide's schedule (``"all"`` or ``("last", n)``).
        robot: the guide's robot (default :func:`~.robot.libero_robot`; the benchmark passes ``task.robot``).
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

    def begin(self, task) -> None:
        super().begin(task)
        if self.held is not None:
            self.held.begin(task)

    def stats(self) -> dict:
        return {} if self.held is None else self.held.stats()

    def sense(self):
        """One depth view of the current scene and its ESDF (timed)."""
        task = self._task()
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

    def guide(self) -> nudge.Guide:
        """The guide of the current scene: one view, its ESDF, the cost."""
        robot = self.robot if self.held is None else self.held.robot(self._task(), self.robot)
        return self.make_guide(self.sense(), robot)

    def guided(self, state, noise) -> tuple[torch.Tensor, object]:
        """The guided chunk ``[1, H, 7]`` (normalized) and the ESDF it was guided on."""
        guide = self.guide()
        q = torch.as_tensor(self.task.q, dtype=torch.float32)[None]
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise, guide=guide, q_t=q)
        self.timing["sample_s"] += time.perf_counter() - t0
        self.timing["n"] += 1
        return A, guide.cost.world

    def plan(self, state, noise):
        A, _ = self.guided(state, noise)
        return finish_chunk(self.policy, A)


class OmniGuideStyle(Nudge):
    """OmniGuide-style probe guidance on NUDGE's ESDF and decoder (module doc)."""

    def __init__(self, policy: LiberoPolicy, scale: float = 0.4, eef_threshold: float = 0.2,
                 wrist_threshold: float = 0.1, *, action_scale: Sequence[float] = NOMINAL_SCALE, robot=None) -> None:
        super().__init__(policy, w=scale, action_scale=action_scale, robot=robot)
        self.scale, self.eef_threshold, self.wrist_threshold = float(scale), float(eef_threshold), float(wrist_threshold)
        self.name = "OmniGuide-style"

    def make_guide(self, esdf, robot) -> nudge.Guide:
        return omniguide_style(robot, esdf, self.decoder, scale=self.scale, eef_threshold=self.eef_threshold,
                               wrist_threshold=self.wrist_threshold)


class ChunkFilter:
    """Check each planned chunk; fall back in action space where it fails (module doc).

    Args:
        robot: the robot whose spheres are checked (the guide's robot).
        decoder: the EEF decoder that turns a normalized chunk into joints.
        check: ``"truth"`` (the simulator's obstacle spheres) or ``"esdf"`` (the replan's map).
        margin: required sphere clearance (m).
        substeps: configurations checked between consecutive steps.
        hold_limit: rejected replans in a row before the episode ends.
        held_object: check the grasped object too: while it is held (:class:`~.held.HeldObject`'s
            rule) its fitted spheres ride on the hand beside the robot's own (default True;
            the held object's contacts count in CR).
        fallback: ``"backup"`` (RAIL-style: a failing chunk is replaced whole) or ``"prefix"``
            (its checked prefix, the steps before the first unsafe one, runs, then the robot
            holds; the backup only when its first step fails): the robot moves up to where
            the check stops it instead of freezing where the whole chunk was refused.
    """

    def __init__(self, robot, decoder, check: str = "truth", margin: float = 0.02, substeps: int = 2,
                 hold_limit: int = HOLD_LIMIT, exec_steps: int = 5, held_object: bool = True,
                 fallback: str = "backup") -> None:
        from .held import HeldObject

        if fallback not in ("backup", "prefix"):
            raise ValueError(f"fallback must be 'backup' or 'prefix', got {fallback!r}")
        self.fallback = fallback
        self.held = HeldObject() if held_object else None
        if check not in ("truth", "esdf"):
            raise ValueError(f"check must be 'truth' (the simulator's obstacles) or 'esdf' (the replan's map), "
                             f"got {check!r}")
        self.robot, self.decoder, self.check, self.margin = robot, decoder, check, float(margin)
        self.substeps, self.hold_limit, self.exec_steps = int(substeps), int(hold_limit), int(exec_steps)
        self.begin(None)

    def begin(self, task) -> None:
        """Before an episode: no backup (the gripper open), counts zeroed."""
        self.backup = None  # nudge.safety.Backup: the unexecuted, already checked tail of the last accepted chunk
        self.executed = 0   # steps of the last chunk that ran before this replan
        self.rejected_in_row = 0
        self.counts = {"rejected": 0, "checked": 0}
        self.stop = False
        if getattr(self, "held", None) is not None:
            self.held.begin(task)

    def __call__(self, task, A: torch.Tensor, actions: np.ndarray, esdf=None) -> tuple[np.ndarray, bool]:
        """``A [1, H, d]`` the normalized chunk, ``actions [H, 7]`` its LIBERO actions ->
        (the actions to execute ``[H, 7]``, whether the chunk passed).

        The check and the fallback are :class:`nudge.safety.SafetyFilter`'s on an action
        plan: the chunk's joints (the EEF decoder from the simulator's joints) against the
        world, and where it fails :data:`HOLD` (zero deltas, the gripper as last commanded)
        after the backup tail or the checked prefix."""
        world = obstacle_world(task) if self.check == "truth" else esdf
        q_t = torch.as_tensor(task.q, dtype=torch.float32)[None]
        with torch.inference_mode():
            q, _ = self.decoder(A.to(torch.float32), q_t)
            robot = self.robot if self.held is None else self.held.robot(task, self.robot)
            filt = SafetyFilter(robot, world, margin=self.margin, substeps=self.substeps, relative=True,
                                fallback=self.fallback, hold=HOLD)
            out, verdict = filt.verify(torch.as_tensor(actions)[None], q_t, self.executed, self.backup, path=q)
        self.backup, self.executed = verdict.backup, self.exec_steps
        safe = bool(verdict.safe)
        self.counts["checked"] += 1
        if safe:
            self.rejected_in_row = 0
            return actions, True
        n_ok = int(verdict.step_ok.long().cumprod(1).sum())  # the checked prefix's length
        self.counts["rejected"] += 1
        moving = self.fallback == "prefix" and n_ok > 0
        self.rejected_in_row = 0 if moving else self.rejected_in_row + 1  # a prefix that runs is not a hold
        self.stop = self.rejected_in_row >= self.hold_limit
        if moving:
            self.counts["prefix"] = self.counts.get("prefix", 0) + 1
        return out[0].numpy(), False

    def stats(self) -> dict:
        """The episode's counts: checked and rejected replans (and prefix fallbacks)."""
        out = {"rejected_replans": self.counts["rejected"], "checked_replans": self.counts["checked"]}
        if self.fallback == "prefix":
            out["prefix_replans"] = self.counts.get("prefix", 0)
        return out


class RailStyle(Nudge):
    """The unguided chunk through the ground-truth :class:`ChunkFilter` (RAIL-style baseline)."""

    def __init__(self, policy: LiberoPolicy, margin: float = 0.02, *, action_scale: Sequence[float] = NOMINAL_SCALE,
                 robot=None, exec_steps: int = 5) -> None:
        super().__init__(policy, w=0.0, action_scale=action_scale, robot=robot)
        self.filter = ChunkFilter(self.robot, self.decoder, "truth", margin, exec_steps=exec_steps)
        self.name = "RAIL-style (ground truth)"

    def begin(self, task) -> None:
        super().begin(task)
        self.filter.begin(task)

    def stats(self) -> dict:
        return self.filter.stats()

    @property
    def stop(self) -> bool:
        return self.filter.stop

    def plan(self, state, noise):
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise)
        t1 = time.perf_counter()
        out, ok = self.filter(self._task(), A, finish_chunk(self.policy, A))
        self.timing["sample_s"] += t1 - t0
        self.timing["check_s"] += time.perf_counter() - t1
        self.timing["n"] += 1
        self.last_fallback = not ok
        return out


class NudgeVerified(Nudge):
    """NUDGE's guided chunk, then the :class:`ChunkFilter` (ground truth or the ESDF)."""

    def __init__(self, policy: LiberoPolicy, rho: float | None = None, kappa: float | None = None, *,
                 check: str = "truth", margin: float = 0.02, exec_steps: int = 5, fallback: str = "prefix",
                 **kw) -> None:
        super().__init__(policy, rho, kappa, **kw)
        self.filter = ChunkFilter(self.robot, self.decoder, check, margin, exec_steps=exec_steps, fallback=fallback)
        self.name = f"{self.name} + verifier ({'ground truth' if check == 'truth' else 'ESDF'})"

    def begin(self, task) -> None:
        super().begin(task)
        self.filter.begin(task)

    def stats(self) -> dict:
        return {**super().stats(), **self.filter.stats()}

    @property
    def stop(self) -> bool:
        return self.filter.stop

    def plan(self, state, noise):
        A, esdf = self.guided(state, noise)
        t1 = time.perf_counter()
        out, ok = self.filter(self.task, A, finish_chunk(self.policy, A), esdf)
        self.timing["check_s"] += time.perf_counter() - t1
        self.last_fallback = not ok
        return out
