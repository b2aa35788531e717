"""DDPM training of the benchmark policy on the demonstrations.

Each training sample is one state of one demonstration path (its start, every moving
step, and ``hold`` steps at the goal so the policy learns to stop) with the next
``H = 16`` joint deltas (deltas past the goal are zero).

State-noise augmentation (DART-style): in ``noise_frac`` of the samples the state is
perturbed, ``q' = q + e`` with ``e ~ N(0, state_noise^2)`` per joint, and the target is
the demonstration's chunk re-planned from ``q'``: the offset ``e`` is taken back in equal
parts over the first ``recover_steps`` deltas, so the chunk rejoins the demonstrated path
(``q'_{t+i} = q_{t+i} + e (1 - i/R)_+``). Without it the policy has never seen a state
off its demonstrations and drifts away from the sphere after any disturbance (a nudge,
a clipped joint); with it, it steers back. The min-max action stats are widened by
``3 state_noise / recover_steps`` to cover the corrective deltas. Loss: epsilon MSE under the
100-step cosine schedule, timesteps uniform. The loop is the kit's
(:func:`nudge.bench.kit.training.fit`: AdamW with linear warm-up and cosine decay, an EMA
of the weights (what is saved), the smoothed loss log, snapshots), with a fixed seed.

    nudge bench sphere-train --demos data/sphere_demos.npz --out data/sphere_policy.safetensors

writes the checkpoint, ``<out>.log.jsonl`` (smoothed loss every 100 steps) and ``<out>.loss.png``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..kit.denoiser import ChunkDenoiser
from ..kit.training import Schedule, fit, prepare
from .demos import Demos
from .policy import SpherePolicy

__all__ = ["TrainConfig", "build_dataset", "recovery_chunk", "train"]


@dataclass
class TrainConfig:
    steps: int = 30_000
    batch: int = 512
    lr: float = 3e-4
    weight_decay: float = 1e-6
    warmup: int = 500
    ema: float = 0.999
    hold: int = 8
    hidden: int = 512
    depth: int = 4
    seed: int = 0
    threads: int = 2
    save_every: int = 2_000
    state_noise: float = 0.05
    noise_frac: float = 0.5
    recover_steps: int = 8


def build_dataset(demos: Demos, horizon: int, hold: int):
    """All training states: ``q [M, 7]``, ``p_goal [M, 3]``, ``deltas [M, H, 7]`` (float32)."""
    n = torch.as_tensor(demos.offsets[1:] - demos.offsets[:-1] - 1)          # moving steps per path
    N, L = len(demos), int(n.max()) + 1 + horizon + hold
    q_all = torch.as_tensor(demos.q)
    idx = torch.arange(L)[None, :].clamp(max=n[:, None]) + torch.as_tensor(demos.offsets[:-1])[:, None]
    Q = q_all[idx]                                                         # [N, L, 7], held at the goal
    t_count = n + 1 + hold                                                 # states per path
    path = torch.repeat_interleave(torch.arange(N), t_count)
    t = torch.cat([torch.arange(int(c)) for c in t_count])
    win = t[:, None] + torch.arange(horizon + 1)[None]
    seq = Q[path[:, None], win]                                            # [M, H+1, 7]
    return seq[:, 0].contiguous(), torch.as_tensor(demos.p_goal)[path], (seq[:, 1:] - seq[:, :-1]).contiguous()


def recovery_chunk(dq: torch.Tensor, offset: torch.Tensor, recover_steps: int) -> torch.Tensor:
    """The demonstration chunk re-planned from a perturbed state.

    Args:
        dq: ``[B, H, n]`` the demonstration's deltas from ``q_t``.
        offset: ``[B, n]`` the perturbation, ``q' = q_t + offset``.
        recover_steps: ``R``, the deltas over which the offset is taken back.

    Returns:
        ``[B, H, n]`` deltas from ``q'`` with ``q' + cumsum_i = q_{t+i} + offset (1 - i/R)_+``:
        the first ``R`` deltas each take back ``offset / R``, the rest are the demonstration's.
    """
    H = dq.shape[-2]
    R = min(int(recover_steps), H)
    ramp = torch.zeros(H, dtype=dq.dtype, device=dq.device)
    ramp[:R] = 1.0 / R
    return dq - offset[..., None, :] * ramp[:, None]


def train(robot, demos: Demos, out: str | Path, cfg: TrainConfig = TrainConfig(), progress: bool = True) -> SpherePolicy:
    """Train, saving the EMA policy to ``out`` every ``save_every`` steps and at the end."""
    out, gen = prepare(out, cfg.seed, cfg.threads)
    H = demos.task.horizon
    q, p_goal, dq = build_dataset(demos, H, cfg.hold)
    margin = 3 * cfg.state_noise / min(cfg.recover_steps, H)   # min-max stats cover the corrective deltas
    a_min, a_max = dq.amin(dim=(0, 1)) - margin, dq.amax(dim=(0, 1)) + margin
    net = ChunkDenoiser(horizon=H, action_dim=7, cond_dim=16, hidden=cfg.hidden, depth=cfg.depth)
    policy = SpherePolicy(robot, net, a_min, a_max, demos.task)
    lo, hi = robot.lower_limits.float(), robot.upper_limits.float()
    norm = policy.normalizer
    abar = policy.schedule.alphas_cumprod
    T = abar.shape[0]

    def loss_fn() -> torch.Tensor:
        i = torch.randint(0, len(q), (cfg.batch,), generator=gen)
        tt = torch.randint(0, T, (cfg.batch,), generator=gen)
        eps = torch.randn(cfg.batch, H, 7, generator=gen)
        # state-noise augmentation: a perturbed state, and the demo chunk that takes the offset back
        on = (torch.rand(cfg.batch, generator=gen) < cfg.noise_frac).float()[:, None]
        qb = q[i]
        qp = torch.minimum(torch.maximum(qb + on * cfg.state_noise * torch.randn(cfg.batch, 7, generator=gen), lo), hi)
        with torch.no_grad():
            x0 = norm.normalize(recovery_chunk(dq[i], qp - qb, cfg.recover_steps)).clamp(-1, 1)
            cond = policy.features(qp, p_goal[i])
        a = abar[tt][:, None, None]
        xt = a.sqrt() * x0 + (1 - a).sqrt() * eps
        return torch.nn.functional.mse_loss(net(xt, tt, cond), eps)

    def save(weights: ChunkDenoiser, info: dict) -> None:
        SpherePolicy(robot, weights, policy.action_min, policy.action_max, policy.task).save(out, extra=info)

    info = {"config": asdict(cfg), "num_demos": len(demos), "num_states": len(q), "demo_seed": demos.seed}
    ema = fit(net, loss_fn, Schedule.of(cfg), out, info, save, desc="train", progress=progress,
              plot=("epsilon MSE (smoothed)", "Sphere-manifold policy: DDPM training loss"))
    policy.net.load_state_dict(ema.state_dict())
    policy.info = info
    return policy.eval()
