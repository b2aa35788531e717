"""Flow-matching training of the LIBERO-Object policy on the scripted expert's demonstrations.

Each training sample is one step ``t`` of one demonstration: the state
(:func:`~nudge.bench.libero.policy.state_vector`) before the action, and the next
``H = 10`` actions ``a_t .. a_{t+9}`` (past the demonstration's end the last action is
repeated, so the policy learns to hold what it did last). Loss, in the pi0 convention:
``t ~ U(0, 1)``, ``x_t = t * noise + (1 - t) * A0`` with ``A0`` the normalized chunk,
``|| v_theta(x_t, t, s) - (noise - A0) ||^2``. The loop is the kit's
(:func:`nudge.bench.kit.training.fit`: AdamW with linear warm-up and cosine decay, an EMA
of the weights (what is saved), the smoothed loss log, snapshots), with a fixed seed and
``threads`` CPU threads.

    nudge bench libero-train --demos data/libero_demos --out data/libero_policy.safetensors

reads every ``*.hdf5`` in the LIBERO layout that ``nudge bench libero-demos`` writes
(:func:`load_demos`) and writes the checkpoint, ``<out>.log.jsonl`` (the smoothed loss),
``<out>.loss.png`` and a provenance ``<out>.README.md`` (command, data, steps, machine,
time, loss).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..kit.denoiser import ChunkDenoiser
from ..kit.ranges import format_ints
from ..kit.report import machine_info
from ..kit.training import Schedule, fit, prepare
from .policy import ACTION_DIM, HORIZON, STATE_DIM, LiberoPolicy, action_stats, state_stats, state_vector

__all__ = ["TrainConfig", "DemoEpisode", "build_dataset", "load_demos", "episode_from_demo", "train", "write_readme"]


@dataclass
class TrainConfig:
    steps: int = 20_000
    batch: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-6
    warmup: int = 500
    ema: float = 0.999
    hidden: int = 256
    depth: int = 4
    emb: int = 128
    seed: int = 0
    threads: int = 1
    save_every: int = 2_000


@dataclass
class DemoEpisode:
    """One demonstration: ``states [T, 27]`` (:func:`.policy.state_vector`), ``actions [T, 7]``."""

    task: int
    init: int
    states: np.ndarray
    actions: np.ndarray


def build_dataset(episodes: Sequence[DemoEpisode], horizon: int = HORIZON) -> tuple[torch.Tensor, torch.Tensor]:
    """Every step of every episode: ``states [M, 27]``, ``chunks [M, H, 7]`` (module doc; float32)."""
    S, A = [], []
    for ep in episodes:
        a = np.asarray(ep.actions, dtype=np.float32)
        T = len(a)
        if T == 0:
            continue
        idx = np.minimum(np.arange(T)[:, None] + np.arange(horizon)[None], T - 1)
        S.append(np.asarray(ep.states, dtype=np.float32)[:T])
        A.append(a[idx])
    if not S:
        raise ValueError("no demonstration steps to train on")
    return torch.from_numpy(np.concatenate(S)), torch.from_numpy(np.concatenate(A))


def flow_loss(net_fn, x0: torch.Tensor, cond: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """The pi0 flow-matching loss of one batch (module doc); ``net_fn(x, t, cond) -> v``."""
    B = x0.shape[0]
    t = torch.rand(B, generator=gen) * 0.999 + 0.001
    noise = torch.randn(x0.shape, generator=gen)
    xt = t[:, None, None] * noise + (1 - t[:, None, None]) * x0
    return torch.nn.functional.mse_loss(net_fn(xt, t, cond), noise - x0)


def train(episodes: Sequence[DemoEpisode], out: str | Path, cfg: TrainConfig = TrainConfig(), progress: bool = True,
          provenance: dict | None = None) -> LiberoPolicy:
    """Train on ``episodes``, saving the EMA policy to ``out`` every ``save_every`` steps and at the end."""
    out, gen = prepare(out, cfg.seed, cfg.threads)
    states, chunks = build_dataset(episodes)
    a_min, a_max = action_stats(chunks[:, 0])
    s_mean, s_std = state_stats(states)
    net = ChunkDenoiser(horizon=HORIZON, action_dim=ACTION_DIM, cond_dim=STATE_DIM, hidden=cfg.hidden,
                        depth=cfg.depth, emb=cfg.emb)
    policy = LiberoPolicy(net, a_min, a_max, s_mean, s_std)
    with torch.no_grad():
        x0_all = policy.normalizer.normalize(chunks).clamp(-1, 1).float()
        cond_all = policy.features(states)
    tasks = sorted({int(e.task) for e in episodes})
    per_task = {str(t): format_ints((e.init for e in episodes if e.task == t), sep=", ") for t in tasks}
    info = {"config": asdict(cfg), "num_demos": len(episodes), "num_states": int(len(states)), "tasks": tasks,
            "inits": sorted({int(e.init) for e in episodes}), "inits_per_task": per_task, **(provenance or {})}

    def loss_fn() -> torch.Tensor:
        i = torch.randint(0, len(states), (cfg.batch,), generator=gen)
        return flow_loss(policy.denoiser, x0_all[i], cond_all[i], gen)

    def save(weights: ChunkDenoiser, info: dict) -> None:
        LiberoPolicy(weights, policy.action_min, policy.action_max, policy.state_mean, policy.state_std).save(
            out, extra=info)

    ema = fit(net, loss_fn, Schedule.of(cfg), out, info, save, desc="libero-train", progress=progress,
              plot=("flow-matching MSE (smoothed)", "LIBERO-Object policy: flow-matching training loss"))
    policy.net.load_state_dict(ema.state_dict())
    policy.info = info
    return policy.eval()


def write_readme(out: str | Path, info: dict, command: str) -> Path:
    """The provenance ``<out>.README.md`` of a checkpoint: command, data, steps, machine, time, loss."""
    out = Path(out)
    m = machine_info()
    cfg = info.get("config", {})
    data = info.get("data", {})
    lines = [
        f"# {out.name}", "",
        "A flow-matching policy for LIBERO-Object (pi0 convention, K = 10 Euler steps, chunks of H = 10 "
        "OSC EEF deltas + gripper), trained from a low-dimensional state on the scripted expert's "
        "obstacle-free demonstrations (`nudge.bench.libero.policy`, `nudge.bench.libero.train`).", "",
        f"- Command: `{command}`",
        f"- Data: {data.get('files', '?')} ({info.get('num_demos')} demonstrations, {info.get('num_states')} states; "
        f"tasks {info.get('tasks')}, init states {format_ints(info.get('inits', []), sep=', ')}; "
        f"sha256 {data.get('sha256', '?')}, "
        f"of the demonstrations used)",
        f"- Steps: {info.get('steps_done')} (batch {cfg.get('batch')}, lr {cfg.get('lr')}, hidden {cfg.get('hidden')}, "
        f"depth {cfg.get('depth')}, EMA {cfg.get('ema')}, seed {cfg.get('seed')}, {cfg.get('threads')} threads)",
        f"- Final loss (smoothed): {info.get('final_loss', float('nan')):.4f}",
        f"- Training time: {info.get('train_time_s', 0) / 60:.1f} min",
        f"- Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, Python {m['python']}, "
        f"torch {m['torch']}, {m['date']}",
        f"- Size: {out.stat().st_size / 1e6:.1f} MB" if out.exists() else "- Size: ?",
        f"- Loss curve: `{out.with_suffix('.loss.png').name}`", "",
    ]
    path = out.with_name(out.stem + ".README.md")
    path.write_text("\n".join(lines))
    return path


# --------------------------------------------------------------------------- reading demos
def _files(path: str | Path) -> list[Path]:
    p = Path(path)
    files = sorted(p.glob("*.hdf5")) if p.is_dir() else [p]
    if not files or not all(f.exists() for f in files):
        raise FileNotFoundError(f"no demonstrations at {p}; write them with `nudge bench libero-demos`")
    return files


def data_digest(episodes: Sequence[DemoEpisode]) -> str:
    """sha256 of the training data itself (every episode's task, init, states and actions,
    in order): the same for the same demonstrations, whatever else their folder holds."""
    h = hashlib.sha256()
    for e in episodes:
        h.update(f"{e.task},{e.init},{len(e.actions)};".encode())
        h.update(np.ascontiguousarray(e.states, dtype=np.float32).tobytes())
        h.update(np.ascontiguousarray(e.actions, dtype=np.float32).tobytes())
    return h.hexdigest()


def episode_from_demo(demo: dict, task: int) -> DemoEpisode:
    """One demo of :func:`.demos.read_demo` (LIBERO's layout plus its state keys) -> a :class:`DemoEpisode`."""
    o = demo["obs"]
    obs = {"robot0_eef_pos": o["ee_pos"], "robot0_eef_quat": o["ee_quat"], "robot0_gripper_qpos": o["gripper_states"],
           "target_pos": o["target_pos"], "basket_pos": o["basket_pos"]}
    init = int(demo.get("attrs", {}).get("nudge_init_index", -1))
    return DemoEpisode(int(task), init, state_vector(obs, "target", "basket", int(task)),
                       np.asarray(demo["actions"], dtype=np.float32))


def load_demos(path: str | Path, inits: Sequence[int] | None = None) -> list[DemoEpisode]:
    """The demonstrations of the HDF5 file(s) at ``path`` (a file or a folder of the
    ``<task name>_demo.hdf5`` files ``nudge bench libero-demos`` writes, :mod:`.demos`);
    with ``inits``, only those of these init states (a fixed subset of a larger folder)."""
    import h5py

    from .demos import read_demo
    from .env import TASKS

    out = []
    for f in _files(path):
        name = f.name[: -len("_demo.hdf5")] if f.name.endswith("_demo.hdf5") else None
        if name not in TASKS:
            raise ValueError(f"{f.name} is not a LIBERO-Object demo file (<task name>_demo.hdf5 of {', '.join(TASKS)})")
        with h5py.File(f, "r") as h:
            keys = sorted((k for k in h["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
        eps = (episode_from_demo(read_demo(f, k), TASKS.index(name)) for k in keys)
        out.extend(e for e in eps if inits is None or e.init in set(inits))
    return out
