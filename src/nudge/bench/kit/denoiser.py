"""The chunk denoiser every benchmark policy uses: a residual MLP over the flattened chunk.

``ChunkDenoiser(x [B, H, d], t [B], cond [B, c]) -> [B, H, d]``: the chunk is flattened,
projected to ``hidden`` features and passed through ``depth`` residual blocks
(:class:`FiLMBlock`), each modulated (FiLM: a scale and a shift per feature) by one
embedding of the timestep (:func:`timestep_embedding`) and the observation features. The
output layer starts at zero, so an untrained net predicts zeros. What the output means is
the policy's: the sphere policy trains it as a DDPM noise predictor (``t`` the integer
timestep), the LIBERO policy as a flow-matching velocity (``t = 1000 * flow time``).

The paper's policies use Chi et al.'s 1-D conv U-Net; for chunks this small (16 x 7,
10 x 7) an MLP of similar size learns the tasks as well and is faster on a CPU.

The parameter names (``cond_mlp``, ``inp``, ``blocks.<i>.{norm,fc1,fc2,film}``,
``out_norm``, ``out``) are what the shipped checkpoints store: renaming one breaks them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["ChunkDenoiser", "FiLMBlock", "timestep_embedding"]


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``[B, dim]`` of timesteps ``t [B]`` (integers or reals)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    ang = t.float()[:, None] * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class FiLMBlock(nn.Module):
    """``h [B, hidden] -> h + fc2(silu(fc1(norm(h)) * (1 + scale) + shift))``, ``(scale, shift) = film(e [B, emb])``."""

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
    """``net(x [B, H, d], t [B], cond [B, c]) -> [B, H, d]`` (a residual FiLM MLP, module doc).

    Args:
        horizon, action_dim: the chunk's shape ``H x d``.
        cond_dim: the observation features ``c``.
        hidden, depth: width and number of :class:`FiLMBlock`.
        emb: the timestep and condition embedding width.

    ``config`` holds these arguments (what a checkpoint stores to rebuild the net).
    """

    def __init__(self, horizon: int = 16, action_dim: int = 7, cond_dim: int = 16, hidden: int = 512,
                 depth: int = 4, emb: int = 256) -> None:
        super().__init__()
        self.config = dict(horizon=horizon, action_dim=action_dim, cond_dim=cond_dim, hidden=hidden, depth=depth, emb=emb)
        self.emb_dim = emb
        self.cond_mlp = nn.Sequential(nn.Linear(cond_dim + emb, emb), nn.SiLU(), nn.Linear(emb, emb), nn.SiLU())
        self.inp = nn.Linear(horizon * action_dim, hidden)
        self.blocks = nn.ModuleList(FiLMBlock(hidden, emb) for _ in range(depth))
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
