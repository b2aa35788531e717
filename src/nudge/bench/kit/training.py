"""The one training loop of the benchmark policies.

A task supplies its network, a ``loss_fn`` that draws the next batch (from its own seeded
generator) and returns the scalar loss, and ``save`` that writes a checkpoint of given
weights; :func:`fit` does the rest, the same way for every task:

* AdamW (``lr``, ``weight_decay``), the gradient norm clipped to ``grad_clip``;
* the learning rate of :meth:`Schedule.lr_at`: a linear warm-up over ``warmup`` steps to
  ``lr``, then a cosine decay to 0 at ``steps``;
* an exponential moving average of the weights (:class:`EMA`, decay
  ``min(ema, (1 + step) / (10 + step))``): what is saved and returned;
* ``<out>.log.jsonl``: a first line ``{"info": ...}``, then the smoothed loss
  (``0.98 * previous + 0.02 * loss``) every ``min(100, steps // 20)`` steps, with the
  learning rate and the elapsed time; ``<out>.loss.png`` of it at the end;
* a snapshot (``save(ema_weights, info)``) every ``save_every`` steps and at the end,
  ``info`` updated with ``steps_done``, ``train_time_s`` and ``final_loss``.

Start a run with :func:`prepare` (seeds torch's global generator, sets the thread count,
makes the output folder) *before* building the network, so its initial weights are the
seed's.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from torch import nn
from tqdm import tqdm

from .report import plot_loss

__all__ = ["Schedule", "EMA", "prepare", "fit"]


@dataclass(frozen=True)
class Schedule:
    """The optimizer settings every task's ``TrainConfig`` carries (:meth:`of` reads them)."""

    steps: int
    lr: float
    warmup: int
    weight_decay: float
    ema: float
    save_every: int
    grad_clip: float = 1.0

    def __post_init__(self) -> None:
        for name in ("steps", "save_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.warmup < 0 or not self.lr > 0:
            raise ValueError(f"need warmup >= 0 and lr > 0, got warmup {self.warmup}, lr {self.lr}")
        if not 0.0 <= self.ema < 1.0:
            raise ValueError(f"ema must be in [0, 1), got {self.ema}")

    @classmethod
    def of(cls, cfg) -> "Schedule":
        """The schedule of a task's config (any object with these attribute names)."""
        return cls(steps=cfg.steps, lr=cfg.lr, warmup=cfg.warmup, weight_decay=cfg.weight_decay, ema=cfg.ema,
                   save_every=cfg.save_every)

    def lr_at(self, step: int) -> float:
        """The learning rate of step ``step`` (0-based): ``lr (step + 1) / warmup`` during the
        warm-up, then ``lr (1 + cos(pi p)) / 2`` with ``p`` the fraction of the rest done."""
        if step < self.warmup:
            return self.lr * (step + 1) / self.warmup
        p = (step - self.warmup) / max(1, self.steps - self.warmup)
        return self.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, p)))


class EMA:
    """An exponential moving average of a network's parameters (``model``, a frozen copy).

    After step ``step`` (0-based), ``model = d model + (1 - d) net`` with
    ``d = min(decay, (1 + step) / (10 + step))`` (a short memory at the start, so the
    average does not stay near the initial weights). Buffers are not averaged.
    """

    def __init__(self, net: nn.Module, decay: float) -> None:
        self.decay = float(decay)
        self.model = copy.deepcopy(net).requires_grad_(False)

    def rate(self, step: int) -> float:
        """The decay ``d`` applied after step ``step``."""
        return min(self.decay, (1 + step) / (10 + step))

    @torch.no_grad()
    def update(self, net: nn.Module, step: int) -> None:
        d = self.rate(step)
        for pe, pn in zip(self.model.parameters(), net.parameters()):
            pe.mul_(d).add_(pn.detach(), alpha=1 - d)


def prepare(out: str | Path, seed: int, threads: int) -> tuple[Path, torch.Generator]:
    """Seed torch's global generator (network initialization), set the CPU threads, make the
    output's folder; returns ``out`` as a path and a generator seeded with ``seed`` for the batches."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out, torch.Generator().manual_seed(seed)


def fit(net: nn.Module, loss_fn: Callable[[], torch.Tensor], schedule: Schedule, out: Path, info: dict,
        save: Callable[[nn.Module, dict], None], plot: tuple[str, str] = ("loss (smoothed)", "training loss"),
        desc: str = "train", progress: bool = True) -> nn.Module:
    """Train ``net`` in place for ``schedule.steps`` steps (module doc); returns the EMA weights' copy.

    Args:
        net: the network being trained.
        loss_fn: ``() -> loss`` (a scalar tensor with a graph to ``net``'s parameters) on the next batch.
        schedule: the optimizer settings.
        out: the checkpoint path; the log is ``out.with_suffix(".log.jsonl")``, the plot ``".loss.png"``.
        info: written as the log's first line; updated in place with ``steps_done``,
            ``train_time_s`` and ``final_loss`` before every snapshot.
        save: ``(weights, info) -> None`` writes a checkpoint of ``weights`` (the EMA copy) to ``out``.
        plot: the loss figure's y label and title.
        desc, progress: the progress bar's label, and whether to show it.
    """
    ema = EMA(net, schedule.ema)
    opt = torch.optim.AdamW(net.parameters(), lr=schedule.lr, weight_decay=schedule.weight_decay)
    log_path = out.with_suffix(".log.jsonl")
    log_every = max(1, min(100, schedule.steps // 20))
    t0, run = time.time(), 0.0
    with open(log_path, "w") as log:
        log.write(json.dumps({"info": info}) + "\n")
        bar = tqdm(range(schedule.steps), desc=desc, disable=not progress, mininterval=5)
        for step in bar:
            loss = loss_fn()
            lr = schedule.lr_at(step)
            for g in opt.param_groups:
                g["lr"] = lr
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), schedule.grad_clip)
            opt.step()
            ema.update(net, step)
            lv = float(loss.detach())
            run = 0.98 * run + 0.02 * lv if step else lv  # the smoothed loss (module doc)
            if (step + 1) % log_every == 0:
                log.write(json.dumps({"step": step + 1, "loss": run, "lr": lr, "time_s": time.time() - t0}) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{run:.4f}")
            if (step + 1) % schedule.save_every == 0 or step + 1 == schedule.steps:
                info.update(steps_done=step + 1, train_time_s=round(time.time() - t0, 1), final_loss=run)
                save(ema.model, info)
    plot_loss(log_path, out.with_suffix(".loss.png"), *plot)
    return ema.model
