"""The benchmark's demonstrations: obstacle-free joint paths along sphere geodesics.

``generate_demos`` draws start/goal pairs from :func:`~nudge.bench.sphere.task.sample_directions`,
solves each geodesic with warm-started IK (:func:`~nudge.bench.sphere.task.solve_paths`)
and keeps the paths whose every step converged. The on-disk format (``.npz``,
compressed) is ragged: the joints of all paths concatenated, ``q [sum(n_i + 1), 7]``
float32, with ``offsets [N + 1]``, ``p_goal [N, 3]`` float32, the seed and the task's
constants as JSON.

Regenerate the benchmark's 21,760 demonstrations with::

    nudge bench sphere-demos --out data/sphere_demos.npz
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .task import SphereTask, sample_directions, solve_paths

__all__ = ["Demos", "generate_demos", "NUM_DEMOS"]

NUM_DEMOS = 21_760


@dataclass
class Demos:
    """Ragged demonstration paths.

    Attributes:
        q: ``[sum_i (n_i + 1), 7]`` float32 joints of every path, concatenated.
        offsets: ``[N + 1]`` int64; path ``i`` is ``q[offsets[i]:offsets[i + 1]]``
            (its start, then ``n_i`` moving steps ending at the goal).
        p_goal: ``[N, 3]`` float32 goal TCP positions.
        seed: the generator seed.
        task: the task they were generated for.
    """

    q: np.ndarray
    offsets: np.ndarray
    p_goal: np.ndarray
    seed: int
    task: SphereTask

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def path(self, i: int) -> np.ndarray:
        return self.q[self.offsets[i]:self.offsets[i + 1]]

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"seed": self.seed, "task": _task_dict(self.task)}
        np.savez_compressed(path, q=self.q, offsets=self.offsets, p_goal=self.p_goal, meta=json.dumps(meta))

    @classmethod
    def load(cls, path: str | Path) -> "Demos":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist; generate it with `nudge bench sphere-demos --out {path}`")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                return cls(z["q"], z["offsets"], z["p_goal"], int(meta["seed"]), task_from_dict(meta["task"]))
        except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path} is not a sphere-demos file (an .npz written by `nudge bench sphere-demos`): "
                             f"{type(exc).__name__}: {exc}") from exc


def _task_dict(task: SphereTask) -> dict:
    d = dataclasses.asdict(task)
    d["ik"] = dataclasses.asdict(task.ik)
    return d


def task_from_dict(d: dict) -> SphereTask:
    from nudge.ik import IKConfig

    d = dict(d)
    ik = IKConfig(**d.pop("ik"))
    return SphereTask(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}, ik=ik)


def generate_demos(robot, task: SphereTask = SphereTask(), n: int = NUM_DEMOS, seed: int = 0,
                   chunk: int = 2048, progress: bool = True) -> Demos:
    """Generate ``n`` demonstrations from ``seed`` (deterministic for a given seed and chunk).

    Paths with any non-converged IK step are dropped and replaced by fresh draws.
    """
    gen = torch.Generator().manual_seed(seed)
    paths, goals, have = [], [], 0
    bar = tqdm(total=n, desc="demos", unit="path", disable=not progress)
    while have < n:
        m = min(chunk, n - have)
        d0, d1 = sample_directions(task, m, gen)
        q, steps, ok = solve_paths(robot, task, d0, d1)
        for i in torch.nonzero(ok).flatten().tolist():
            paths.append(q[i, :int(steps[i]) + 1].float().numpy())
            goals.append((task.center_t() + task.radius * d1[i]).float().numpy())
        added = int(ok.sum())
        have += added
        bar.update(min(added, n - bar.n))
    bar.close()
    paths, goals = paths[:n], goals[:n]
    offsets = np.zeros(n + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(p) for p in paths])
    return Demos(np.concatenate(paths).astype(np.float32), offsets, np.stack(goals).astype(np.float32), seed, task)
