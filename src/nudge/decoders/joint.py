"""Joint-space decoders (SPEC section 3).

``JointPose``:  ``q_{t+i} = a_i``;                    pull-back: identity.
``JointDelta``: ``q_{t+i} = q_t + sum_{j<=i} a_j``;   pull-back: ``dC/da_j = sum_{i>=j} dC/dq_i``
(a reverse cumulative sum, :func:`~nudge.decoders.base.revcumsum`).
"""

from __future__ import annotations

import torch

from .base import ActionDecoder, revcumsum

__all__ = ["JointPose", "JointDelta"]


class JointPose(ActionDecoder):
    """Absolute joint targets: the arm dims of each action are ``q_{t+i}`` (radians/metres)."""

    def __init__(self, robot, **kw):
        self.native_dim = robot.n_q
        super().__init__(robot, **kw)

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state=None):
        return a, None

    def _pullback(self, ctx, grad_q: torch.Tensor) -> torch.Tensor:
        return grad_q


class JointDelta(ActionDecoder):
    """Joint deltas: ``q_{t+i} = q_t + sum_{j<=i} a_j``."""

    def __init__(self, robot, **kw):
        self.native_dim = robot.n_q
        super().__init__(robot, **kw)

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state=None):
        return q_t.unsqueeze(-2) + torch.cumsum(a, dim=-2), None

    def _pullback(self, ctx, grad_q: torch.Tensor) -> torch.Tensor:
        return revcumsum(grad_q)
