"""NUDGE: training-free, inference-time whole-body obstacle avoidance for
diffusion and flow-matching robot policies.

Quick start::

    import torch, nudge
    robot = nudge.load_robot("panda")
    world = nudge.world.Union([nudge.world.Box(center=(0.5, 0.0, 0.3), half_extents=(0.05, 0.05, 0.05))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.02)
    value, grad_q = cost(torch.zeros(16, 7))     # q_traj [H, n_q] -> [], [H, n_q]
"""

from nudge import decoders, ik, rotations, samplers, world
from nudge.cost import CollisionCost, CostDiagnostics
from nudge.gauss_newton import GaussNewtonStep
from nudge.guidance import Guide, GuideInfo, KappaCalibration, calibrate_kappa, gradient_norms, rho_to_w, w_to_rho
from nudge.robot.model import Robot, builtin_robots, load_robot
from nudge.robot.spheres import Payload, CollisionSphere
from nudge.verifier import NudgeVerifier, Verdict

__version__ = "0.1.0"

__all__ = [
    "world",
    "decoders",
    "samplers",
    "ik",
    "rotations",
    "Guide",
    "GuideInfo",
    "GaussNewtonStep",
    "NudgeVerifier",
    "Verdict",
    "KappaCalibration",
    "calibrate_kappa",
    "gradient_norms",
    "rho_to_w",
    "w_to_rho",
    "load_robot",
    "builtin_robots",
    "Robot",
    "Payload",
    "CollisionSphere",
    "CollisionCost",
    "CostDiagnostics",
    "__version__",
]
