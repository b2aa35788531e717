"""The benchmark's calibration: kappa, then rho for ``nudge-cal``; never on a test episode.

* **kappa** (:func:`calibrate_kappa`): the unguided policy's rollouts on
  ``config.calib_inits`` (non-test init states, one obstacle, obstacle seed ``seed``),
  every planned chunk scored in **its own replan's** one-view ESDF
  (:func:`nudge.gradient_norms` with ``worlds``: a map per replan); the norms of every
  task pool into :meth:`nudge.KappaCalibration.from_norms` (the conventional median of the
  non-zero ``l_inf`` norms, :func:`nudge.calibrate_kappa`'s). Saved to ``<out>/kappa.json``
  with what it was calibrated for (``d_safe``, the calibration init states, the action
  scale) and reused while those stay the same; ``--kappa`` skips it.
* **rho** (:func:`calibrate_rho`): NUDGE at every ``config.calib_rhos`` value on the same
  init states with other obstacle draws (obstacle seed ``seed + 1``); the value with the
  highest success (ties: the lower contact rate, then the smaller value, :func:`best`)
  is ``nudge-cal``'s. Saved with every calibration record (``<out>/calibration/``) and the
  table to ``<out>/rho.json``.
* **d_safe** is chosen the same way as rho, by hand: runs at ``--d-safe`` 0.01 / 0.02 /
  0.03 on calibration episodes (docs/libero.md); kappa is recalibrated for each.

Each returns the config with the value set (:func:`dataclasses.replace`) and where it
came from; :func:`kappa_job` runs in the workers (:class:`~nudge.bench.kit.executor.Executor`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

import nudge

from ..kit.executor import Executor, Progress, jsonl_counter
from .config import RunConfig
from .policy import LiberoPolicy

__all__ = ["episode_gradient_norms", "kappa_job", "calibrate_kappa", "calibrate_rho", "calibration_records", "best"]


def episode_gradient_norms(task, policy: LiberoPolicy, inits: Sequence[int], condition: str = "one", seed: int = 0,
                           noise_seed: int = 0, d_safe: float = 0.02, action_scale: Sequence[float] = (),
                           max_steps: int = 280):
    """kappa's data on one task: the unguided policy's episodes from ``inits`` (never test
    init states), every planned chunk scored in that replan's own one-view ESDF.
    Returns the episodes' records and every chunk's gradient norm ``[N]`` (float32)."""
    from .env import is_test_init
    from .planners import Nudge, Unguided
    from .rollout import run_episode

    bad = [i for i in inits if is_test_init(i)]
    if bad:
        raise ValueError(f"calibration must not use the test init states {bad}")
    nudger = Nudge(policy, w=1.0, d_safe=d_safe, action_scale=tuple(action_scale), robot=task.robot)
    nudger.begin(task)
    norms, records = [], []
    for i in inits:
        chunks, qs, worlds = [], [], []

        def keep(task_, state, chunk):
            worlds.append(nudger.sense())
            chunks.append(policy.normalizer.normalize(torch.as_tensor(chunk, dtype=torch.float32)))
            qs.append(torch.as_tensor(task_.q, dtype=torch.float32))

        def score():  # this episode's chunks, each in its own replan's map
            if chunks:
                cost = nudge.CollisionCost(nudger.robot, worlds[0], d_safe=d_safe)
                norms.append(nudge.gradient_norms(cost, nudger.decoder, torch.stack(chunks), torch.stack(qs),
                                                  worlds=worlds))
            chunks.clear(), qs.clear(), worlds.clear()

        def on_replan(task_, state, chunk):
            keep(task_, state, chunk)
            if len(chunks) >= 16:  # a few maps in memory at a time
                score()

        records.append(run_episode(task, Unguided(policy), policy, i, condition, seed, noise_seed, max_steps,
                                   on_replan=on_replan))
        score()
    return records, (torch.cat(norms) if norms else torch.zeros(0))


def kappa_job(config: RunConfig, task_index: int) -> dict:
    """kappa's gradient norms on one task's calibration episodes (in a worker)."""
    from .run import worker_setup

    task, policy = worker_setup(config, task_index)
    records, norms = episode_gradient_norms(task, policy, config.calib_inits, "one", config.seed, config.noise_seed,
                                            config.d_safe, config.action_scale, config.calibration_steps)
    return {"norms": norms.tolist(), "records": [r.to_dict() for r in records]}


def calibrate_kappa(config: RunConfig, executor: Executor) -> tuple[RunConfig, str]:
    """kappa (module doc): ``(config with kappa, where it came from)``; ``config`` itself
    when ``--kappa`` was given."""
    if config.kappa is not None:
        return config, "given"
    out = Path(config.out)
    kpath = out / "kappa.json"
    calib_inits = list(config.calib_inits)
    saved = json.loads(kpath.read_text()) if kpath.exists() else {}
    if (saved.get("d_safe") == config.d_safe and saved.get("calib_inits", calib_inits) == calib_inits
            and saved.get("action_scale") == list(config.action_scale)):
        return (dataclasses.replace(config, kappa=saved["kappa"]),
                saved.get("source", f"{kpath.name}, from an earlier run of this folder"))
    tasks = list(config.tasks)
    print(f"kappa: unguided calibration episodes, tasks {tasks}, init states {calib_inits}", file=sys.stderr)
    res = executor.map(kappa_job, [(config, t) for t in tasks])
    norms = np.concatenate([np.asarray(r["norms"], dtype=np.float64) for r in res])
    try:
        cal = nudge.KappaCalibration.from_norms(norms, config.d_safe)
    except ValueError:
        raise RuntimeError("kappa: no calibration chunk came within d_safe of an obstacle") from None
    source = (f"median of {cal.n_nonzero} non-zero of {cal.n_chunks} chunk gradients, tasks {tasks}, "
              f"init states {calib_inits}, one obstacle")
    kpath.write_text(json.dumps({"kappa": cal.kappa, "source": source, "d_safe": config.d_safe,
                                 "calib_inits": calib_inits, "action_scale": list(config.action_scale)},
                                indent=1) + "\n")
    return dataclasses.replace(config, kappa=cal.kappa), source


def _rho_config(config: RunConfig, rho: float) -> RunConfig:
    """What a rho-calibration episode runs with: NUDGE at ``rho``, obstacle seed ``seed + 1``."""
    return dataclasses.replace(config, rho=rho, episode_seed=config.seed + 1)


def calibration_records(folder: Path, config: RunConfig) -> list[dict]:
    """The rho-calibration records in ``folder`` (``task<k>_rho<r>.jsonl``) run with the
    settings of ``config``, each with its ``rho``."""
    from .methods import settings

    recs = []
    for f in sorted(folder.glob("task*_rho*.jsonl")) if folder.exists() else ():
        rho = float(f.stem.split("_rho")[1])
        want = settings("nudge", _rho_config(config, rho))
        recs.extend({**r, "rho": rho} for r in map(json.loads, f.read_text().splitlines())
                    if r.get("settings") == want)
    return recs


def best(table: list[dict], key: str) -> dict:
    """The row with the highest ``success``; ties: the lower ``coll_rate``, then the smaller ``key``."""
    return max(table, key=lambda r: (r["success"], -r["coll_rate"], -r[key]))


def calibrate_rho(config: RunConfig, executor: Executor) -> tuple[RunConfig, str, list[dict]]:
    """rho for ``nudge-cal`` (module doc): ``(config with rho_cal, where it came from, the
    table per value)``; cached in ``<out>/rho.json``."""
    from .run import aggregate, episodes_job

    out = Path(config.out)
    rpath = out / "rho.json"
    rhos, tasks = list(config.calib_rhos), list(config.tasks)
    key = {"kappa": config.kappa, "d_safe": config.d_safe, "rhos": rhos, "calib_inits": list(config.calib_inits)}
    if rpath.exists():
        saved = json.loads(rpath.read_text())
        if saved.get("for") == key:
            return (dataclasses.replace(config, rho_cal=saved["rho"]),
                    f"{rpath.name}, from an earlier run of this folder", saved.get("table", []))
    folder = out / "calibration"
    jobs, total = [], 0
    done = {(r["task"], r["init"], r["rho"]) for r in calibration_records(folder, config)}
    for rho in rhos:
        c = _rho_config(config, rho)
        for t in tasks:
            todo = [(i, "one", "nudge") for i in config.calib_inits if (t, i, rho) not in done]
            if todo:
                jobs.append((c, t, todo, str(folder / f"task{t}_rho{rho:g}.jsonl")))
                total += len(todo)
    executor.map(episodes_job, jobs, Progress("calibrating rho", total, jsonl_counter(folder)))
    recs = calibration_records(folder, config)
    table = []
    for rho in rhos:
        a = aggregate([r for r in recs if r["rho"] == rho and r["task"] in tasks])
        table.append({"rho": rho, "episodes": a["episodes"], "success": a["success"], "coll_rate": a["coll_rate"]})
    pick = best(table, "rho")
    source = (f"highest SR on {pick['episodes']} calibration episodes per value (init states "
              f"{list(config.calib_inits)}, one obstacle, obstacle seed {config.seed + 1}) among rho = {rhos}")
    rpath.write_text(json.dumps({"rho": pick["rho"], "source": source, "table": table, "for": key}, indent=1) + "\n")
    return dataclasses.replace(config, rho_cal=pick["rho"]), source, table
