"""NUDGE in ``lerobot-eval`` (LeRobot 0.7) by configuration alone: the policy type ``nudge``.

LeRobot 0.7 extends itself through third-party plugin packages: ``lerobot-eval`` imports
every installed distribution whose name starts with ``lerobot_policy_`` before it parses
its arguments, and resolves a policy type ``X`` to the sibling modules of its registered
config class (``configuration_X`` -> ``modeling_X`` with ``XPolicy``, ``processor_X``).
This package is that plugin. ``nudge`` wraps any saved LeRobot policy (DiffusionPolicy,
PI0, PI05, SmolVLA): it loads the policy and its processors from ``base_path``, builds the
guide from the configuration (robot, sphere set, world, weight, schedule, decoder) and
attaches it with :func:`nudge.integrations.lerobot.attach`. Nothing else changes: the
observation and action pipelines are the base policy's own.

Installed with ``pip install -e ".[lerobot07]" ./plugins/lerobot_policy_nudge``
(the small ``lerobot_policy_nudge`` distribution that LeRobot discovers), or without it by
naming this package on the command line: ``--policy.discover_packages_path=
nudge.integrations.lerobot_plugin``. Then::

    lerobot-eval --env.type=<your env> --eval.n_episodes=10 \\
        --policy.type=nudge --policy.base_path=outputs/train/.../pretrained_model \\
        --policy.robot=panda --policy.spheres=arm_hand \\
        --policy.world=scene.yaml --policy.w=0.05 --policy.schedule=last:2

or the same fields in a YAML file given as ``--config_path``. The world is either
``--policy.world=FILE.yaml`` (a scene file of primitives, :func:`nudge.world.load_world`, docs/scenes.md)
or ``--policy.esdf=tcp://HOST:PORT`` (the live ESDF service, ``nudge serve-esdf``).
Every field is documented on :class:`~nudge.integrations.lerobot_plugin.configuration_nudge.NudgeConfig`.
"""

import lerobot as _lerobot

if tuple(int(p) for p in _lerobot.__version__.split(".")[:2] if p.isdigit()) < (0, 7):
    raise ImportError(f"the nudge policy type needs LeRobot 0.7 (pip install -e '.[lerobot07]', Python "
                      f">= 3.12); this is LeRobot {_lerobot.__version__}: with it, use "
                      f"nudge.integrations.lerobot.attach from Python")

from .configuration_nudge import NudgeConfig  # noqa: E402

__all__ = ["NudgeConfig"]
