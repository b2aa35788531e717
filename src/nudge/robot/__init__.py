"""Robot models: URDF kinematic trees, batched FK with analytic Jacobians, collision spheres.

The names below are imported on first use (PEP 562), so a torch-free sub-module (the sphere
fitter's settings, :mod:`nudge.robot.fit_config`) can be imported without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "Robot": "nudge.robot.model",
    "load_robot": "nudge.robot.model",
    "builtin_robots": "nudge.robot.model",
    "CollisionSphere": "nudge.robot.spheres",
    "Payload": "nudge.robot.spheres",
    "load_spheres": "nudge.robot.spheres",
    "save_spheres": "nudge.robot.spheres",
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:
    from nudge.robot.model import Robot, builtin_robots, load_robot
    from nudge.robot.spheres import CollisionSphere, Payload, load_spheres, save_spheres


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'nudge.robot' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
