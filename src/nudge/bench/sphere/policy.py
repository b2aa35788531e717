"""The benchmark's diffusion policy: a conditional noise predictor over joint-delta chunks.

``SpherePolicy`` predicts ``H = 16`` joint deltas of the Panda (normalized to [-1, 1]
per joint by min-max stats, LeRobot's convention for actions), conditioned on the
current joints and the goal TCP position. It was trained with DDPM (100 steps, LeRobot's
cosine schedule, epsilon prediction, :mod:`nudge.bench.sphere.train`) and is sampled
with DDIM in ``K = 10`` steps through :func:`nudge.samplers.ddim_sample`, so a
:class:`nudge.Guide` plugs in unchanged; the guide's decoder is :meth:`decoder`, a
:class:`~nudge.decoders.JointDelta` with the policy's normalizer.

The denoiser is the kit's residual FiLM MLP over the flattened chunk
(:class:`nudge.bench.kit.denoiser.ChunkDenoiser`), conditioned on the timestep and the
observation features.

The trained checkpoint ships with the package (``assets/sphere_policy.safetensors``, the
kit's layout, :mod:`nudge.bench.kit.checkpoint`, with the task as metadata);
:func:`load_pretrained` loads it.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import torch
from torch import nn

from nudge.decoders import JointDelta, Normalizer
from nudge.samplers import DiffusionSchedule, ddim_sample

from ..kit.checkpoint import load_checkpoint, save_checkpoint
from ..kit.denoiser import ChunkDenoiser
from .demos import _task_dict, task_from_dict
from .task import SphereTask

__all__ = ["SpherePolicy", "load_pretrained", "PRETRAINED"]

PRETRAINED = "sphere_policy.safetensors"


class SpherePolicy(nn.Module):
    """The benchmark policy: denoiser + action normalizer + schedule + the task it was trained for.

    Args:
        robot: the Panda (:func:`nudge.load_robot`).
        net: the :class:`ChunkDenoiser`.
        action_min, action_max: ``[7]`` min-max stats of the joint deltas (radians).
        task: the :class:`SphereTask`.
    """

    def __init__(self, robot, net: ChunkDenoiser, action_min, action_max, task: SphereTask = SphereTask()) -> None:
        super().__init__()
        self.robot, self.net, self.task = robot, net, task
        self.register_buffer("action_min", torch.as_tensor(action_min, dtype=torch.float32).clone())
        self.register_buffer("action_max", torch.as_tensor(action_max, dtype=torch.float32).clone())
        self.schedule = DiffusionSchedule.from_betas(100, beta_schedule="squaredcos_cap_v2", clip_sample=True)
        lo, hi = robot.lower_limits.float(), robot.upper_limits.float()
        self.register_buffer("q_mid", (lo + hi) / 2)
        self.register_buffer("q_half", (hi - lo) / 2)
        self.register_buffer("center", task.center_t().float())
        self.normalizer = Normalizer.from_stats({"min": self.action_min.tolist(), "max": self.action_max.tolist()},
                                                "min_max")
        self._decoder = JointDelta(robot, normalizer=self.normalizer)

    def decoder(self) -> JointDelta:
        """The guide's action decoder: normalized deltas -> joints ``q_t + cumsum`` (built once)."""
        return self._decoder

    def features(self, q: torch.Tensor, p_goal: torch.Tensor) -> torch.Tensor:
        """Observation features ``[B, 16]``: joints scaled by their limits, TCP, goal and goal - TCP (sphere units)."""
        q = q.float()
        p = self.robot.ee_pose(q)[..., :3, 3]
        r = self.task.radius
        p_n, g_n = (p - self.center) / r, (p_goal.float() - self.center) / r
        return torch.cat([(q - self.q_mid) / self.q_half, p_n, g_n, g_n - p_n], dim=-1)

    def denoiser(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.net(x, t, cond)

    @torch.no_grad()
    def sample(self, q: torch.Tensor, p_goal: torch.Tensor, guide=None, generator: torch.Generator | None = None,
               noise: torch.Tensor | None = None, return_trace: bool = False):
        """One DDIM (K = 10) chunk per row: normalized deltas ``[B, H, 7]`` (and the trace when asked).

        Args:
            q: ``[B, 7]`` current joints; p_goal: ``[B, 3]`` goal TCP positions.
            guide: a :class:`nudge.Guide` built with :meth:`decoder`, or None.
            generator, noise: the initial noise (``noise [B, H, 7]`` wins).
        """
        cond = self.features(q, p_goal)
        H = self.net.config["horizon"]
        return ddim_sample(self.denoiser, cond, q_t=q.float(), guide=guide, num_steps=10, schedule=self.schedule,
                           shape=(q.shape[0], H, self.robot.n_q), noise=noise, generator=generator,
                           return_trace=return_trace)

    def deltas(self, A: torch.Tensor) -> torch.Tensor:
        """Normalized chunk ``[B, H, 7]`` -> joint deltas (radians)."""
        return self.normalizer.unnormalize(A)

    # -- checkpoint ----------------------------------------------------------------------
    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """The checkpoint (:mod:`nudge.bench.kit.checkpoint`): the denoiser, the action stats, the task."""
        save_checkpoint(path, self.net, {"action_min": self.action_min, "action_max": self.action_max},
                        {"task": json.dumps(_task_dict(self.task))}, extra)

    @classmethod
    def load(cls, path: str | Path, robot=None) -> "SpherePolicy":
        import nudge

        ck = load_checkpoint(path, "sphere-policy", "nudge bench sphere-train", ("action_min", "action_max", "task"))
        robot = robot if robot is not None else nudge.load_robot("panda")
        pol = cls(robot, ck.net, ck.tensors["action_min"], ck.tensors["action_max"],
                  task_from_dict(json.loads(ck.metadata["task"])))
        pol.info = ck.info
        return pol.eval()


def pretrained_path() -> Path:
    return Path(str(resources.files("nudge.bench.sphere") / "assets" / PRETRAINED))


def load_pretrained(robot=None) -> SpherePolicy:
    """The shipped checkpoint (trained on the 21,760 demonstrations; see docs/sphere.md)."""
    return SpherePolicy.load(pretrained_path(), robot)
