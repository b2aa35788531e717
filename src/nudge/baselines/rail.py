"""A RAIL-style safety filter: verify each chunk, fall back to a verified backup.

RAIL (Jung et al., 2025) checks the policy's chunk after generation and, when it could
collide, substitutes a failsafe (an ARMTD stopping maneuver) instead of correcting it.
Ours is a preset of :class:`nudge.safety.SafetyFilter` with RAIL's settings, applied to the
*unguided* chunk: a chunk is safe when every collision sphere clears every obstacle by
``margin`` at every chunk step and at ``substeps`` interpolated configurations between
steps (the hinge cost with ``d_safe = margin`` is exactly 0); an unsafe chunk is replaced
whole by the unexecuted tail of the last safe chunk (already verified), then by holding
still (``fallback="backup"``), which is safe because the current configuration was
verified when it was planned. The margin is absolute (no ``relative`` threshold) and
what is verified is the robot's execution of the chunk (:func:`nudge.safety.execute_deltas`
under ``max_step``).

The check, the fallback policies and their options (the prefix fallback, the relative
margin, action plans, checkers) are :mod:`nudge.safety`'s; this module only fixes RAIL's
choice among them.

``rail_style(robot, world, margin=0.01) -> SafetyFilter``;
``filter.verify(q_traj [B, H, n_q], q_t [B, n_q], executed, backup) -> (q_out [B, H, n_q], Verdict)``.
"""

from __future__ import annotations

from typing import Callable

import torch

from nudge.safety import SafetyFilter

__all__ = ["rail_style"]


def rail_style(robot, world=None, margin: float = 0.01, substeps: int = 2, max_step=None,
               checker: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None) -> SafetyFilter:
    """The RAIL-style filter (module doc): the whole-chunk check with an absolute ``margin``
    (metres) at ``substeps`` interpolated configurations, on the path executed under
    ``max_step`` (radians per control step, or None), against ``world`` (any SDF) or a
    ``checker``; a failing chunk gets the backup (the last safe plan's tail, then hold)."""
    return SafetyFilter(robot, world, margin=margin, substeps=substeps, max_step=max_step, checker=checker,
                        fallback="backup", relative=False)
