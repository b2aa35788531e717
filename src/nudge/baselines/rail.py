"""A RAIL-style safety filter: verify each chunk, fall back to a verified backup.

RAIL (Jung et al., 2025) checks the policy's chunk after generation and, when it could
collide, substitutes a failsafe (an ARMTD stopping maneuver) instead of correcting it.
Ours: a chunk is *safe* when every collision sphere clears every obstacle by ``margin``
at every chunk step and at ``substeps`` interpolated configurations between steps
(the hinge cost with ``d_safe = margin`` is exactly 0). An unsafe chunk is replaced by
the unexecuted tail of the last safe chunk (already verified) and then by holding
still, which is safe because the current configuration was verified when it was planned.

What is verified is what runs: the chunk is first passed through the robot's execution
model, :func:`execute_deltas` (each step's joint delta clipped to ``max_step``, the
joint-velocity limit times the control period, when one is given; then the joints clipped
to their limits), and the filter hands back that executed path. The backup is only used
from the state it was planned for; a row whose robot is elsewhere holds still.

The check itself is either the sphere cost against an SDF (``world``: any
:class:`~nudge.world.SDF`, analytic or a voxel ESDF) or any ground-truth checker the
caller has (``checker``: a callable ``(q_path [B, H, n_q], q_t [B, n_q]) -> safe [B]``
bool, e.g. a mesh collision checker), so the filter knows nothing of the scene.

Two options go beyond RAIL's whole-chunk test (both off by default, the RAIL-style baseline):

* ``fallback="prefix"``: an unsafe chunk is not thrown away whole: its verified prefix
  (the steps before the first unsafe motion) runs, then the robot holds at its end; only
  a chunk unsafe from its first step gets the backup. The robot keeps moving up to the
  point the check stops it, instead of freezing where the whole chunk was refused.
* ``relative=True``: a row whose robot already stands closer than ``margin`` (spheres are
  conservative: a robot can start or end an episode inside the margin without touching
  anything) may keep that clearance, not more: the threshold is ``min(margin,
  clearance at q_t)``. Without it such a robot can never move again.

``filter(q_traj [B, H, n_q], q_t [B, n_q], executed: int) -> (q_out [B, H, n_q], safe [B])``
"""

from __future__ import annotations

import torch

from dataclasses import dataclass
from typing import Callable

from nudge.cost import CollisionCost

__all__ = ["SafetyFilter", "Backup", "execute_deltas"]


def execute_deltas(q_t: torch.Tensor, deltas: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                   max_step: torch.Tensor | None = None) -> torch.Tensor:
    """The joints a robot reaches commanding ``deltas``: ``q_i = clip(q_{i-1} + clip(d_i, -m, m), lower, upper)``.

    Args:
        q_t: ``[B, n_q]`` current joints.
        deltas: ``[B, H, n_q]`` commanded joint deltas, one per control step (radians).
        lower, upper: ``[n_q]`` joint limits.
        max_step: ``[n_q]`` largest joint motion per control step (velocity limit times
            control period; radians), or None for no velocity limit.

    Returns ``q [B, H, n_q]``, step by step (a clipped step is not made up later). The
    per-joint clip is a saturating joint-velocity controller: each joint moves as far as
    its limit allows in the commanded direction.
    """
    q, out = q_t, []
    for i in range(deltas.shape[-2]):
        d = deltas[..., i, :]
        if max_step is not None:
            d = torch.minimum(torch.maximum(d, -max_step), max_step)
        q = torch.minimum(torch.maximum(q + d, lower), upper)
        out.append(q)
    return torch.stack(out, dim=-2) if out else deltas.clone()


class SafetyFilter:
    """Reject unsafe chunks; fall back to the last safe plan per row.

    :meth:`verify` is the filter without state (the backup in and out); :meth:`filter`
    keeps the backup on the object for a loop that prefers that.

    Args:
        robot: the robot (its joint limits; its spheres when checking against ``world``).
        world: the SDF the spheres are checked against, or None when ``checker`` is given.
        margin: required sphere clearance (metres; with ``world``).
        substeps: interpolated configurations checked between consecutive steps (with ``world``).
        max_step: ``[n_q]`` (or a float for every joint) largest joint motion per control
            step, radians (joint-velocity limit times control period); None: no limit.
        checker: instead of ``world``, any check ``(q_path [B, H, n_q], q_t [B, n_q]) ->
            [B] bool`` (True: the motion ``q_t -> q_path[0] -> ...`` is safe), or ``[B, H]``
            bool (True: the motion into step ``i`` is safe; needed for ``fallback="prefix"``
            to keep a prefix).
        fallback: ``"backup"`` (RAIL-style: the last safe plan's tail, then hold) or
            ``"prefix"`` (the unsafe chunk's verified prefix, then hold; the backup only
            when its first step is unsafe). See the module doc.
        relative: with ``world``, the threshold is ``min(margin, clearance at q_t)`` per row.
    """

    def __init__(self, robot, world=None, margin: float = 0.01, substeps: int = 2, max_step=None,
                 checker: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                 fallback: str = "backup", relative: bool = False) -> None:
        if fallback not in ("backup", "prefix"):
            raise ValueError(f"fallback must be 'backup' (last safe plan, then hold) or 'prefix' (the chunk's "
                             f"verified prefix, then hold), got {fallback!r}")
        if relative and world is None:
            raise ValueError("relative=True needs world (the clearance at q_t comes from the SDF); a checker "
                             "decides safety itself")
        self.fallback, self.relative, self.margin, self.substeps = fallback, bool(relative), float(margin), substeps
        if (world is None) == (checker is None):
            raise ValueError("give exactly one of world (an SDF the robot's spheres are checked against) "
                             "or checker (a callable (q_path [B, H, n_q], q_t [B, n_q]) -> safe [B])")
        if checker is not None and not callable(checker):
            raise ValueError(f"checker must be callable (q_path, q_t) -> safe [B], got {type(checker).__name__}")
        self.robot = robot
        self.cost = None if world is None else CollisionCost(robot, world, d_safe=margin, substeps=substeps)
        self.checker = checker
        if max_step is not None:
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
        """``[B]`` bool: the motion ``q_t -> q_traj[0] -> ... -> q_traj[-1]`` is safe (as given, not executed)."""
        if self.checker is not None:
            safe = torch.as_tensor(self.checker(q_traj, q_t), device=q_traj.device)
            if safe.shape != q_traj.shape[:1] or safe.dtype != torch.bool:
                raise ValueError(f"checker must return a bool tensor of shape {tuple(q_traj.shape[:1])}, "
                                 f"got {safe.dtype} {tuple(safe.shape)}")
            return safe
        if self.fallback == "prefix" or self.relative:
            return self.step_safe(q_traj, q_t).all(-1)
        value, _ = self.cost(q_traj, q_t)
        return value <= 0

    def step_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H]`` bool: the motion into step ``i`` (``substeps`` interpolated configurations and the step) is safe.

        With ``world``: every sphere's clearance there is at least the threshold
        (``margin``, or ``min(margin, clearance at q_t)`` with ``relative``). With a
        ``checker`` that judges whole chunks (``[B]``), every step of a row gets its verdict.
        """
        B, H = q_traj.shape[:2]
        if self.checker is not None:
            safe = torch.as_tensor(self.checker(q_traj, q_t), device=q_traj.device)
            if safe.dtype != torch.bool or safe.shape not in (q_traj.shape[:1], q_traj.shape[:2]):
                raise ValueError(f"checker must return a bool tensor of shape {(B,)} or {(B, H)}, "
                                 f"got {safe.dtype} {tuple(safe.shape)}")
            return safe[:, None].expand(B, H) if safe.dim() == 1 else safe
        n = self.substeps + 1
        prev = torch.cat([q_t[:, None], q_traj[:, :-1]], dim=1)                         # [B, H, n_q]
        frac = torch.arange(1, n + 1, dtype=q_traj.dtype, device=q_traj.device) / n      # [n]
        dense = prev[:, :, None] + frac[:, None] * (q_traj - prev)[:, :, None]           # [B, H, n, n_q]
        clearance = self.cost.diagnostics(dense.reshape(B, H * n, -1)).min_clearance.view(B, H, n).amin(-1)
        threshold = torch.full((B,), self.margin, dtype=q_traj.dtype, device=q_traj.device)
        if self.relative:
            now = self.cost.diagnostics(q_t[:, None]).min_clearance[:, 0]
            threshold = torch.minimum(threshold, now)
        return clearance >= threshold[:, None]

    def executed(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H, n_q]``: the path the robot runs for the planned ``q_traj`` from ``q_t`` (:func:`execute_deltas`)."""
        robot = self.robot
        deltas = torch.diff(torch.cat([q_t[:, None], q_traj], dim=1), dim=1)
        m = None if self.max_step is None else self.max_step.to(q_traj)
        return execute_deltas(q_t, deltas, robot.lower_limits.to(q_traj), robot.upper_limits.to(q_traj), m)

    def verify(self, q_traj: torch.Tensor, q_t: torch.Tensor, executed: int = 0, backup: "Backup | None" = None
               ) -> tuple[torch.Tensor, torch.Tensor, "Backup"]:
        """The filter without state: the caller passes the last :class:`Backup` and gets the next.

        Args:
            q_traj: ``[B, H, n_q]`` the policy's decoded chunk from ``q_t``.
            q_t: ``[B, n_q]`` current joints.
            executed: steps of the previous output executed since it was planned (the
                backup starts after them).
            backup: the previous call's backup (None: none yet; unsafe rows hold still).

        Returns:
            ``q_out [B, H, n_q]`` (the executed path of the chunk where safe, the backup
            elsewhere), ``safe [B]`` (False where the backup was used) and the next backup.
        """
        if not (isinstance(executed, int) and executed >= 0):
            raise ValueError(f"executed must be an int >= 0 (steps run since the last call), got {executed!r}")
        # the robot executes clipped joints and steps: verify (and hand back) exactly what it will run
        q_traj = self.executed(q_traj, q_t)
        B, H, _ = q_traj.shape
        if backup is not None and backup.path.shape[0] != B:
            raise ValueError(f"batch size changed from {backup.path.shape[0]} to {B}; start again without a backup "
                             f"(reset() for the stateful filter)")
        if self.fallback == "prefix":
            step_ok = self.step_safe(q_traj, q_t)                                   # [B, H]
            safe = step_ok.all(-1)
            n_ok = torch.cumprod(step_ok.long(), dim=1).sum(1)                      # verified prefix length [B]
        else:
            safe = self.is_safe(q_traj, q_t)
        hold = q_t[:, None].expand(B, H, q_t.shape[-1])
        if backup is None or executed >= backup.path.shape[1]:
            fallback = hold
        else:
            rest = backup.path[:, executed:]
            fallback = torch.cat([rest, rest[:, -1:].expand(B, H - rest.shape[1], -1)], dim=1)
            # the tail continues from where the robot is only if the robot followed it
            fallback = torch.where(backup.follows(q_t, executed)[:, None, None], fallback, hold)
        if self.fallback == "prefix":  # the verified prefix, then hold at its end; the backup when it is empty
            idx = torch.minimum(torch.arange(H, device=q_traj.device)[None], (n_ok - 1).clamp_min(0)[:, None])
            prefix = torch.gather(q_traj, 1, idx[..., None].expand(B, H, q_traj.shape[-1]))
            fallback = torch.where((n_ok > 0)[:, None, None], prefix, fallback)
        out = torch.where(safe[:, None, None], q_traj, fallback)
        return out, safe, Backup(out.clone(), q_t.clone())

    def filter(self, q_traj: torch.Tensor, q_t: torch.Tensor, executed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`verify` with the backup kept on the filter (call :meth:`reset` between episodes).

        Returns ``q_out [B, H, n_q]`` and ``safe [B]`` (False where the backup was used).
        """
        out, safe, self._backup = self.verify(q_traj, q_t, executed, self._backup)
        return out, safe


@dataclass(frozen=True)
class Backup:
    """The last verified plan per row: ``path [B, H, n_q]`` planned from ``start [B, n_q]``."""

    path: torch.Tensor
    start: torch.Tensor

    def follows(self, q_t: torch.Tensor, executed: int) -> torch.Tensor:
        """``[B]`` bool: rows whose robot stands where this plan says it should after ``executed`` steps."""
        expected = self.start if executed == 0 else self.path[:, executed - 1]
        return (expected - q_t).abs().amax(-1) < 1e-4
