"""The filter: a check and a fallback composed for one plan kind (:class:`SafetyFilter`), and
its :class:`Verdict`. See :mod:`nudge.safety`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch

from .check import SafetyCheck, execute_deltas
from .fallback import Backup, Fallback, Hold, JointHold, _check_executed

__all__ = ["SafetyFilter", "Verdict"]


@dataclass(frozen=True)
class Verdict:
    """What one filter call decided.

    Attributes:
        safe: ``[B]`` bool, the plan passed the check (it runs as planned).
        path: ``[B, H, n_q]`` the joint path the check saw (for joint plans, the executed path).
        backup: the state to pass as ``backup=`` to the next call (the output itself).
        step_ok: ``[B, H]`` bool, the check per step.
        reason: '' when every row passed; else why rows were refused (e.g. "no map: stale
            ESDF ...", non-finite joints, below the margin).
    """

    safe: torch.Tensor
    path: torch.Tensor = field(repr=False)
    backup: Backup = field(repr=False)
    step_ok: torch.Tensor = field(repr=False)
    reason: str = ""

    @property
    def fallback(self) -> torch.Tensor:
        """``[B]`` bool: rows that got the fallback instead of their plan."""
        return ~self.safe


class SafetyFilter:
    """Check each plan; fall back per row where it fails (module doc).

    :meth:`verify` is the filter without state (the backup in and out); :meth:`filter`
    keeps the backup on the object for a loop that prefers that.

    Args:
        robot: the robot (its joint limits; its spheres when checking against ``world``).
        world, margin, substeps, relative, checker: the check (:class:`SafetyCheck`).
        max_step: joint plans: ``[n_q]`` (or a float for every joint) largest joint motion
            per control step, radians (joint-velocity limit times control period); None: no limit.
        fallback: ``"backup"`` or ``"prefix"`` (:class:`Fallback`).
        hold: None for joint plans (:class:`JointHold`); for action plans what holding still
            means (e.g. :class:`ActionHold`).
        decoder: action plans: ``decoder(plan, q_t) -> (path, ctx)`` gives the joints the
            plan reaches (any :class:`nudge.decoders.Decoder`); without it each call passes ``path=``.

    Joint plans: what is verified is what runs. The plan is first passed through the robot's
    execution model, :func:`execute_deltas` (each step's joint delta clipped to ``max_step``,
    then the joints clipped to their limits), and the filter hands back that executed path.
    """

    def __init__(self, robot, world=None, margin: float = 0.01, substeps: int = 2, max_step=None,
                 checker: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                 fallback: str = "backup", relative: bool = False, *, hold: Hold | None = None,
                 decoder=None) -> None:
        self.fallback = Fallback(fallback, JointHold() if hold is None else hold)
        self.safety_check = SafetyCheck(robot, world, margin=margin, substeps=substeps, relative=relative, checker=checker)
        self.robot, self.decoder = robot, decoder
        if self.fallback.hold.joints and decoder is not None:
            raise ValueError("decoder= is for action plans (give hold=, what holding still means in their units)")
        if max_step is not None:
            if not self.fallback.hold.joints:
                raise ValueError("max_step is the execution model of joint plans; an action plan's path comes "
                                 "from its decoder")
            m = torch.as_tensor(max_step, dtype=torch.float64).expand(robot.n_q).clone()
            if not (torch.isfinite(m).all() and (m > 0).all()):
                raise ValueError(f"max_step must be finite and > 0 per joint (radians per control step), got {max_step!r}")
            max_step = m
        self.max_step = max_step
        self._backup: Backup | None = None  # the stateful filter()'s last plan; verify() takes it explicitly

    def reset(self) -> None:
        """Forget the last plan (call between episodes)."""
        self._backup = None

    def is_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the joint motion ``q_t -> q_traj[0] -> ...`` is safe (as given, not executed)."""
        return self.safety_check.check(q_traj, q_t, per_step=self.fallback.mode == "prefix").safe

    def step_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H]`` bool: the joint motion into step ``i`` is safe (:class:`SafetyCheck`)."""
        return self.safety_check.step_safe(q_traj, q_t)

    def executed(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H, n_q]``: the path the robot runs for the planned ``q_traj`` from ``q_t`` (:func:`execute_deltas`)."""
        robot = self.robot
        deltas = torch.diff(torch.cat([q_t[:, None], q_traj], dim=1), dim=1)
        m = None if self.max_step is None else self.max_step.to(q_traj)
        return execute_deltas(q_t, deltas, robot.lower_limits.to(q_traj), robot.upper_limits.to(q_traj), m)

    def verify(self, plan: torch.Tensor, q_t: torch.Tensor, executed: int = 0, backup: Backup | None = None,
               path: torch.Tensor | None = None) -> tuple[torch.Tensor, Verdict]:
        """The filter without state: the caller passes the last :class:`Backup` and gets the next.

        Args:
            plan: ``[B, H, d]`` the chunk from ``q_t`` (joint targets, or actions with ``hold=``).
            q_t: ``[B, n_q]`` current joints.
            executed: steps of the previous output executed since it was planned.
            backup: the previous call's ``verdict.backup`` (None: none yet; failing rows hold).
            path: action plans without a ``decoder``: ``[B, H, n_q]`` the joints the plan reaches.

        Returns ``out [B, H, d]`` (joint plans: the executed path where safe; the fallback
        elsewhere) and the :class:`Verdict`.
        """
        _check_executed(executed)
        if not bool(torch.isfinite(q_t).all()):
            raise ValueError(f"q_t has non-finite values {q_t.tolist()}: where the robot stands is unknown, nothing "
                             f"can be verified from there")
        if self.fallback.hold.joints:
            if path is not None:
                raise ValueError("path= is for action plans; a joint plan's path is its execution (max_step, limits)")
            plan = path = self.executed(plan, q_t)  # verify (and hand back) exactly what the robot will run
        elif path is None:
            if self.decoder is None:
                raise ValueError("an action plan needs its joint path: path= [B, H, n_q], or decoder= on the filter")
            path, _ = self.decoder(plan, q_t)
        if path.shape[:2] != plan.shape[:2]:
            raise ValueError(f"path must have the plan's batch and steps {tuple(plan.shape[:2])}, got {tuple(path.shape)}")
        checked = self.safety_check.check(path, q_t, per_step=self.fallback.mode == "prefix")
        out, safe, nxt = self.fallback(plan, checked.step_ok, q_t, executed, backup)
        return out, Verdict(safe, path, nxt, checked.step_ok, checked.reason)

    def filter(self, plan: torch.Tensor, q_t: torch.Tensor, executed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`verify` with the backup kept on the filter (call :meth:`reset` between episodes).

        Returns ``out [B, H, d]`` and ``safe [B]`` (False where the fallback was used).
        """
        out, verdict = self.verify(plan, q_t, executed, self._backup)
        self._backup = verdict.backup
        return out, verdict.safe

    def __repr__(self) -> str:
        kind = "joint plans" if self.fallback.hold.joints else f"action plans, {self.fallback.hold!r}"
        return f"SafetyFilter({self.robot.name!r}, {kind}, fallback={self.fallback.mode!r})"
