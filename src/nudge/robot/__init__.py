"""Robot models: URDF kinematic trees, batched FK with analytic Jacobians, collision spheres."""

from nudge.robot.model import Robot, builtin_robots, load_robot
from nudge.robot.spheres import Payload, CollisionSphere, load_spheres, save_spheres

__all__ = ["Robot", "load_robot", "builtin_robots", "CollisionSphere", "Payload", "load_spheres", "save_spheres"]
