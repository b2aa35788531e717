"""OmniGuide-style guidance: sparse Cartesian probe points instead of whole-body spheres.

OmniGuide (Song et al., 2026) evaluates its collision cost at the end-effector point and
four points around the wrist. We express each probe as a zero-extent collision point
with its own activation threshold and reuse :class:`~nudge.CollisionCost`: with the
cost's ``d_safe = s`` and a probe "radius" ``r``, the hinge ``[s + r - phi]_+`` is the
probe's ``[threshold - phi]_+`` with ``threshold = s + r``. The guidance step is
``A0 <- A0 - scale * clip(dC/dA)`` with the gradient's l2 norm (per chunk) clipped.
OmniGuide applies its step to a flow policy's velocity; we apply it to the clean
estimate, where every sampler here takes its guidance (an adaptation: for the Euler
flow step both are the same up to the step's time factor). Note that ``GuideInfo``'s
clearance for this robot is ``phi - threshold + d_safe`` per probe, not a distance.

Our reading of the published description (SPEC section 6): scale 0.4, thresholds 0.2 m
for the EEF point and 0.1 m for the wrist points, gradient norm clipped to 1.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from nudge.cost import CollisionCost
from nudge.guidance import Guide
from nudge.robot.model import Robot
from nudge.robot.spheres import CollisionSphere

__all__ = ["ProbeGuide", "probe_robot", "omniguide_style"]


def probe_robot(robot: Robot, eef_threshold: float = 0.2, wrist_threshold: float = 0.1,
                wrist_back: float = 0.10, wrist_offset: float = 0.06, d_safe: float = 0.05) -> Robot:
    """``robot`` carrying only the five probes, all in the EE frame.

    The EEF probe is the EE origin (the tool frame's origin for a robot with a tool,
    :meth:`nudge.Robot.with_tool`); the four wrist probes sit ``wrist_back`` behind it
    along the EE z axis (the approach axis; 0.10 m is the Panda's flange behind its TCP)
    at ``+-wrist_offset`` along the EE x and y axes. Probe "radii" are
    ``threshold - d_safe``; use the returned robot with ``CollisionCost(..., d_safe=d_safe)``.
    """
    if not (eef_threshold > d_safe and wrist_threshold > d_safe):
        raise ValueError(f"thresholds ({eef_threshold}, {wrist_threshold}) must exceed d_safe={d_safe}")
    o, b, ee = wrist_offset, -wrist_back, robot.ee_link
    T = np.eye(4) if robot.T_link_ee is None else robot.T_link_ee  # a tool frame (with_tool) is the EE frame

    def at(c):
        return tuple(float(v) for v in T[:3, :3] @ np.asarray(c, dtype=np.float64) + T[:3, 3])

    probes = [CollisionSphere(ee, at((0.0, 0.0, 0.0)), eef_threshold - d_safe)]
    probes += [CollisionSphere(ee, at(c), wrist_threshold - d_safe) for c in ((o, 0, b), (-o, 0, b), (0, o, b), (0, -o, b))]
    return robot.with_spheres(probes)


class ProbeGuide(Guide):
    """A :class:`nudge.Guide` whose step clips the gradient's l2 norm per chunk to ``grad_clip``.

    The clip is the public :meth:`nudge.Guide.step_direction` hook; ``info.grad`` stays
    the unclipped ``dC/dA``.
    """

    def __init__(self, cost: CollisionCost, decoder, *, w: float | Sequence[float], grad_clip: float = 1.0,
                 schedule="all") -> None:
        super().__init__(cost, decoder, w=w, schedule=schedule)
        if not grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0, got {grad_clip!r}")
        self.grad_clip = float(grad_clip)

    def step_direction(self, grad_A: torch.Tensor) -> torch.Tensor:
        """``dC/dA [..., H, d]`` scaled so that its l2 norm per chunk is at most ``grad_clip``."""
        norm = grad_A.flatten(-2).norm(dim=-1)[..., None, None]
        return grad_A * (self.grad_clip / norm.clamp_min(self.grad_clip))


def omniguide_style(robot: Robot, world, decoder, scale: float = 0.4, eef_threshold: float = 0.2,
                    wrist_threshold: float = 0.1, wrist_back: float = 0.10, grad_clip: float = 1.0,
                    schedule="all") -> ProbeGuide:
    """The OmniGuide-style guide for ``robot`` in ``world`` (defaults: SPEC section 6)."""
    d_safe = 0.5 * min(eef_threshold, wrist_threshold)
    probes = probe_robot(robot, eef_threshold, wrist_threshold, wrist_back, d_safe=d_safe)
    cost = CollisionCost(probes, world, d_safe=d_safe)
    return ProbeGuide(cost, decoder, w=scale, grad_clip=grad_clip, schedule=schedule)
