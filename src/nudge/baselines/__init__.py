"""Baselines (SPEC section 6): our reimplementations from the published descriptions.

* :class:`PostProjection`: sample unguided, then push the final chunk's joints out of
  collision by gradient steps on the same whole-body cost.
* :class:`ProbeGuide` / :func:`omniguide_style`: OmniGuide-style guidance from a sparse
  set of Cartesian probe points (the EEF point and four wrist points) instead of
  whole-body spheres, with a fixed scale and a clipped gradient.
* :func:`rail_style`: the RAIL-style filter, a preset of :class:`nudge.safety.SafetyFilter`:
  a chunk that would bring the robot's spheres within a margin of an obstacle is rejected
  and replaced by the verified tail of the last safe chunk, or by holding still.

They take the same ``(cost, decoder)`` pieces as :class:`nudge.Guide`, so a benchmark
swaps one for another without touching the policy. None of them is the original
authors' code; they are named "-style" for that reason.
"""

from .omniguide import ProbeGuide, omniguide_style, probe_robot
from .post_projection import PostProjection
from .rail import rail_style

__all__ = ["PostProjection", "ProbeGuide", "omniguide_style", "probe_robot", "rail_style"]
