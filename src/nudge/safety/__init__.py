"""Hard safety for action chunks: the check, apart from the fallback.

A chunk is a *plan* in some units: joint targets, or actions (e.g. end-effector deltas
and a gripper command) that a decoder turns into joints. Two independent pieces act on it::

    plan [B, H, d]  --(execution model / decoder)-->  path [B, H, n_q]   the joints it reaches
    SafetyCheck(path, q_t)          -> step_ok [B, H], reason            is each motion safe?
    Fallback(plan, step_ok, backup) -> out [B, H, d], safe [B], Backup   what runs instead

:class:`SafetyCheck` judges a joint path against any SDF (the robot's spheres clear every
obstacle by ``margin`` at every step and at ``substeps`` interpolated configurations
between steps; optionally ``relative``: ``min(margin, clearance at q_t)``) or against
any checker ``(q_path [B, H, n_q], q_t [B, n_q]) -> safe [B] or [B, H]`` bool. It fails
closed:

* a non-finite configuration (in the path or in ``q_t``) is never safe, whoever checks it;
* a world that says it has no usable map (:func:`map_status`: a
  :class:`~nudge.world.service.LiveWorld` with no map, a map stale past its client's
  ``max_age_s``, or an :class:`~nudge.world.EmptyWorld` carrying a reason) makes every row
  unsafe, and the reason says why: "no map" never reads as "no obstacle" here, although
  guidance may treat it as "no guidance".

:class:`Fallback` replaces the plan of a row that failed: ``"backup"`` (RAIL-style) runs
the unexecuted tail of the last safe plan (already checked) and then holds; ``"prefix"``
runs the steps before the first unsafe one and then holds (the backup only when the first
step is unsafe). What *holding still* means depends on the plan's units, so it is a small
protocol, :class:`Hold`: :class:`JointHold` for joint targets (stay where the robot is),
:class:`ActionHold` for delta actions (zero motion, chosen dims such as a gripper kept as
last commanded). The fallback's state is explicit: each call takes the previous
:class:`Backup` and returns the next.

:class:`SafetyFilter` composes them for one plan kind: joint plans (the robot's execution
model :func:`execute_deltas` under a velocity limit, the output being the executed path)
or action plans (``hold=`` an action hold; the path from ``decoder`` or given per call).
``nudge.NudgeVerifier`` and the RAIL-style baseline (``nudge.baselines.rail_style``) are
built on it.

Shapes: plans ``[B, H, d]`` (``d = n_q`` for joint plans), paths ``[B, H, n_q]``,
``q_t [B, n_q]``.
"""

from .check import Checked, SafetyCheck, execute_deltas, map_status
from .fallback import ActionHold, Backup, Fallback, Hold, JointHold
from .filter import SafetyFilter, Verdict

__all__ = ["execute_deltas", "map_status", "SafetyCheck", "Checked", "Hold", "JointHold", "ActionHold", "Backup",
           "Fallback", "SafetyFilter", "Verdict"]
