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
100-step cosine schedule, timesteps uniform. AdamW with linear warm-up and cosine decay,
an EMA of the weights (what is saved), a fixed seed.

    nudge bench sphere-train --demos data/sphere_demos.npz --out data/sphere_policy.safetensors

writes the checkpoint, ``<out>.log.jsonl`` (smoothed loss every 100 steps) and ``<out>.loss.png``.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from ..report import plot_loss
from .demos import Demos
from .policy import ChunkDenoiser, SpherePolicy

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


def _lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, p)))


def train(robot, demos: Demos, out: str | Path, cfg: TrainConfig = TrainConfig(), progress: bool = True) -> SpherePolicy:
    """Train, saving the EMA policy to ``out`` every ``save_every`` steps and at the end."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    H = demos.task.horizon
    q, p_goal, dq = build_dataset(demos, H, cfg.hold)
    margin = 3 * cfg.state_noise / min(cfg.recover_steps, H)   # min-max stats cover the corrective deltas
    a_min, a_max = dq.amin(dim=(0, 1)) - margin, dq.amax(dim=(0, 1)) + margin
    net = ChunkDenoiser(horizon=H, action_dim=7, cond_dim=16, hidden=cfg.hidden, depth=cfg.depth)
    policy = SpherePolicy(robot, net, a_min, a_max, demos.task)
    lo, hi = robot.lower_limits.float(), robot.upper_limits.float()
    norm = policy.normalizer
    ema = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    abar = policy.schedule.alphas_cumprod
    T = abar.shape[0]
    gen = torch.Generator().manual_seed(cfg.seed)
    log_path = out.with_suffix(".log.jsonl")
    log = open(log_path, "w")
    info = {"config": asdict(cfg), "num_demos": len(demos), "num_states": len(q), "demo_seed": demos.seed}
    log.write(json.dumps({"info": info}) + "\n")
    t0, run = time.time(), 0.0
    log_every = max(1, min(100, cfg.steps // 20))
    bar = tqdm(range(cfg.steps), desc="train", disable=not progress, mininterval=5)
    for step in bar:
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
        loss = torch.nn.functional.mse_loss(net(xt, tt, cond), eps)
        for g in opt.param_groups:
            g["lr"] = _lr(step, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        with torch.no_grad():
            d = min(cfg.ema, (1 + step) / (10 + step))
            for pe, pn in zip(ema.parameters(), net.parameters()):
                pe.mul_(d).add_(pn.detach(), alpha=1 - d)
        lv = float(loss.detach())
        run = 0.98 * run + 0.02 * lv if step else lv
        if (step + 1) % log_every == 0:
            log.write(json.dumps({"step": step + 1, "loss": run, "lr": _lr(step, cfg), "time_s": time.time() - t0}) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{run:.4f}")
        if (step + 1) % cfg.save_every == 0 or step + 1 == cfg.steps:
            _save(policy, ema, out, dict(info, steps_done=step + 1, train_time_s=time.time() - t0))
    log.close()
    plot_loss(log_path, out.with_suffix(".loss.png"), "epsilon MSE (smoothed)",
              "Sphere-manifold policy: DDPM training loss")
    policy.net.load_state_dict(ema.state_dict())
    return policy.eval()


def _save(policy: SpherePolicy, ema: ChunkDenoiser, out: Path, info: dict) -> None:
    snap = SpherePolicy(policy.robot, ema, policy.action_min, policy.action_max, policy.task)
    snap.save(out, extra=info)
