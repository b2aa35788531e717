"""The benchmark's diffusion policy: a conditional noise predictor over joint-delta chunks.

``SpherePolicy`` predicts ``H = 16`` joint deltas of the Panda (normalized to [-1, 1]
per joint by min-max stats, LeRobot's convention for actions), conditioned on the
current joints and the goal TCP position. It was trained with DDPM (100 steps, LeRobot's
cosine schedule, epsilon prediction, :mod:`nudge.bench.sphere.train`) and is sampled
with DDIM in ``K = 10`` steps through :func:`nudge.samplers.ddim_sample`, so a
:class:`nudge.Guide` plugs in unchanged; the guide's decoder is :meth:`decoder`, a
:class:`~nudge.decoders.JointDelta` with the policy's normalizer.

The denoiser is a residual MLP over the flattened chunk with FiLM conditioning on the
timestep and the observation features (the paper uses Chi et al.'s 1-D conv U-Net; for a
16 x 7 chunk an MLP of similar size learns the task as well and is faster on a CPU).

The trained checkpoint ships with the package (``assets/sphere_policy.safetensors``);
:func:`load_pretrained` loads it.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import torch
from torch import nn

from nudge.decoders import JointDelta, Normalizer
from nudge.samplers import DiffusionSchedule, ddim_sample

from ..report import require_safetensors
from .demos import _task_dict, task_from_dict
from .task import SphereTask

__all__ = ["ChunkDenoiser", "SpherePolicy", "load_pretrained", "PRETRAINED"]

PRETRAINED = "sphere_policy.safetensors"


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``[B, dim]`` of integer timesteps ``t [B]``."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    ang = t.float()[:, None] * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class _Block(nn.Module):
    def __init__(self, hidden: int, emb: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(hidden)
        self.fc1 = nn.Linear(hidden, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.film = nn.Linear(emb, 2 * hidden)

    def forward(self, h: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(e).chunk(2, dim=-1)
        z = self.fc1(self.norm(h)) * (1 + scale) + shift
        return h + self.fc2(nn.functional.silu(z))


class ChunkDenoiser(nn.Module):
    """``eps = net(x [B, H, d], t [B], cond [B, c]) -> [B, H, d]`` (a residual FiLM MLP)."""

    def __init__(self, horizon: int = 16, action_dim: int = 7, cond_dim: int = 16, hidden: int = 512,
                 depth: int = 4, emb: int = 256) -> None:
        super().__init__()
        self.config = dict(horizon=horizon, action_dim=action_dim, cond_dim=cond_dim, hidden=hidden, depth=depth, emb=emb)
        self.emb_dim = emb
        self.cond_mlp = nn.Sequential(nn.Linear(cond_dim + emb, emb), nn.SiLU(), nn.Linear(emb, emb), nn.SiLU())
        self.inp = nn.Linear(horizon * action_dim, hidden)
        self.blocks = nn.ModuleList(_Block(hidden, emb) for _ in range(depth))
        self.out_norm = nn.LayerNorm(hidden)
        self.out = nn.Linear(hidden, horizon * action_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        e = self.cond_mlp(torch.cat([cond, timestep_embedding(t, self.emb_dim)], dim=-1))
        h = self.inp(x.flatten(1))
        for blk in self.blocks:
            h = blk(h, e)
        return self.out(self.out_norm(h)).view_as(x)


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
        require_safetensors()
        from safetensors.torch import save_file

        tensors = {f"net.{k}": v.contiguous() for k, v in self.net.state_dict().items()}
        tensors["action_min"], tensors["action_max"] = self.action_min, self.action_max
        meta = {"net": json.dumps(self.net.config), "task": json.dumps(_task_dict(self.task)),
                "extra": json.dumps(extra or {})}
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        save_file(tensors, str(path), metadata=meta)

    @classmethod
    def load(cls, path: str | Path, robot=None) -> "SpherePolicy":
        require_safetensors()
        from safetensors import safe_open

        import nudge

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no policy checkpoint at {path}; train one with `nudge bench sphere-train`")
        try:
            with safe_open(str(path), "pt") as f:
                meta = f.metadata()
                tensors = {k: f.get_tensor(k) for k in f.keys()}
            net_cfg, task_cfg = json.loads(meta["net"]), json.loads(meta["task"])
        except Exception as exc:  # safetensors' own error types, missing metadata, bad JSON
            raise ValueError(f"{path} is not a sphere-policy checkpoint (a safetensors file written by "
                             f"`nudge bench sphere-train`): {type(exc).__name__}: {exc}") from exc
        net = ChunkDenoiser(**net_cfg)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        net.eval()
        robot = robot if robot is not None else nudge.load_robot("panda")
        pol = cls(robot, net, tensors["action_min"], tensors["action_max"], task_from_dict(task_cfg))
        pol.info = json.loads(meta.get("extra", "{}"))
        return pol.eval()


def pretrained_path() -> Path:
    return Path(str(resources.files("nudge.bench.sphere") / "assets" / PRETRAINED))


def load_pretrained(robot=None) -> SpherePolicy:
    """The shipped checkpoint (trained on the 21,760 demonstrations; see docs/sphere.md)."""
    return SpherePolicy.load(pretrained_path(), robot)
