"""NUDGE inside LeRobot policies, attached and detached without forking them.

Install with the extra ``lerobot`` (``pip install -e ".[lerobot]"`` from a checkout) (LeRobot 0.4.x, Python 3.10-3.11) or
the extra ``lerobot07`` (LeRobot 0.7.x, Python >= 3.12); the same hooks serve both.
Two hooks, both on the policy *instance* (the classes are never modified):

- **DiffusionPolicy** (DDIM or DDPM): ``policy.diffusion.noise_scheduler`` is wrapped in
  :class:`nudge.integrations.diffusers.GuidedScheduler`, whose ``step`` nudges the clean
  estimate and re-encodes it (SPEC section 3).
- **PI0, PI05, SmolVLA** (flow matching, LeRobot's convention: noise at ``t = 1``,
  ``A0_hat = x_t - t v``): ``policy.model.denoise_step`` is wrapped so the velocity it
  returns re-encodes the nudged estimate, ``v' = (x_t - A0_tilde) / t``; LeRobot's own
  Euler step ``x_t + dt v'`` then lands on ``(t'/t) x_t + ((t - t')/t) A0_tilde``.
  ``timestep`` is ``[B]``, or ``[B, H]`` where LeRobot 0.7 clamps a clean action prefix
  (PI05's trained real-time chunking: prefix positions sit at ``t = 0``, keep LeRobot's
  velocity and are reset to the prefix after the step). With real-time chunking in guided
  mode (``rtc_config.enabled``) LeRobot's ``RTCProcessor`` wraps ``denoise_step``: it sees
  the nudged velocity and then pulls the chunk's prefix toward the previous chunk's
  leftover actions, so the actions already committed stay consistent.
  The step count is ``config.num_inference_steps`` (PI0, PI05) or ``config.num_steps``
  (SmolVLA).

``q_t`` comes from the policy's observation: ``policy.predict_action_chunk`` (SmolVLA:
``policy._get_action_chunk``, which its ``select_action`` calls directly) is wrapped to
read ``batch["observation.state"]`` (latest observation step), unnormalize it with the
state statistics, and pick the joint dims. LeRobot 0.4 and 0.7 normalize outside the
policy (processors), so the policy sees normalized states and emits normalized actions: build the guide's decoder with :func:`action_normalizer` and pass
:func:`state_normalizer` here, both from the same ``dataset_stats``.

A world with a ``refresh()`` method (:class:`nudge.world.service.LiveWorld` over the ESDF
service) is refreshed once per chunk, at the start of its sampling run, so every guided
step of one chunk sees one consistent map.

Everything runs inside ``torch.inference_mode()`` (LeRobot's eval loop). Detached, or
with a guide that is off, the policy computes exactly what it computes bare.

For ``lerobot-eval`` without writing Python, see :mod:`nudge.integrations.lerobot_plugin`
(``--policy.type=nudge``).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch

from ..decoders.normalize import Normalizer
from ..samplers.reencode import flow_clean_estimate, flow_velocity, step_index_of_flow_time
from .diffusers import GuidedScheduler

__all__ = ["attach", "Attachment", "action_normalizer", "state_normalizer", "normalizer_from_lerobot"]

_MODES = {"MIN_MAX": "min_max", "MEAN_STD": "mean_std", "IDENTITY": "identity", "QUANTILES": "quantiles",
          "QUANTILE10": "quantile10"}


def normalizer_from_lerobot(stats: dict, mode: Any) -> Normalizer:
    """A :class:`Normalizer` from one feature's LeRobot stats and its ``NormalizationMode``."""
    name = getattr(mode, "name", None) or getattr(mode, "value", None) or str(mode)
    key = _MODES.get(str(name).upper())
    if key is None:
        raise ValueError(f"unsupported LeRobot normalization mode {mode!r}; supported: {sorted(_MODES)}")
    return Normalizer.from_stats(stats, key)


def _feature_normalizer(policy_or_config, dataset_stats: dict, feature: str, kind: str) -> Normalizer:
    cfg = getattr(policy_or_config, "config", policy_or_config)
    mapping = getattr(cfg, "normalization_mapping", {})
    if feature not in dataset_stats:
        raise ValueError(f"dataset_stats has no {feature!r} entry; keys: {sorted(dataset_stats)}")
    mode = mapping.get(kind, "IDENTITY")
    return normalizer_from_lerobot(dataset_stats[feature], mode)


def action_normalizer(policy_or_config, dataset_stats: dict) -> Normalizer:
    """The normalizer of ``"action"`` under the policy's ``normalization_mapping["ACTION"]``."""
    return _feature_normalizer(policy_or_config, dataset_stats, "action", "ACTION")


def state_normalizer(policy_or_config, dataset_stats: dict) -> Normalizer:
    """The normalizer of ``"observation.state"`` under ``normalization_mapping["STATE"]``."""
    return _feature_normalizer(policy_or_config, dataset_stats, "observation.state", "STATE")


class Attachment:
    """A live attachment; :meth:`detach` (or leaving the ``with`` block) restores the policy.

    Each ``predict_action_chunk`` call is one sampling run: ``q_t`` is read from its
    observation and handed to the hooks, and the decoder's warm start starts cold.

    Attributes:
        kind: ``"diffusion"`` or ``"flow"``.
        q_t: the joints read from the latest observation ``[B, n_q]``.
        infos: :class:`nudge.GuideInfo` of the guided steps of the latest chunk.
        chunks: sampling runs (chunks) since attaching.
    """

    def __init__(self, policy, guide, kind: str, q_from_state: Callable[[torch.Tensor], torch.Tensor],
                 refresh_world: bool = True):
        self.policy, self.guide, self.kind = policy, guide, kind
        self.q_from_state = q_from_state
        self.refresh_world = refresh_world
        self.chunks = 0  # sampling runs (predict_action_chunk calls) since attaching
        self.q_t: torch.Tensor | None = None
        self._infos: list = []  # the flow hook's run
        self._state = None  # the decoder's warm start within the current chunk's sampling run
        self._scheduler: GuidedScheduler | None = None
        self._run: GuidedScheduler | None = None  # the diffusion hook's run
        self.attached = False
        self._saved: list[tuple[object, str, bool, object]] = []

    @property
    def infos(self) -> list:
        """:class:`nudge.GuideInfo` of the guided steps of the latest chunk (its sampling run)."""
        return self._run.infos if self._run is not None else self._infos

    def _patch(self, obj, name: str, value) -> None:
        """Set an instance attribute, remembering what was in the instance dict before."""
        had = name in obj.__dict__
        self._saved.append((obj, name, had, obj.__dict__.get(name)))
        setattr(obj, name, value)

    # ------------------------------------------------------------------ hooks
    def _wrap_predict(self):
        # SmolVLA's select_action skips predict_action_chunk and calls _get_action_chunk
        # (LeRobot 0.4 and 0.7): hook the innermost entry so both call paths are one run each
        name = "_get_action_chunk" if callable(getattr(self.policy, "_get_action_chunk", None)) \
            else "predict_action_chunk"
        original = getattr(self.policy, name)

        def predict_action_chunk(batch, *args, **kwargs):
            if "observation.state" not in batch:
                raise ValueError(f"NUDGE reads the robot's joints from batch['observation.state'], but the "
                                 f"policy's batch has only {sorted(batch)}: give the policy a state input")
            state = batch["observation.state"]
            q_t = self.q_from_state(state[:, -1] if state.ndim == 3 else state)
            refresh = getattr(self.guide.cost.world, "refresh", None)
            if self.refresh_world and callable(refresh):
                refresh()  # pin the newest live map for this chunk's whole sampling run
            # one sampling run per call: its q_t, its decoder warm start, its infos
            self.q_t, self._infos, self._state = q_t, [], None
            self.chunks += 1
            if self.kind == "diffusion":
                self._run = self._scheduler.with_q_t(q_t)
                self.policy.diffusion.noise_scheduler = self._run
            return original(batch, *args, **kwargs)

        self._patch(self.policy, name, predict_action_chunk)

    def _wrap_denoise_step(self):
        model = self.policy.model
        original = model.denoise_step
        K = _flow_num_steps(self.policy.config)

        def denoise_step(*args, **kwargs):
            v = original(*args, **kwargs)
            if self.q_t is None:
                return v
            if "x_t" not in kwargs or "timestep" not in kwargs:
                raise ValueError("NUDGE expects LeRobot to call model.denoise_step(..., x_t=..., timestep=...) by "
                                 f"keyword (LeRobot 0.4 and 0.7 do); got keywords {sorted(kwargs)}")
            x_t, t = kwargs["x_t"], kwargs["timestep"]
            if t.ndim == 2:  # [B, H]: a clamped clean prefix sits at t = 0 (LeRobot 0.7 hard prefix)
                t_b = t.to(v.dtype).unsqueeze(-1)
                t0 = float(t.amax())
            else:
                t_b = t.reshape(-1, 1, 1).to(v.dtype)
                t0 = float(t.reshape(-1)[0])
            k = step_index_of_flow_time(t0, K)
            if t0 <= 0 or not 1 <= k <= K:
                return v
            A0_hat = flow_clean_estimate(x_t, v, t_b)
            A0_tilde, info = self.guide(A0_hat, self.q_t.to(A0_hat.dtype), step=k, num_steps=K, state=self._state)
            self._state = info.state
            self._infos.append(info)
            if A0_tilde is A0_hat:
                return v
            v_new = flow_velocity(x_t, A0_tilde, t_b)
            if t.ndim == 2:  # the prefix keeps LeRobot's velocity (no division by t = 0)
                v_new = torch.where(t_b > 0, v_new, v)
            return v_new

        self._patch(model, "denoise_step", denoise_step)

    def _attach(self) -> "Attachment":
        if self.kind == "diffusion":
            model = self.policy.diffusion
            self._scheduler = GuidedScheduler(model.noise_scheduler, self.guide)
            self._patch(model, "noise_scheduler", self._scheduler)
        else:
            self._wrap_denoise_step()
        self._wrap_predict()
        self._patch(self.policy, "_nudge_attachment", self)
        self.attached = True
        return self

    def detach(self) -> None:
        """Remove every hook: the policy is again exactly the bare policy."""
        if not self.attached:
            return
        for obj, name, had, value in reversed(self._saved):
            if had:
                obj.__dict__[name] = value
            else:
                obj.__dict__.pop(name, None)
        self._saved.clear()
        self.attached = False

    def __enter__(self) -> "Attachment":
        return self

    def __exit__(self, *exc) -> None:
        self.detach()


def _flow_num_steps(config) -> int:
    """``K`` of a flow policy's Euler loop: ``num_inference_steps`` (PI0, PI05) or ``num_steps`` (SmolVLA)."""
    for name in ("num_inference_steps", "num_steps"):
        value = getattr(config, name, None)
        if value is not None:
            return int(value)
    raise ValueError(f"{type(config).__name__} has neither num_inference_steps nor num_steps: NUDGE needs the "
                     f"number of Euler steps K of the policy's flow-matching loop")


def _kind_of(policy) -> str:
    if hasattr(policy, "diffusion") and hasattr(policy.diffusion, "noise_scheduler"):
        return "diffusion"
    if hasattr(policy, "model") and hasattr(policy.model, "denoise_step"):
        return "flow"
    raise ValueError(f"attach supports LeRobot DiffusionPolicy, PI0, PI05 and SmolVLA; {type(policy).__name__} has "
                     f"neither .diffusion.noise_scheduler nor .model.denoise_step")


def attach(policy, guide, *, state_norm: Normalizer | None = None,
           joint_dims: Sequence[int] | None = None,
           q_from_state: Callable[[torch.Tensor], torch.Tensor] | None = None,
           refresh_world: bool = True) -> Attachment:
    """Attach ``guide`` to a LeRobot ``policy``; returns an :class:`Attachment` (also a context manager).

    Args:
        policy: a LeRobot DiffusionPolicy, PI0Policy, PI05Policy or SmolVLAPolicy.
        guide: a :class:`nudge.Guide` whose decoder uses the policy's action normalizer.
        state_norm: normalizer of ``observation.state`` (:func:`state_normalizer`); identity if None.
        joint_dims: indices of the robot's joints in the state vector (default: the first ``n_q``).
        q_from_state: or a function ``state [B, state_dim] (normalized) -> q_t [B, n_q]``.
        refresh_world: call the world's ``refresh()`` (a :class:`nudge.world.service.LiveWorld`) once per
            chunk; False where the caller pins the map itself.

    Raises:
        ValueError: an unsupported policy, or one that is already attached.
    """
    kind = _kind_of(policy)
    if getattr(policy, "_nudge_attachment", None) is not None:
        raise ValueError("this policy already has a guide attached; detach it first")
    n_q = guide.cost.robot.n_q
    dims = list(range(n_q)) if joint_dims is None else [int(i) for i in joint_dims]
    if len(dims) != n_q:
        raise ValueError(f"joint_dims must list {n_q} state indices (robot joints {guide.cost.robot.joint_names}), "
                         f"got {joint_dims!r}")

    def default_q(state: torch.Tensor) -> torch.Tensor:
        raw = state if state_norm is None else state_norm.unnormalize(state[..., : state_norm.dim])
        return raw[..., dims]

    return Attachment(policy, guide, kind, q_from_state or default_q, refresh_world)._attach()
