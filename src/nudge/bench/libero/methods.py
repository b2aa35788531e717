"""The benchmark's other methods: OmniGuide-style guidance, the RAIL-style filter, NUDGE + verifier.

All of them plan with the same policy, noise and decoder as :class:`~.rollout.Nudge`
(:mod:`.rollout`); what differs is what is done to the chunk.

* :class:`OmniGuideStyle`: the paper's OmniGuide settings (``nudge.baselines.omniguide_style``:
  five probe points near the end effector, guidance scale 0.4, EEF / wrist thresholds
  0.2 / 0.1 m, the gradient's norm clipped to 1) on the **same one-view ESDF** as NUDGE,
  sharing NUDGE's EEF decoder. OmniGuide itself reconstructs the scene with VGGT from three
  RGB views; VGGT is not available here, so both guides read the same map.
* :class:`ChunkFilter` (the RAIL-style baseline and the verifier): the chunk, decoded to
  joints by the EEF decoder from the simulator's joints, is checked (the robot's spheres,
  the payload sphere and, while the target is held, its fitted spheres, :mod:`.held`) with
  :class:`nudge.baselines.SafetyFilter` (every robot sphere clears the obstacles by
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

Every planner keeps ``timing`` (seconds summed over replans: ``view_s``, ``esdf_s``,
``sample_s``, ``check_s``; ``n`` replans) and, for the filters, per-episode counts
(:meth:`ChunkFilter.episode_stats`): rejected replans, steps executed from a fallback.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
import torch

import nudge
from nudge.baselines import SafetyFilter, omniguide_style

from .policy import NOMINAL_SCALE, LiberoPolicy
from .rollout import Nudge, finish_chunk

__all__ = ["HOLD_LIMIT", "obstacle_world", "OmniGuideStyle", "ChunkFilter", "RailStyle", "NudgeVerified"]

HOLD_LIMIT = 12  # rejected replans in a row (12 x 5 steps = 3 s of holding) before the episode ends


def obstacle_world(task, frame: str = "base") -> "nudge.world.SDF":
    """The simulator's obstacle spheres as an analytic SDF (ground truth), in the robot's
    base frame (``frame="base"``) or the world frame."""
    from nudge.world import EmptyWorld, Sphere, Union

    T = np.linalg.inv(task.T_world_base) if frame == "base" else np.eye(4)
    spheres = [Sphere(T[:3, :3] @ np.asarray(o.center) + T[:3, 3], float(o.radius)) for o in task.obstacles]
    return Union(spheres) if spheres else EmptyWorld()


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
        self.begin_episode(None)

    def begin_episode(self, task) -> None:
        self.backup: np.ndarray | None = None   # the unexecuted, already checked tail of the last accepted chunk
        self.gripper = -1.0
        self.rejected_in_row = 0
        self.stats = {"rejected": 0, "checked": 0}
        self.stop = False
        if getattr(self, "held", None) is not None:
            self.held.begin_episode(task)

    def __call__(self, task, A: torch.Tensor, actions: np.ndarray, esdf=None) -> tuple[np.ndarray, bool]:
        """``A [1, H, d]`` the normalized chunk, ``actions [H, 7]`` its LIBERO actions ->
        (the actions to execute ``[H, 7]``, whether the chunk passed)."""
        world = obstacle_world(task) if self.check == "truth" else esdf
        q_t = torch.as_tensor(task.q, dtype=torch.float32)[None]
        with torch.inference_mode():
            q, _ = self.decoder(A.to(torch.float32), q_t)
            robot = self.robot if self.held is None else self.held.robot(task, self.robot)
            step_ok = SafetyFilter(robot, world, margin=self.margin, substeps=self.substeps, relative=True) \
                .step_safe(q, q_t)[0]
        safe = bool(step_ok.all())
        n_ok = int(torch.cumprod(step_ok.long(), 0).sum())  # the checked prefix's length
        self.stats["checked"] += 1
        if safe:
            self.rejected_in_row = 0
            rest = actions[self.exec_steps:]
            self.backup = rest.copy() if len(rest) else None
            self.gripper = float(actions[self.exec_steps - 1, 6])
            return actions, True
        self.stats["rejected"] += 1
        moving = self.fallback == "prefix" and n_ok > 0
        self.rejected_in_row = 0 if moving else self.rejected_in_row + 1  # a prefix that runs is not a hold
        self.stop = self.rejected_in_row >= self.hold_limit
        k = self.exec_steps
        hold = np.zeros_like(actions)
        hold[:, 6] = self.gripper
        if moving:  # the checked prefix, then hold where it ends
            hold[:n_ok] = actions[:n_ok]
            hold[n_ok:, 6] = actions[n_ok - 1, 6]
            rest = actions[k:n_ok]
            self.backup = rest.copy() if len(rest) else None
            self.stats["prefix"] = self.stats.get("prefix", 0) + 1
        elif self.backup is not None:
            n = min(len(self.backup), len(hold))
            hold[:n] = self.backup[:n]
            hold[n:, 6] = self.backup[n - 1, 6]
            rest = self.backup[k:]
            self.backup = rest if len(rest) else None
        self.gripper = float(hold[k - 1, 6])
        return hold, False

    def episode_stats(self) -> dict:
        out = {"rejected_replans": self.stats["rejected"], "checked_replans": self.stats["checked"]}
        if self.fallback == "prefix":
            out["prefix_replans"] = self.stats.get("prefix", 0)
        return out


class RailStyle(Nudge):
    """The unguided chunk through the ground-truth :class:`ChunkFilter` (RAIL-style baseline)."""

    def __init__(self, policy: LiberoPolicy, margin: float = 0.02, *, action_scale: Sequence[float] = NOMINAL_SCALE,
                 robot=None, exec_steps: int = 5) -> None:
        super().__init__(policy, w=0.0, action_scale=action_scale, robot=robot)
        self.filter = ChunkFilter(self.robot, self.decoder, "truth", margin, exec_steps=exec_steps)
        self.name = "RAIL-style (ground truth)"

    def begin_episode(self, task) -> None:
        self.filter.begin_episode(task)

    def episode_stats(self) -> dict:
        return self.filter.episode_stats()

    @property
    def stop(self) -> bool:
        return self.filter.stop

    def plan(self, task, state, noise):
        t0 = time.perf_counter()
        A = self.policy.sample(state, noise=noise)
        t1 = time.perf_counter()
        out, ok = self.filter(task, A, finish_chunk(self.policy, A))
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

    def begin_episode(self, task) -> None:
        super().begin_episode(task)
        self.filter.begin_episode(task)

    def episode_stats(self) -> dict:
        return {**super().episode_stats(), **self.filter.episode_stats()}

    @property
    def stop(self) -> bool:
        return self.filter.stop

    def plan(self, task, state, noise):
        A, esdf = self.guided(task, state, noise)
        t1 = time.perf_counter()
        out, ok = self.filter(task, A, finish_chunk(self.policy, A), esdf)
        self.timing["check_s"] += time.perf_counter() - t1
        self.last_fallback = not ok
        return out
