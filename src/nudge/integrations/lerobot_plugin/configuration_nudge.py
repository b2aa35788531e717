"""``NudgeConfig``: the ``nudge`` policy type's fields (``--policy.<field>=...`` in ``lerobot-eval``)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig

import nudge
from nudge.world import load_world

__all__ = ["NudgeConfig", "parse_schedule"]

logger = logging.getLogger(__name__)

DECODERS = ("joint_pose", "joint_delta", "eef_pose", "eef_delta")


def parse_schedule(text: str) -> str | tuple[str, int]:
    """``"all"`` -> ``"all"``; ``"last:N"`` (or ``"last N"``) -> ``("last", N)`` (:class:`nudge.Guide`)."""
    s = str(text).strip().lower()
    if s == "all":
        return "all"
    head, _, n = s.replace(" ", ":").partition(":")
    if head == "last" and n.isdigit():
        return ("last", int(n))
    raise ValueError(f"--policy.schedule must be 'all' or 'last:N' (guide only the last N denoising steps), "
                     f"got {text!r}")


@PreTrainedConfig.register_subclass("nudge")
@dataclass
class NudgeConfig(PreTrainedConfig):
    """A saved LeRobot policy with NUDGE guidance attached (see :mod:`nudge.integrations.lerobot_plugin`).

    Units: metres; the world is in the robot's base frame. The policy's state must hold the
    robot's joints (radians, ``joint_dims``); its actions are what ``decoder`` says.
    """

    # The wrapped policy: a folder saved by LeRobot (config.json, model.safetensors and the
    # policy_preprocessor / policy_postprocessor files), or a Hub repo id.
    base_path: str | None = None
    # Robot: a built-in name (nudge.builtin_robots(): "panda", "ur5e") or a URDF path.
    robot: str = "panda"
    # Sphere set: a subset name of a built-in robot (e.g. "arm_hand") or a cuRobo-style YAML; None: default.
    spheres: str | None = None
    # End-effector link for the EEF decoders (default: the robot's TCP).
    ee_link: str | None = None
    # World, exactly one of: a scene file of primitives (nudge.world.load_world, docs/scenes.md) ...
    world: str | None = None
    # ... or the live ESDF service's snapshot address (nudge serve-esdf), e.g. "tcp://127.0.0.1:5556".
    esdf: str | None = None
    # ESDF client: the most a chunk waits for a map (s), and the age past which a map is stale (s).
    esdf_timeout_s: float = 0.005
    esdf_max_age_s: float = 0.5
    # Safety margin of the collision cost (m).
    d_safe: float = 0.02
    # Guidance weight, exactly one of: w (raw weight) or rho in [0, 1) with kappa / kappa_file.
    w: float | None = None
    rho: float | None = None
    kappa: float | None = None
    # A kappa calibration saved by nudge.KappaCalibration.save (JSON).
    kappa_file: str | None = None
    # Which denoising steps are guided: "all" or "last:N".
    schedule: str = "all"
    # How actions map to joints: joint_pose, joint_delta, eef_pose or eef_delta.
    decoder: str = "joint_pose"
    # Physical scale of the decoder's arm dims (EEF deltas: e.g. [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]); None: 1.
    action_scale: list[float] | None = None
    # Indices of the action dims the decoder reads (default: the first ones).
    arm_dims: list[int] | None = None
    # Indices of the robot's joints in observation.state (default: the first n_q).
    joint_dims: list[int] | None = None
    # Optional JSON-lines file: one record per chunk (guided steps, cost at the first guided step).
    log_path: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            self._check()
            self._base_config = None
            if self.pretrained_path is None:  # make_policy / processors then load the base (modeling_nudge)
                self.pretrained_path = Path(self.base_path) if Path(self.base_path).exists() else self.base_path
            if not self.input_features or not self.output_features:
                base = self.base_config()  # lerobot-eval checks the env against these features
                self.input_features = dict(self.input_features or base.input_features)
                self.output_features = dict(self.output_features or base.output_features)
        except ValueError as exc:
            # lerobot-eval's parser (draccus) replaces any ValueError raised here by "Couldn't
            # instantiate class NudgeConfig using the given arguments": log the message, which
            # names the flag, so that the command line shows it too.
            logger.error("%s", exc)
            raise

    def _check(self) -> None:
        """Every field on its own and together; ``ValueError`` naming the flag."""
        if not self.base_path:
            raise ValueError("--policy.type=nudge needs --policy.base_path: the folder of the saved LeRobot policy "
                             "to guide (where its config.json and model.safetensors are), or its Hub repo id")
        self._check_robot()
        if (self.world is None) == (self.esdf is None):
            raise ValueError("give exactly one world for NUDGE: --policy.world=FILE.yaml (primitives) or "
                             f"--policy.esdf=tcp://HOST:PORT (live ESDF service); got world={self.world!r}, "
                             f"esdf={self.esdf!r}")
        if self.world is not None:
            if not Path(self.world).is_file():
                raise ValueError(f"--policy.world={self.world!r} is not a file: give a scene file (YAML) of "
                                 f"primitives (docs/scenes.md)")
            try:
                load_world(self.world)  # read again when the policy is built; errors surface at parse time
            except ValueError as exc:
                raise ValueError(f"--policy.world={self.world!r}: {exc}") from exc
        if (self.w is None) == (self.rho is None):
            raise ValueError(f"give exactly one guidance weight: --policy.w=... (raw) or --policy.rho=... with "
                             f"--policy.kappa / --policy.kappa_file; got w={self.w!r}, rho={self.rho!r}")
        if self.rho is not None and self.kappa is None and self.kappa_file is None:
            raise ValueError("--policy.rho needs the gradient scale: --policy.kappa=... or --policy.kappa_file=... "
                             "(nudge.calibrate_kappa(...).save(path)), or give --policy.w instead")
        if self.decoder not in DECODERS:
            raise ValueError(f"--policy.decoder must be one of {list(DECODERS)}, got {self.decoder!r}")
        for name in ("d_safe", "esdf_timeout_s", "esdf_max_age_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"--policy.{name} must be a finite number >= 0, got {v!r}")
        parse_schedule(self.schedule)

    def _check_robot(self) -> None:
        """The robot loads (read again when the policy is built) and has collision spheres."""
        try:
            robot = nudge.load_robot(self.robot, spheres=self.spheres, ee_link=self.ee_link)
        except (ValueError, OSError) as exc:
            raise ValueError(f"--policy.robot={self.robot!r} with --policy.spheres={self.spheres!r}, "
                             f"--policy.ee_link={self.ee_link!r}: {exc}") from exc
        if not robot.spheres:  # a bare URDF: the cost would be 0 everywhere, guidance silently off
            raise ValueError(f"--policy.robot={self.robot!r} has no collision spheres: give --policy.spheres=FILE.yml "
                             f"(fit one with: nudge spherize --urdf {self.robot} --out FILE.yml)")

    def base_config(self) -> PreTrainedConfig:
        """The wrapped policy's config (read once from ``base_path``), on this config's device."""
        if getattr(self, "_base_config", None) is None:
            import lerobot.policies  # noqa: F401 (registers LeRobot's own policy types, e.g. "diffusion")

            try:
                cfg = PreTrainedConfig.from_pretrained(self.base_path)
            except ValueError as exc:
                raise ValueError(f"--policy.base_path={self.base_path!r}: {exc}") from exc
            except Exception as exc:  # noqa: BLE001 (missing files, Hub errors, a config LeRobot cannot parse)
                raise ValueError(f"--policy.base_path={self.base_path!r} is not a saved LeRobot policy (a folder "
                                 f"with config.json, or a Hub repo id): {type(exc).__name__}: {exc}") from exc
            cfg.pretrained_path = Path(self.base_path) if Path(self.base_path).exists() else self.base_path
            if self.device is not None:
                cfg.device = self.device
            self._base_config = cfg
        return self._base_config

    # NUDGE is inference-only: the training hooks describe the base policy's.
    @property
    def observation_delta_indices(self) -> list[int] | None:
        return self.base_config().observation_delta_indices

    @property
    def action_delta_indices(self) -> list[int] | None:
        return self.base_config().action_delta_indices

    @property
    def reward_delta_indices(self) -> list[int] | None:
        return self.base_config().reward_delta_indices

    def get_optimizer_preset(self):
        raise ValueError("the nudge policy type is inference-only (lerobot-eval); train the base policy itself")

    def get_scheduler_preset(self):
        return None

    def validate_features(self) -> None:
        if "action" not in (self.output_features or {}):
            raise ValueError("the wrapped policy declares no 'action' output feature")
        if "observation.state" not in (self.input_features or {}):
            raise ValueError("NUDGE reads the robot's joints from observation.state, which the wrapped policy "
                             "does not take as input")
