"""The ``nudge`` policy type's processors: the wrapped policy's own, loaded from ``base_path``.

LeRobot resolves ``make_<type>_pre_post_processors[_from_pretrained]`` in this sibling
module of :mod:`.configuration_nudge`. ``lerobot-eval`` passes its overrides (device,
``rename_map``) to the ``_from_pretrained`` variant; they apply to the base's pipelines.
"""

from __future__ import annotations

from typing import Any

from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.factory import load_pretrained_policy_processors

from .configuration_nudge import NudgeConfig

__all__ = ["make_nudge_pre_post_processors", "make_nudge_pre_post_processors_from_pretrained"]


def make_nudge_pre_post_processors_from_pretrained(
    config: NudgeConfig, pretrained_path=None, *, revision: str | None = None, dataset_stats=None,
    dataset_meta=None, preprocessor_overrides: dict[str, Any] | None = None,
    postprocessor_overrides: dict[str, Any] | None = None, preprocessor_config_filename: str | None = None,
    postprocessor_config_filename: str | None = None,
) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """The base policy's saved ``(preprocessor, postprocessor)``, with LeRobot's overrides."""
    names = {k: v for k, v in (("preprocessor_config_filename", preprocessor_config_filename),
                               ("postprocessor_config_filename", postprocessor_config_filename)) if v}
    return load_pretrained_policy_processors(
        config.base_path, revision=revision, preprocessor_overrides=preprocessor_overrides,
        postprocessor_overrides=postprocessor_overrides, trust_remote_code=config.trust_remote_code, **names)


def make_nudge_pre_post_processors(config: NudgeConfig, dataset_stats=None):
    """Without a pretrained path LeRobot calls this one: the base's pipelines on ``config.device``."""
    overrides = {"device_processor": {"device": str(config.device)}} if config.device else None
    return make_nudge_pre_post_processors_from_pretrained(config, preprocessor_overrides=overrides)
