"""Post-Projection: gradient steps on the collision cost, after sampling, in joint space."""

from __future__ import annotations

import torch

from nudge.cost import CollisionCost

__all__ = ["PostProjection"]


class PostProjection:
    """Project a sampled chunk's joints out of collision.

    ``q <- clip(q - lr * dC/dq, limits)`` for at most ``steps`` iterations, stopping
    early once every row's cost is 0. The policy is not consulted: the correction is
    decoupled from its score (the weakness the paper points out).

    Args:
        cost: the whole-body :class:`~nudge.CollisionCost` (its ``d_safe`` is the target margin).
        steps: maximum gradient steps.
        lr: step size on ``dC/dq`` (``dC/dq`` is in m^2/rad, so ``lr`` is in rad^2/m^2).

    ``project(q_traj [..., H, n_q], q_start=None) -> q_traj [..., H, n_q]``; ``q_start
    [..., n_q]`` (the current joints) adds the segment to the first step when the cost
    has sub-steps.
    """

    def __init__(self, cost: CollisionCost, steps: int = 100, lr: float = 1.0) -> None:
        if steps < 0 or not lr > 0:
            raise ValueError(f"need steps >= 0 and lr > 0, got steps={steps!r}, lr={lr!r}")
        self.cost, self.steps, self.lr = cost, int(steps), float(lr)

    def project(self, q_traj: torch.Tensor, q_start: torch.Tensor | None = None) -> torch.Tensor:
        robot = self.cost.robot
        lo, hi = robot.lower_limits.to(q_traj), robot.upper_limits.to(q_traj)
        q = q_traj.clone()
        with torch.inference_mode():
            for _ in range(self.steps):
                value, grad = self.cost(q, q_start)
                if not bool((value > 0).any()):
                    break
                q = torch.minimum(torch.maximum(q - self.lr * grad, lo), hi)
        return q.clone()
