"""The LIBERO-Object policy: flow matching over chunks of OSC EEF deltas, from a low-dimensional state.

:class:`LiberoPolicy` predicts chunks of ``H = 10`` actions ``[dx, dy, dz, rx, ry, rz,
gripper]`` in LIBERO's own units (OSC_POSE deltas in [-1, 1]: x0.05 m and x0.5 rad in the
world frame, gripper -1 open / +1 close), normalized per dimension by min-max statistics
of the demonstrations (LeRobot's convention; the stats are stored in the checkpoint).
It is a flow-matching model in the pi0 convention (SPEC section 2):
``x_t = t * noise + (1 - t) * A0``, velocity ``v = noise - A0``, sampled with
:func:`nudge.samplers.flow_sample` in ``K = 10`` Euler steps from ``t = 1`` (noise) to
``t = 0``, so a :class:`nudge.Guide` plugs in unchanged.

**Observation** (:func:`state_vector`, ``[..., 27]``): the grip site's position (world
frame) and orientation (the first two columns of its rotation matrix), the two finger
joints, the target's and the basket's positions relative to the grip site, and a one-hot
of the task; standardized by mean/std statistics stored with the model. It is a
low-dimensional state policy on purpose: guidance never reads the policy's inputs (it
sees only the clean chunk estimate, the decoder and the ESDF), so the obstacle avoidance
measured with it is what a camera policy would get from the same guide. The policy
itself never sees an obstacle: it was trained on obstacle-free demonstrations.

**Denoiser**: the kit's residual FiLM MLP over the flattened chunk
(:class:`nudge.bench.kit.denoiser.ChunkDenoiser`), fed the flow time as ``1000 t``; the
checkpoint is the kit's layout (:mod:`nudge.bench.kit.checkpoint`).

**The guide's decoder** (:meth:`LiberoPolicy.decoder`): :class:`nudge.decoders.EEFDelta`
on :func:`~nudge.bench.libero.robot.libero_robot` (end effector = robosuite's grip site),
base-frame deltas (LIBERO-Object's base is a translation of the world frame),
``action_dim=7`` with the gripper passed through, the policy's normalizer, and an
``action_scale`` per arm dim: the nominal ``(0.05,) * 3 + (0.5,) * 3`` (the default of
:meth:`LiberoPolicy.decoder`) or :data:`FITTED_SCALE`, the displacement actually produced
per unit action and step (the controller reaches about a quarter of the nominal 5 cm per
step; the closed-loop benchmark uses the fit).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from nudge.decoders import EEFDelta, Normalizer
from nudge.samplers import flow_sample

from ..kit.checkpoint import load_checkpoint, save_checkpoint
from ..kit.denoiser import ChunkDenoiser
from .env import FITTED_SCALE, NOMINAL_SCALE  # the task's action scales (torch-free)

__all__ = ["LiberoPolicy", "state_vector", "STATE_DIM", "HORIZON", "ACTION_DIM", "NUM_STEPS", "NOMINAL_SCALE", "FITTED_SCALE",
           "PRETRAINED", "SHIPPED", "pretrained_path", "load_pretrained", "policy_path", "load_policy"]

HORIZON = 10
ACTION_DIM = 7
NUM_STEPS = 10
N_TASKS = 10
STATE_DIM = 3 + 6 + 2 + 3 + 3 + N_TASKS
PRETRAINED = "libero_policy.safetensors"
#: the shipped checkpoints by short name (``--policy NAME``; each has a provenance README in assets/):
#: ``default`` the benchmark's (150 plain scripted demos), ``dart`` trained on DART-style demos
SHIPPED = {"default": PRETRAINED, "dart": "libero_policy_dart.safetensors"}
MIN_ACTION_RANGE = 0.05  # a min-max range below this (a nearly constant dim) is widened to it
T_EMBED = 1000.0  # flow time t in [0, 1] -> the denoiser's sinusoidal embedding input
CONVENTION = "flow pi0: x_t = t noise + (1 - t) A0, K = 10"  # stored with the checkpoint
_STATS = ("action_min", "action_max", "state_mean", "state_std")  # the checkpoint's tensors, the constructor's order


def _rot6d_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """robosuite's ``xyzw`` quaternions ``[..., 4]`` -> the first two rotation columns ``[..., 6]``."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    c0 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], axis=-1)
    c1 = np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], axis=-1)
    return np.concatenate([c0, c1], axis=-1)


def state_vector(obs: Mapping[str, np.ndarray], target: str, basket: str, task: int | np.ndarray) -> np.ndarray:
    """The policy's observation ``[..., 27]`` float32 from LIBERO's observation dict (module doc).

    Args:
        obs: LIBERO's keys ``robot0_eef_pos [..., 3]``, ``robot0_eef_quat [..., 4]`` (xyzw),
            ``robot0_gripper_qpos [..., 2]``, ``<target>_pos [..., 3]``, ``<basket>_pos [..., 3]``
            (one step, or stacked over steps as in a demonstration).
        target, basket: the task's object names (``LiberoTask.target``, ``.basket``).
        task: the task index 0-9 (a scalar, or ``[...]``).
    """
    eef = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
    lead = eef.shape[:-1]
    rot = _rot6d_from_quat_xyzw(np.asarray(obs["robot0_eef_quat"], dtype=np.float64))
    grip = np.asarray(obs["robot0_gripper_qpos"], dtype=np.float64)
    tgt = np.asarray(obs[f"{target}_pos"], dtype=np.float64) - eef
    bsk = np.asarray(obs[f"{basket}_pos"], dtype=np.float64) - eef
    onehot = np.zeros(lead + (N_TASKS,))
    idx = np.broadcast_to(np.asarray(task, dtype=np.int64), lead)
    if idx.size and not ((idx >= 0) & (idx < N_TASKS)).all():
        raise ValueError(f"task index must be in 0..{N_TASKS - 1}, got {np.unique(idx).tolist()}")
    np.put_along_axis(onehot, idx[..., None], 1.0, axis=-1)
    return np.concatenate([eef, rot, grip, tgt, bsk, onehot], axis=-1).astype(np.float32)


def action_normalizer(action_min, action_max) -> Normalizer:
    """Min-max normalizer of the 7 action dims (stats as LeRobot stores them)."""
    return Normalizer.from_stats({"min": list(map(float, action_min)), "max": list(map(float, action_max))}, "min_max")


def action_stats(actions: torch.Tensor, margin: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
    """``[N, 7]`` demonstration actions -> ``(min, max)``: widened by ``margin`` of the range,
    every range at least :data:`MIN_ACTION_RANGE`, and never past LIBERO's [-1, 1]."""
    lo, hi = actions.amin(0).double(), actions.amax(0).double()
    pad = margin * (hi - lo)
    lo, hi = lo - pad, hi + pad
    short = (hi - lo) < MIN_ACTION_RANGE
    mid = (hi + lo) / 2
    lo = torch.where(short, mid - MIN_ACTION_RANGE / 2, lo).clamp(min=-1.0)
    hi = torch.where(short, mid + MIN_ACTION_RANGE / 2, hi).clamp(max=1.0)
    return lo.float(), hi.float()


def state_stats(states: torch.Tensor, min_std: float = 1e-2) -> tuple[torch.Tensor, torch.Tensor]:
    """``[N, 27]`` -> ``(mean, std)`` with ``std >= min_std`` (the one-hot dims stay finite)."""
    return states.mean(0).float(), states.std(0).clamp(min=min_std).float()


class LiberoPolicy(nn.Module):
    """Denoiser + state and action statistics (module doc).

    Args:
        net: a :class:`~nudge.bench.kit.denoiser.ChunkDenoiser` with ``horizon = 10``,
            ``action_dim = 7``, ``cond_dim = 27``.
        action_min, action_max: ``[7]`` min-max stats of the actions (LIBERO units).
        state_mean, state_std: ``[27]`` standardization of :func:`state_vector`.
    """

    def __init__(self, net: ChunkDenoiser, action_min, action_max, state_mean, state_std) -> None:
        super().__init__()
        cfg = net.config
        if (cfg["horizon"], cfg["action_dim"], cfg["cond_dim"]) != (HORIZON, ACTION_DIM, STATE_DIM):
            raise ValueError(f"the denoiser must take chunks [B, {HORIZON}, {ACTION_DIM}] and a [{STATE_DIM}] state, "
                             f"got horizon {cfg['horizon']}, action_dim {cfg['action_dim']}, cond_dim {cfg['cond_dim']}")
        self.net = net
        for name, v, n in (("action_min", action_min, ACTION_DIM), ("action_max", action_max, ACTION_DIM),
                           ("state_mean", state_mean, STATE_DIM), ("state_std", state_std, STATE_DIM)):
            t = torch.as_tensor(v, dtype=torch.float32).clone().reshape(-1)
            if t.shape != (n,) or not torch.isfinite(t).all():
                raise ValueError(f"{name} must be {n} finite numbers, got shape {tuple(t.shape)}")
            self.register_buffer(name, t)
        self.normalizer = action_normalizer(self.action_min.tolist(), self.action_max.tolist())
        self.info: dict = {}

    # ------------------------------------------------------------------ the model
    def features(self, state: torch.Tensor) -> torch.Tensor:
        """``[B, 27]`` :func:`state_vector` rows -> the denoiser's standardized condition."""
        return (state.float() - self.state_mean) / self.state_std

    def denoiser(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``velocity = noise - A0`` for ``x [B, H, 7]`` at flow time ``t [B]`` in [0, 1]."""
        return self.net(x, t * T_EMBED, cond)

    @torch.no_grad()
    def sample(self, obs, noise: torch.Tensor | None = None, guide=None, q_t: torch.Tensor | None = None,
               generator: torch.Generator | None = None, return_trace: bool = False):
        """One chunk per row, in normalized coordinates ``[B, 10, 7]`` (and the trace when asked).

        Args:
            obs: ``[B, 27]`` (or ``[27]``) :func:`state_vector` rows.
            noise: ``[B, 10, 7]`` the initial sample at ``t = 1`` (else drawn from ``generator``).
            guide: a :class:`nudge.Guide` built on :meth:`decoder`, or None (unguided).
            q_t: ``[B, 7]`` the arm's current joints (what the guide's decoder starts from;
                needed with a guide, unused without).
        """
        s = torch.as_tensor(np.asarray(obs) if not isinstance(obs, torch.Tensor) else obs, dtype=torch.float32)
        if s.ndim == 1:
            s = s[None]
        if s.ndim != 2 or s.shape[-1] != STATE_DIM:
            raise ValueError(f"obs must be [B, {STATE_DIM}] state vectors (state_vector), got {tuple(s.shape)}")
        if guide is not None and q_t is None:
            raise ValueError("a guide needs q_t [B, 7], the arm's current joints")
        q = None if q_t is None else torch.as_tensor(q_t, dtype=torch.float32).reshape(s.shape[0], -1)
        return flow_sample(self.denoiser, self.features(s), q_t=q, guide=guide, num_steps=NUM_STEPS,
                           shape=(s.shape[0], HORIZON, ACTION_DIM), noise=noise, generator=generator,
                           return_trace=return_trace)

    def actions(self, A: torch.Tensor) -> torch.Tensor:
        """Normalized chunk ``[..., 10, 7]`` -> LIBERO actions, clipped to [-1, 1]."""
        return self.normalizer.unnormalize(A).clamp(-1.0, 1.0)

    def decoder(self, robot=None, action_scale: Sequence[float] = NOMINAL_SCALE, **kw) -> EEFDelta:
        """The guide's decoder (module doc): ``EEFDelta(robot, action_dim=7, arm_dims=range(6),
        action_scale=..., normalizer=<this policy's>)``; ``robot`` defaults to
        :func:`~nudge.bench.libero.robot.libero_robot`."""
        if robot is None:
            from .robot import libero_robot

            robot = libero_robot()
        return EEFDelta(robot, action_dim=ACTION_DIM, arm_dims=range(6), normalizer=self.normalizer,
                        action_scale=tuple(float(s) for s in action_scale), **kw)

    # ------------------------------------------------------------------ checkpoint
    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """The checkpoint (:mod:`nudge.bench.kit.checkpoint`): the denoiser's weights, the four stats,
        the convention, and ``extra`` (the training info)."""
        save_checkpoint(path, self.net, {k: getattr(self, k) for k in _STATS}, {"convention": CONVENTION}, extra)

    @classmethod
    def load(cls, path: str | Path) -> "LiberoPolicy":
        ck = load_checkpoint(path, "LIBERO-policy", "nudge bench libero-train", _STATS)
        pol = cls(ck.net, *(ck.tensors[k] for k in _STATS))
        pol.info = ck.info
        return pol.eval()


def pretrained_path() -> Path:
    return Path(str(resources.files("nudge.bench.libero") / "assets" / PRETRAINED))


def load_pretrained() -> LiberoPolicy:
    """The shipped checkpoint (``assets/libero_policy.safetensors``; its README says how it was made)."""
    return LiberoPolicy.load(pretrained_path())


def policy_path(policy: str | Path | None = None) -> Path:
    """A checkpoint's path from a short name of :data:`SHIPPED` (``None``: ``default``) or a
    file path. Raises ``FileNotFoundError`` naming it (and the short names) when missing."""
    name = "default" if policy is None else str(policy)
    path = (Path(str(resources.files("nudge.bench.libero") / "assets" / SHIPPED[name])) if name in SHIPPED
            else Path(name))
    if not path.is_file():
        raise FileNotFoundError(f"--policy {name!r}: no checkpoint at {path} (give a file or one of the shipped "
                                f"policies: {', '.join(SHIPPED)}; train one with `nudge bench libero-train`)")
    return path


def load_policy(policy: str | Path | None = None) -> LiberoPolicy:
    """:meth:`LiberoPolicy.load` of :func:`policy_path` ``(policy)``."""
    return LiberoPolicy.load(policy_path(policy))
