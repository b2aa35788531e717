"""A small LeRobot environment plugin for the ``lerobot-eval`` tests of the ``nudge`` policy type.

The Panda in joint space next to a box: the observation is the arm's 7 joints
(``agent_pos`` -> ``observation.state``), a constant 3-vector (``environment_state``) and
a 64 x 64 frame (``pixels``, red while the arm touches the box: LeRobot records videos from it);
an action is the next joint configuration (absolute, radians, clipped to the joint limits).
The reward of a step is minus the collision cost of the new configuration against the box
(NUDGE's hinge-squared cost with ``d_safe = 0`` on the Panda's spheres): 0 when the arm is
clear, so an episode's summed reward measures how deep and how long the arm touched the box.

Registered the way LeRobot 0.7 takes third-party environments: importing this package
registers the ``nudge_panda`` env config (``--env.type=nudge_panda``, loaded with
``--env.discover_packages_path=gym_nudge_panda``) and the gymnasium id
``gym_nudge_panda/PandaBox-v0`` that LeRobot's gym integration builds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

import nudge
from nudge.world import Box

BOX = {"center": (0.45, 0.0, 0.45), "half_extents": (0.3, 0.3, 0.3)}  # the arm is always near it


class PandaBoxEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str = "rgb_array"):
        self.robot = nudge.load_robot("panda")
        self.ready = self.robot.pose("ready").numpy().astype(np.float32)
        self.cost = nudge.CollisionCost(self.robot, Box(**BOX), d_safe=0.0)
        lo, hi = (np.asarray(v, dtype=np.float32) for v in (self.robot.lower_limits, self.robot.upper_limits))
        self.lo, self.hi = lo, hi
        self.observation_space = gym.spaces.Dict({
            "agent_pos": gym.spaces.Box(lo, hi, dtype=np.float32),
            "environment_state": gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
            "pixels": gym.spaces.Box(0, 255, shape=(64, 64, 3), dtype=np.uint8)})
        self.action_space = gym.spaces.Box(lo, hi, dtype=np.float32)
        self.render_mode = render_mode
        self.q = self.ready.copy()
        self.last_cost = 0.0

    def _obs(self):
        return {"agent_pos": self.q.copy(), "environment_state": np.zeros(3, dtype=np.float32),
                "pixels": self.render()}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.q = self.ready + self.np_random.uniform(-0.05, 0.05, 7).astype(np.float32)
        self.last_cost = 0.0
        return self._obs(), {"is_success": False}

    def step(self, action):
        self.q = np.clip(np.asarray(action, dtype=np.float32), self.lo, self.hi)
        value, _ = self.cost(torch.as_tensor(self.q, dtype=torch.float64)[None])
        self.last_cost = float(value.sum())
        return self._obs(), -self.last_cost, False, False, {"is_success": False}

    def render(self):
        frame = np.zeros((64, 64, 3), dtype=np.uint8)
        frame[..., 0] = min(255, int(255 * self.last_cost * 100))  # red while the arm is in the box
        return frame


gym.register(id="gym_nudge_panda/PandaBox-v0", entry_point=PandaBoxEnv, max_episode_steps=300)

try:  # the LeRobot side: an env config `nudge_panda`
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.envs.configs import EnvConfig, _gym_settings

    JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))

    @EnvConfig.register_subclass("nudge_panda")
    @dataclass
    class NudgePandaEnvConfig(EnvConfig):
        task: str | None = "PandaBox-v0"
        fps: int = 10
        episode_length: int = 16
        features: dict[str, PolicyFeature] = field(default_factory=lambda: {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(3,)),
            "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=(64, 64, 3))})
        features_map: dict[str, str] = field(default_factory=lambda: {
            "action": "action", "agent_pos": "observation.state",
            "environment_state": "observation.environment_state", "pixels": "observation.image"})

        @property
        def gym_kwargs(self) -> dict:
            return {"max_episode_steps": self.episode_length}

        def sim_settings(self):
            return _gym_settings(self, "position", JOINTS, JOINTS)
except ImportError:  # LeRobot without the env-plugin API: the gymnasium env alone
    pass
