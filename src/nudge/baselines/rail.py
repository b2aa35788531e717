"""A RAIL-style safety filter: verify each chunk, fall back to a verified backup.

RAIL (Jung et al., 2025) checks the policy's chunk after generation and, when it could
collide, substitutes a failsafe (an ARMTD stopping maneuver) instead of correcting it.
Ours: a chunk is *safe* when every collision sphere clears every obstacle by ``margin``
at every chunk step and at ``substeps`` interpolated configurations between steps
(the hinge cost with ``d_safe = margin`` is exactly 0). An unsafe chunk is replaced by
the unexecuted tail of the last safe chunk (already verified) and then by holding
still, which is safe because the current configuration was verified when it was planned.

Chunks are clipped to the joint limits before the check (the robot executes clipped
joints), so what is verified is what runs. The backup is only used from the state it was
planned for; a row whose robot is elsewhere holds still.

``filter(q_traj [B, H, n_q], q_t [B, n_q], executed: int) -> (q_out [B, H, n_q], safe [B])``
"""

from __future__ import annotations

import torch

from nudge.cost import CollisionCost

__all__ = ["SafetyFilter"]


class SafetyFilter:
    """Reject unsafe chunks; keep per-row state of the last safe plan.

    Args:
        robot, world: the guidance spheres and the SDF they are checked against.
        margin: required clearance (metres).
        substeps: interpolated configurations checked between consecutive steps.
    """

    def __init__(self, robot, world, margin: float = 0.01, substeps: int = 2) -> None:
        self.cost = CollisionCost(robot, world, d_safe=margin, substeps=substeps)
        self._tail: torch.Tensor | None = None          # [B, H, n_q] the backup plan per row
        self._start: torch.Tensor | None = None         # [B, n_q] where that plan starts

    def reset(self) -> None:
        """Forget the last plan (call between episodes)."""
        self._tail = self._start = None

    def is_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the motion ``q_t -> q_traj[0] -> ... -> q_traj[-1]`` keeps the margin."""
        value, _ = self.cost(q_traj, q_t)
        return value <= 0

    def filter(self, q_traj: torch.Tensor, q_t: torch.Tensor, executed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Accept safe rows; replace unsafe rows by the backup.

        Args:
            q_traj: ``[B, H, n_q]`` the policy's decoded chunk from ``q_t``.
            q_t: ``[B, n_q]`` current joints.
            executed: steps of the previous output executed since the last call (the
                backup starts after them).

        Returns:
            ``q_out [B, H, n_q]`` and ``safe [B]`` (False where the backup was used).
        """
        if executed < 0:
            raise ValueError(f"executed must be >= 0, got {executed!r}")
        robot = self.cost.robot
        # the robot executes clipped joints: verify (and hand back) exactly what it will run
        q_traj = torch.minimum(torch.maximum(q_traj, robot.lower_limits.to(q_traj)), robot.upper_limits.to(q_traj))
        B, H, _ = q_traj.shape
        if self._tail is not None and self._tail.shape[0] != B:
            raise ValueError(f"batch size changed from {self._tail.shape[0]} to {B}; call reset() first")
        safe = self.is_safe(q_traj, q_t)
        hold = q_t[:, None].expand(B, H, q_t.shape[-1])
        if self._tail is None or executed >= self._tail.shape[1]:
            backup = hold
        else:
            rest = self._tail[:, executed:]
            backup = torch.cat([rest, rest[:, -1:].expand(B, H - rest.shape[1], -1)], dim=1)
            # the tail continues from where the robot is only if the robot followed it
            backup = torch.where(self._on_tail(q_t, executed)[:, None, None], backup, hold)
        out = torch.where(safe[:, None, None], q_traj, backup)
        self._tail, self._start = out.clone(), q_t.clone()
        return out, safe

    def _on_tail(self, q_t: torch.Tensor, executed: int) -> torch.Tensor:
        """Rows whose robot stands where the last plan says it should after ``executed`` steps."""
        expected = self._start if executed == 0 else self._tail[:, executed - 1]
        return (expected - q_t).abs().amax(-1) < 1e-4
