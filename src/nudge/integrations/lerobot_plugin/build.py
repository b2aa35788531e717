"""From a :class:`~.configuration_nudge.NudgeConfig` to a guide on a loaded LeRobot policy.

Also usable from Python: :func:`normalizers_from_processors` reads the state and action
statistics out of a policy's saved LeRobot pipelines. World files are read by
:func:`nudge.world.load_world` (the scene format, docs/scenes.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

import nudge
from nudge.decoders import EEFDelta, EEFPose, JointDelta, JointPose
from nudge.decoders.normalize import Normalizer
from nudge.world import load_world
from nudge.world.service import EsdfClient, LiveWorld

from ..lerobot import Attachment, attach, normalizer_from_lerobot

__all__ = ["normalizers_from_processors", "build_guide", "attach_from_config", "ChunkLog"]

_DECODERS = {"joint_pose": JointPose, "joint_delta": JointDelta, "eef_pose": EEFPose, "eef_delta": EEFDelta}


def _stats_of(pipeline, key: str) -> dict | None:
    for step in getattr(pipeline, "steps", ()):
        stats = getattr(step, "stats", None)
        if isinstance(stats, dict) and key in stats:
            return {k: torch.as_tensor(np.asarray(v), dtype=torch.float64) for k, v in stats[key].items()}
    return None


def normalizers_from_processors(base_config, preprocessor, postprocessor) -> tuple[Normalizer, Normalizer]:
    """``(state_norm, action_norm)`` from a policy's LeRobot pipelines and its ``normalization_mapping``.

    The statistics are the ones the pipelines' (un)normalizer steps apply; a feature the
    pipelines do not normalize gets the identity.
    """
    mapping = getattr(base_config, "normalization_mapping", {}) or {}
    out = []
    for key, kind, pipe, feats in (("observation.state", "STATE", preprocessor, base_config.input_features),
                                   ("action", "ACTION", postprocessor, base_config.output_features)):
        dim = int(feats[key].shape[0])
        stats = _stats_of(pipe, key)
        mode = mapping.get(kind, "IDENTITY")
        if stats is None or str(getattr(mode, "name", mode)).upper() == "IDENTITY":
            out.append(Normalizer.identity(dim))
        else:
            out.append(normalizer_from_lerobot(stats, mode))
    return out[0], out[1]


def _pad(norm: Normalizer, dim: int) -> Normalizer:
    """``norm`` over its dims, identity on the rest up to ``dim`` (PI0 / PI05 / SmolVLA pad actions)."""
    if norm.dim == dim:
        return norm
    n = dim - norm.dim
    return Normalizer(np.concatenate([np.asarray(norm.scale), np.ones(n)]),
                      np.concatenate([np.asarray(norm.offset), np.zeros(n)]), norm.mode)


def _model_action_dim(base_policy, action_dim: int) -> int:
    """The chunk width inside the sampling loop: ``max_action_dim`` for the flow policies."""
    if hasattr(base_policy, "model") and hasattr(base_policy.model, "denoise_step"):
        return int(getattr(base_policy.config, "max_action_dim", action_dim) or action_dim)
    return action_dim


def build_guide(config, base_policy, action_norm: Normalizer) -> nudge.Guide:
    """The :class:`nudge.Guide` a :class:`NudgeConfig` describes, for ``base_policy``'s chunks."""
    from .configuration_nudge import parse_schedule

    robot = nudge.load_robot(config.robot, spheres=config.spheres, ee_link=config.ee_link)
    if config.world is not None:
        world = load_world(config.world)
    else:
        device = next(iter(base_policy.parameters()), torch.empty(0)).device
        world = LiveWorld(EsdfClient(config.esdf, timeout_s=config.esdf_timeout_s, max_age_s=config.esdf_max_age_s,
                                     device=device))
    d = int(base_policy.config.output_features["action"].shape[0])
    width = _model_action_dim(base_policy, d)
    kw: dict[str, Any] = {"action_dim": width, "normalizer": _pad(action_norm, width)}
    if config.arm_dims is not None:
        kw["arm_dims"] = list(config.arm_dims)
    if config.action_scale is not None:
        kw["action_scale"] = list(config.action_scale) if len(config.action_scale) > 1 else config.action_scale[0]
    decoder = _DECODERS[config.decoder](robot, **kw)
    kappa = config.kappa
    if config.kappa_file is not None:
        kappa = nudge.KappaCalibration.load(config.kappa_file)
    weight = {"w": config.w} if config.w is not None else {"rho": config.rho, "kappa": kappa}
    return nudge.Guide(nudge.CollisionCost(robot, world, d_safe=config.d_safe), decoder,
                       schedule=parse_schedule(config.schedule), **weight)


def _cost_before(info):
    """``C(A0_hat)`` of a :class:`nudge.GuideInfo` (``cost_before``; ``value`` in older releases)."""
    for name in ("cost_before", "value"):
        value = getattr(info, name, None)
        if value is not None:
            return value
    return None


class ChunkLog:
    """Appends one JSON line per chunk to ``path``: its index, guided steps, active steps,
    the cost ``C(A0_hat)`` summed over the batch at the first active step, the reasons of
    inactive steps, and for a live world the pinned map's state (``"map"``: ``"ok"`` or why
    there is none, e.g. a stale snapshot or no server)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, chunk: int, infos: list, world=None) -> None:
        active = [i for i in infos if i.active]
        cost = _cost_before(active[0]) if active else None
        first = float(cost.sum()) if cost is not None else None
        record = {"chunk": chunk, "guided_steps": len(infos), "active_steps": len(active),
                  "cost_first_active": first if first is None or math.isfinite(first) else None,
                  "inactive_reasons": sorted({i.reason for i in infos if not i.active})}
        snapshot = getattr(world, "current", None)
        if snapshot is not None:
            record["map"] = getattr(snapshot, "reason", "") or "ok"
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")


def attach_from_config(config, base_policy, preprocessor, postprocessor) -> Attachment:
    """Attach the configured guide to ``base_policy`` (normalization from its pipelines)."""
    state_norm, action_norm = normalizers_from_processors(base_policy.config, preprocessor, postprocessor)
    guide = build_guide(config, base_policy, action_norm)
    return attach(base_policy, guide, state_norm=state_norm, joint_dims=config.joint_dims)
