"""``NudgePolicy``: a saved LeRobot policy with NUDGE attached, built from a :class:`NudgeConfig`.

LeRobot builds it through its own factory (``make_policy`` -> ``NudgePolicy.from_pretrained``
with ``pretrained_path = base_path``); every call is the base policy's, guided:
``select_action(batch) -> [B, action_dim]``, ``predict_action_chunk(batch) -> [B, n, action_dim]``
(normalized actions, as the base returns them; the base's postprocessor unnormalizes).
"""

from __future__ import annotations

import logging

import torch
from torch import Tensor

from lerobot.policies.factory import get_policy_class
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor.factory import load_pretrained_policy_processors

from .build import ChunkLog, attach_from_config
from .configuration_nudge import NudgeConfig

__all__ = ["NudgePolicy"]

logger = logging.getLogger(__name__)


class NudgePolicy(PreTrainedPolicy):
    """The base policy of ``config.base_path``, guided (inference only).

    Attributes:
        base: the wrapped LeRobot policy (its class unchanged; hooks on the instance).
        attachment: the live :class:`nudge.integrations.lerobot.Attachment` (``infos``, ``q_t``, ``chunks``).
    """

    config_class = NudgeConfig
    name = "nudge"

    def __init__(self, config: NudgeConfig, base: PreTrainedPolicy | None = None, **kwargs):
        super().__init__(config)
        self.base = base if base is not None else self._load_base(config)
        pre, post = load_pretrained_policy_processors(config.base_path, trust_remote_code=config.trust_remote_code)
        self.attachment = attach_from_config(config, self.base, pre, post)
        self._log = ChunkLog(config.log_path) if config.log_path else None
        self._logged = 0
        logger.info("NUDGE attached to %s from %s: %r", type(self.base).__name__, config.base_path,
                    self.attachment.guide)
        if str(config.pretrained_path) == str(config.base_path):  # built from --policy.type=nudge
            logger.info("NUDGE: the weights of %s were loaded from --policy.base_path=%s. LeRobot's start-up "
                        "warning 'No pretrained path was provided, evaluated policy will be built from scratch "
                        "(random weights)' only says that --policy.path was not given; it does not apply to "
                        "--policy.type=nudge (to avoid it, save the nudge config with "
                        "NudgeConfig(...).save_pretrained(DIR) and run lerobot-eval --policy.path=DIR)",
                        type(self.base).__name__, config.base_path)

    @staticmethod
    def _load_base(config: NudgeConfig) -> PreTrainedPolicy:
        base_cfg = config.base_config()
        return get_policy_class(base_cfg.type).from_pretrained(config.base_path, config=base_cfg)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path=None, *, config: NudgeConfig | None = None, **kwargs):
        """What LeRobot's ``make_policy`` calls: the base from ``config.base_path``, guided."""
        if not isinstance(config, NudgeConfig):
            raise ValueError("NudgePolicy is built from a NudgeConfig: lerobot-eval --policy.type=nudge "
                             "--policy.base_path=<saved policy> ... (see nudge.integrations.lerobot_plugin)")
        policy = cls(config)
        policy.eval()
        return policy

    # ------------------------------------------------------------------ LeRobot's calls
    def _flush(self) -> None:
        att = self.attachment
        if self._log is not None and att.chunks > self._logged:
            self._log.write(att.chunks, att.infos, att.guide.cost.world)
            self._logged = att.chunks

    def reset(self) -> None:
        self.base.reset()

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        action = self.base.select_action(batch, **kwargs)
        self._flush()
        return action

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        chunk = self.base.predict_action_chunk(batch, **kwargs)
        self._flush()
        return chunk

    def forward(self, batch: dict[str, Tensor]):
        raise ValueError("the nudge policy type is inference-only (lerobot-eval); train the base policy itself")

    def get_optim_params(self):
        return self.base.get_optim_params()

    def count_queued_actions(self) -> int:
        return self.base.count_queued_actions()

    def supports_rtc(self) -> bool:
        fn = getattr(self.base, "supports_rtc", None)
        return bool(fn()) if callable(fn) else False

    def detach(self) -> PreTrainedPolicy:
        """Remove the guide and return the base policy, exactly as it was loaded."""
        self.attachment.detach()
        return self.base
