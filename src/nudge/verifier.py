"""NUDGE + verifier: the guided chunk, checked, with a fallback only where it still fails.

The paper names "NUDGE plus a verifier" as future work: guidance makes most chunks safe
without giving up the policy's motion, a verifier (RAIL-style) guarantees that nothing
unsafe is executed, and together the fallback (which stops the robot) is needed only for
the few chunks guidance could not clear. :class:`NudgeVerifier` is that loop step::

    sampler(..., guide=nv.guide)  ->  A [B, H, d]          the NUDGE-guided chunk
    q = nv.guide.decoder(A, q_t)                           its joints
    q_exec = robot's execution of q (velocity/joint clip)  what would run
    safe = verifier(q_exec, q_t)                           the check (any SDF or checker)
    q_out = q_exec where safe, else the fallback           tail of the last safe plan, then hold

It knows nothing of the scene: the guide carries its own cost (any SDF: primitives, a
voxel ESDF from a depth camera) and the :class:`~nudge.safety.SafetyFilter` its own check
(the robot's spheres against an SDF with a margin, or any ground-truth checker
``(q_path, q_t) -> safe``), so the guide can run on a fast, approximate map while the
check uses the best geometry there is. The check fails closed where guidance may not:
a live map that is gone or stale (no server, a server that went away, older than the
client's ``max_age_s``) refuses every chunk, and :attr:`~nudge.safety.Verdict.reason`
says why, while the guide reads the same missing map as "no guidance"; non-finite joints
are never safe. The verifier's state (the last safe plan) is explicit: each call takes
the previous :class:`~nudge.safety.Backup` and returns the next in
:attr:`~nudge.safety.Verdict.backup`.

Shapes: ``A [B, H, d]`` (the decoder's input units), ``q_t [B, n_q]``, paths ``[B, H, n_q]``.
"""

from __future__ import annotations

import torch

from .guidance import Guide
from .safety import Backup, SafetyFilter, Verdict

__all__ = ["NudgeVerifier"]


class NudgeVerifier:
    """NUDGE-guided chunks, verified before they run (module doc).

    Args:
        guide: the :class:`nudge.Guide` to sample with (pass ``nv.guide`` to the sampler);
            its decoder turns a chunk into joints.
        verifier: the :class:`~nudge.safety.SafetyFilter` (for joint plans) that checks the
            executed path (``world=`` an SDF with ``margin``, or ``checker=`` any
            ground-truth check; ``max_step`` for the robot's velocity limit).

    ``nv(A [B, H, d], q_t [B, n_q], executed=0, backup=None) -> (q_out [B, H, n_q], Verdict)``;
    ``executed`` is the number of steps of the previous output run since it was planned,
    ``backup`` the previous call's ``verdict.backup`` (None at the start of an episode).
    The :class:`~nudge.safety.Verdict` holds ``safe [B]``, ``path`` (the executed path the
    check saw), ``step_ok [B, H]``, ``reason`` and the next ``backup``.
    """

    def __init__(self, guide: Guide, verifier: SafetyFilter) -> None:
        if not isinstance(guide, Guide):
            raise ValueError(f"guide must be a nudge.Guide, got {type(guide).__name__}")
        if not isinstance(verifier, SafetyFilter):
            raise ValueError(f"verifier must be a nudge.safety.SafetyFilter, got {type(verifier).__name__}")
        if not verifier.fallback.hold.joints:
            raise ValueError(f"verifier must filter joint plans (the guide's decoded joints), got one for action plans "
                             f"({verifier.fallback.hold!r})")
        if guide.decoder.robot.joint_names != verifier.robot.joint_names:
            raise ValueError(f"the guide decodes joints {guide.decoder.robot.joint_names} but the verifier "
                             f"checks {verifier.robot.joint_names}")
        self.guide, self.verifier = guide, verifier

    def __call__(self, A: torch.Tensor, q_t: torch.Tensor, executed: int = 0, backup: Backup | None = None
                 ) -> tuple[torch.Tensor, Verdict]:
        """Decode the guided chunk ``A``, verify what would run, fall back where it fails."""
        q, _ = self.guide.decoder(A, q_t)
        return self.verify_path(q, q_t, executed, backup)

    def verify_path(self, q_traj: torch.Tensor, q_t: torch.Tensor, executed: int = 0, backup: Backup | None = None
                    ) -> tuple[torch.Tensor, Verdict]:
        """:meth:`__call__` for a chunk already decoded to joints ``q_traj [B, H, n_q]``."""
        return self.verifier.verify(q_traj, q_t, executed, backup)

    def __repr__(self) -> str:
        return f"NudgeVerifier(guide={self.guide!r}, verifier={type(self.verifier).__name__})"
