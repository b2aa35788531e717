"""NUDGE: training-free, inference-time whole-body obstacle avoidance for
diffusion and flow-matching robot policies.

Quick start::

    import torch, nudge
    robot = nudge.load_robot("panda")
    world = nudge.world.Union([nudge.world.Box(center=(0.5, 0.0, 0.3), half_extents=(0.05, 0.05, 0.05))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.02)
    value, grad_q = cost(torch.zeros(16, 7))     # q_traj [H, n_q] -> [], [H, n_q]

The names below are imported on first use (PEP 562), so ``import nudge`` alone, and the
``nudge`` command's ``--help``, do not import torch; ``nudge.Guide`` and ``from nudge import
Guide`` work as usual.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it (a sub-module itself where the name is the module's)
_EXPORTS = {
    "world": "nudge.world",
    "perception": "nudge.perception",
    "decoders": "nudge.decoders",
    "samplers": "nudge.samplers",
    "ik": "nudge.ik",
    "rotations": "nudge.rotations",
    "safety": "nudge.safety",
    "Guide": "nudge.guidance",
    "GuideInfo": "nudge.guidance",
    "GaussNewtonStep": "nudge.gauss_newton",
    "NudgeVerifier": "nudge.verifier",
    "SafetyFilter": "nudge.safety",
    "Verdict": "nudge.safety",
    "KappaCalibration": "nudge.calibration",
    "calibrate_kappa": "nudge.calibration",
    "gradient_norms": "nudge.calibration",
    "rho_to_w": "nudge.guidance",
    "w_to_rho": "nudge.guidance",
    "load_robot": "nudge.robot.model",
    "builtin_robots": "nudge.robot.model",
    "Robot": "nudge.robot.model",
    "Payload": "nudge.robot.spheres",
    "CollisionSphere": "nudge.robot.spheres",
    "CollisionCost": "nudge.cost",
    "CostDiagnostics": "nudge.cost",
}

__all__ = [*_EXPORTS, "__version__"]

if TYPE_CHECKING:  # what static tools see; at run time __getattr__ imports on first use
    from nudge import decoders, ik, perception, rotations, safety, samplers, world
    from nudge.cost import CollisionCost, CostDiagnostics
    from nudge.gauss_newton import GaussNewtonStep
    from nudge.calibration import KappaCalibration, calibrate_kappa, gradient_norms
    from nudge.guidance import Guide, GuideInfo, rho_to_w, w_to_rho
    from nudge.robot.model import Robot, builtin_robots, load_robot
    from nudge.robot.spheres import CollisionSphere, Payload
    from nudge.safety import SafetyFilter, Verdict
    from nudge.verifier import NudgeVerifier



def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'nudge' has no attribute {name!r}")
    loaded = importlib.import_module(module)
    value = loaded if module == f"nudge.{name}" else getattr(loaded, name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
