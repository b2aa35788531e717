"""LeRobot plugin entry: registers the policy type ``nudge`` (see :mod:`nudge.integrations.lerobot_plugin`)."""

from nudge.integrations.lerobot_plugin import NudgeConfig

__all__ = ["NudgeConfig"]
