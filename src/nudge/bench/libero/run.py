"""``nudge bench libero``: every method in closed loop on LIBERO-Object.

Episodes are tasks x init states x obstacle condition (``none`` / ``one`` / ``three`` /
``moving``) x method; obstacle draws (``--seed``) and sampler noise (``--noise-seed``) are
identical across methods (:mod:`.rollout`). The methods are the registry of
:mod:`.methods` (by default each condition runs its methods' default conditions): the
policy alone, OmniGuide-style probes and the RAIL-style ground-truth filter, NUDGE at
``--rho`` (0.85, the paper's) and at the rho chosen on calibration episodes, NUDGE +
verifier on the ground truth or on the ESDF, NUDGE with the held object's fitted spheres
(the planners are in :mod:`.planners`).

A run is: the :class:`~.config.RunConfig` from the flags (checked once), kappa and rho
from calibration episodes (:mod:`.calibration`, never a test episode), then the
episodes, fanned out by one :class:`~nudge.bench.kit.executor.Executor`: whole tasks per
job, in ``--workers N`` local processes (each builds a task's env once) or on Ray
(``--ray auto|ADDRESS``).

Each finished episode is appended to ``<out>/episodes/task<k>.jsonl`` at once, with the
settings its method depends on (:func:`~.methods.settings`); a rerun with the same
``--out`` skips the episodes already there with the same settings (resumable; a changed
``--d-safe`` reruns the NUDGE cells and keeps the others, and kappa / rho are
recalibrated when what they were calibrated for changed). At the end
``<out>/libero.json`` (every record, the summary, kappa, command, machine) and
``<out>/libero.md`` (tables) are written.

    nudge bench libero --out benchmarks/results/libero --workers 2
    nudge bench libero --out benchmarks/results/libero --ray auto     # a Ray cluster
    nudge bench libero --quick          # a smoke test of the pipeline, not a result
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..kit.commands import command_line
from ..kit.executor import Executor, Progress, jsonl_counter
from ..kit.report import machine_info, markdown_table
from .cli import Bench
from .config import RunConfig
from .methods import METHODS, same_as, settings

__all__ = ["run", "summarize", "aggregate", "episodes_job", "worker_setup", "read_records",
           "QUICK_NOTE"]

QUICK_NOTE = ("quick mode: 1 task, 2 episodes (one obstacle), unguided, NUDGE and NUDGE + verifier: a smoke test of "
              "the pipeline, not a result (the benchmark is `nudge bench libero`)")


# --------------------------------------------------------------------------- workers
_TASK = None


def _task(index: int):
    global _TASK
    if _TASK is None or _TASK.index != index:
        from .env import LiberoTask

        if _TASK is not None:
            _TASK.close()
        else:
            import atexit

            atexit.register(_close_task)  # the renderer is released before the interpreter tears EGL down
        _TASK = LiberoTask(index)
    return _TASK


def _close_task() -> None:
    global _TASK
    if _TASK is not None:
        _TASK.close()
        _TASK = None


def worker_setup(config: RunConfig, task_index: int):
    """In a worker (or this process): torch threads, ``MUJOCO_GL``, warnings off; the task
    (built once per process and reused) and the policy. Returns ``(task, policy)``."""
    import warnings

    import torch

    from .policy import load_policy

    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(int(config.threads))
    warnings.filterwarnings("ignore")
    return _task(task_index), load_policy(config.policy)


def episodes_job(config: RunConfig, task_index: int, todo: list, path: str | None = None) -> int:
    """Run one task's episodes ``todo`` = [(init, condition, method)], appending each record
    to ``path`` (default ``<out>/episodes/task<k>.jsonl``)."""
    from .methods import make_planner
    from .rollout import run_episode

    task, policy = worker_setup(config, task_index)
    planners = {}
    path = Path(path) if path else Path(config.out) / "episodes" / f"task{task_index}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    for init, cond, method in todo:
        if method not in planners:
            planners[method] = make_planner(method, config, policy, task.robot)
        rec = run_episode(task, planners[method], policy, init, cond, config.obstacle_seed, config.noise_seed,
                          config.max_steps, config.exec_steps).to_dict()
        rec["method_key"] = method
        rec["settings"] = settings(method, config)
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return len(todo)


def read_records(out: Path) -> list[dict]:
    """Every episode record of a run folder (``<out>/episodes/task<k>.jsonl``)."""
    recs = []
    for f in sorted((Path(out) / "episodes").glob("task*.jsonl")):
        recs.extend(json.loads(line) for line in f.read_text().splitlines() if line.strip())
    return recs


# --------------------------------------------------------------------------- summary
def aggregate(rs: list[dict]) -> dict:
    """One cell's numbers (:func:`summarize`) from its episode records."""
    n = len(rs)
    steps = np.array([r["steps"] for r in rs], dtype=np.float64)
    contact = np.array([r["contact_steps"] for r in rs], dtype=np.float64)
    ok = np.array([r["success"] for r in rs], dtype=np.float64)
    sr = float(ok.mean())
    cr = float(contact.sum() / max(steps.sum(), 1.0))
    # CR is a ratio over episodes: its standard error from the episodes' residuals (delta method)
    cr_se = float(np.sqrt(((contact - cr * steps) ** 2).sum() / max(n - 1, 1) * n) / max(steps.sum(), 1.0))
    timing = {}
    for r in rs:
        for k, v in r.get("timing_ms", {}).items():
            timing.setdefault(k, []).append(v)
    ends = {}
    for r in rs:
        ends[r.get("end", "time limit")] = ends.get(r.get("end", "time limit"), 0) + 1
    return {"episodes": n, "success": 100.0 * sr, "success_se": 100.0 * float(np.sqrt(sr * (1 - sr) / max(n, 1))),
            "coll_rate": 100.0 * cr, "coll_rate_se": 100.0 * cr_se,
            "coll_ep": 100.0 * float(np.mean(contact > 0)), "mean_steps": float(steps.mean()),
            "plan_ms": float(np.mean([r["plan_ms"] for r in rs])),
            "fallback_pct": 100.0 * sum(r.get("fallback_steps", 0) for r in rs) / max(steps.sum(), 1.0),
            "ends": ends, "timing_ms": {k: float(np.mean(v)) for k, v in timing.items()}}


def summarize(records: list[dict]) -> dict:
    """Per (method, condition) and per (method, condition, task): SR % and its standard
    error, CR % (control steps in contact over all steps) and its standard error,
    collision episodes %, mean steps, planning ms, fallback steps %, how episodes ended and
    the mean per-replan timings. Rows are keyed by the method key (:data:`~.methods.METHODS`) and
    labelled with the planner's name."""
    from .methods import METHODS
    from .obstacles import CONDITIONS

    order = {m: i for i, m in enumerate(METHODS)}
    corder = {c: i for i, c in enumerate(CONDITIONS)}
    groups, per_task, label = {}, {}, {}
    for r in records:
        key = r.get("method_key", r["method"])
        label.setdefault(key, r["method"])
        groups.setdefault((key, r["condition"]), []).append(r)
        per_task.setdefault((key, r["condition"], r["task"]), []).append(r)
    sort = lambda k: (corder.get(k[1], 9), order.get(k[0], 99), k[2:] if len(k) > 2 else ())
    return {"overall": [{"method": label[m], "method_key": m, "condition": c, **aggregate(groups[(m, c)])}
                        for (m, c) in sorted(groups, key=sort)],
            "per_task": [{"method": label[m], "method_key": m, "condition": c, "task": t, **aggregate(per_task[(m, c, t)])}
                         for (m, c, t) in sorted(per_task, key=sort)]}


_COLS = [("Method", "method"), ("Condition", "condition"), ("Episodes", "episodes"), ("SR %", "sr"),
         ("CR %", "cr"), ("Coll. Ep. %", "coll_ep"), ("Fallback steps %", "fallback_pct"), ("Mean steps", "mean_steps"),
         ("Plan ms", "plan_ms")]


def short_name(task: int) -> str:
    from .env import TASKS

    return TASKS[task].replace("pick_up_the_", "").replace("_and_place_it_in_the_basket", "")


def tables(summary: dict) -> str:
    """The overall and per-task tables (markdown), rates as ``value ± standard error``."""
    def fmt(rows):
        for r in rows:
            r["sr"] = f"{r['success']:.1f} ± {r['success_se']:.1f}"
            r["cr"] = f"{r['coll_rate']:.2f} ± {r['coll_rate_se']:.2f}"
            if "task" in r:
                r["task_name"] = f"{r['task']} {short_name(r['task'])}"
        return rows

    cols = [("Task", "task_name")] + [c for c in _COLS if c[1] not in ("plan_ms",)]
    return (markdown_table(fmt(summary["overall"]), _COLS, floats="{:.1f}") + "\n\nPer task:\n\n"
            + markdown_table(fmt(summary["per_task"]), cols, floats="{:.1f}"))


def write(out: Path, record: dict, figures: bool = True) -> None:
    """``<out>/libero.json`` (everything), ``<out>/libero.md`` (the tables, the paper's
    beside ours, latency, the filters' statistics) and, with ``figures``, the per-task
    bar charts (:mod:`.results`)."""
    from . import results as report

    out.mkdir(parents=True, exist_ok=True)
    (out / "libero.json").write_text(json.dumps(record, indent=1) + "\n")
    m = record["machine"]
    k = record.get("kappa")
    md = ("# LIBERO-Object: every method in closed loop\n\n"
          + (f"**{QUICK_NOTE}.**\n\n" if record.get("quick") else "")
          + f"Command: `{record['command']}`  \n"
          f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, Python {m['python']}, "
          f"torch {m['torch']}, {m['date']}  \n"
          f"Policy: {record['policy']}  \n"
          f"Test init states {record['inits']} of tasks {record['tasks']}; obstacle seed {record['seed']}, noise seed "
          f"{record['noise_seed']}, {record['max_steps']} control steps at most, {record['exec_steps']} of 10 actions "
          f"executed per chunk; NUDGE: rho = {record['rho']} (nudge-cal: rho = {record.get('rho_cal', '-')}, "
          f"{record.get('rho_source', '-')}), kappa = {('%.4g' % k) if k is not None else '-'} "
          f"({record.get('kappa_source', '-')}), d_safe = {record['d_safe']} m, action scale {record['action_scale']}; "
          f"verifier margin {record.get('verifier_margin', '-')} m.  \n"
          f"SR: LIBERO's success check; CR: control steps with robot/target-obstacle contact (MuJoCo) over all "
          f"steps; Coll. Ep.: episodes with any contact; Fallback steps: executed steps that came from a filter's "
          f"fallback (backup tail or hold). Rates are mean ± standard error. Wall time "
          f"{record['total_time_s']:.0f} s.\n\n"
          f"{tables(record['summary'])}\n\n{report.extra_sections(record)}")
    (out / "libero.md").write_text(md)
    (out / "headline.md").write_text("# LIBERO-Object headline\n\n" + report.headline(record))
    if figures and not record.get("quick"):
        report.figures(record, out)


def _episodes(config: RunConfig, executor: Executor, cells: list[tuple[str, str]]) -> None:
    """Run the cells' episodes that ``<out>/episodes`` does not hold with the current settings."""
    out = Path(config.out)
    have = read_records(out)
    done = {(r["task"], r["init"], r["condition"], r["method_key"]) for r in have
            if r["method_key"] in METHODS and r.get("settings") == settings(r["method_key"], config)}
    stale = sum(r.get("settings") != settings(r["method_key"], config) for r in have if r["method_key"] in METHODS)
    if stale:
        print(f"{stale} episodes in {out / 'episodes'} were run with other settings (d_safe, rho, kappa, ...): "
              f"kept in the files, not used", file=sys.stderr)
    jobs, total = [], 0
    for t in config.tasks:
        todo = [(i, c, m) for c, m in dict.fromkeys(cells) for i in config.inits if (t, i, c, m) not in done]
        if todo:
            jobs.append((config, t, todo))
            total += len(todo)
    print(f"{total} episodes to run ({len(done)} already in {out / 'episodes'})", file=sys.stderr)
    executor.map(episodes_job, jobs, Progress("libero episodes", total, jsonl_counter(out / "episodes")))


def _result(args: argparse.Namespace, config: RunConfig, methods: list[str], summary: dict, records: list[dict],
            seconds: float, **sources) -> dict:
    """What ``<out>/libero.json`` holds: the command, machine, policy, settings, calibration
    sources, the summary and every record."""
    from .policy import LiberoPolicy, policy_path

    pol_path = policy_path(config.policy)
    info = LiberoPolicy.load(pol_path).info
    return {"command": command_line(args, Bench.add_arguments, "nudge bench libero"), "machine": machine_info(),
            "quick": config.quick,
            "policy": f"{Path(pol_path).name} ({info.get('num_demos', '?')} demos, {info.get('steps_done', '?')} steps)",
            "seed": config.seed, "noise_seed": config.noise_seed, "max_steps": config.max_steps,
            "exec_steps": config.exec_steps, "rho": config.rho, "rho_cal": config.rho_cal,
            "rho_source": sources["rho_source"], "rho_table": sources["rho_table"], "kappa": config.kappa,
            "kappa_source": sources["kappa_source"], "d_safe": config.d_safe, "verifier_margin": config.verifier_margin,
            "action_scale": list(config.action_scale), "tasks": list(config.tasks), "inits": list(config.inits),
            "conditions": list(config.conditions), "methods": methods, "total_time_s": seconds, "summary": summary,
            "episodes": records}


def run(args: argparse.Namespace, config: RunConfig | None = None) -> int:
    """``nudge bench libero``: calibrate what the methods need, run every cell's missing episodes,
    write ``libero.json`` / ``libero.md``. ``config`` is ``RunConfig.from_args(args)`` when the
    caller has built it already (the command does, before importing this module)."""
    from . import calibration, require_libero
    from .methods import get_method
    from .policy import policy_path

    config = RunConfig.from_args(args) if config is None else config
    require_libero()
    policy_path(config.policy)  # a missing checkpoint is one line, before any episode
    if config.quick:
        print(QUICK_NOTE, file=sys.stderr)
    cells = config.cells()
    methods = sorted({m for _, m in cells}, key=list(METHODS).index)
    needs = lambda field: any(field in get_method(m).settings for m in methods)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    kappa_source, rho_source, rho_table = "not used", "not used", []
    with Executor(min(config.workers, len(config.tasks)), ray=config.ray, num_cpus=config.threads) as executor:
        try:
            if needs("kappa"):
                config, kappa_source = calibration.calibrate_kappa(config, executor)
                print(f"kappa = {config.kappa:.4g} ({kappa_source})", file=sys.stderr)
            if needs("rho_cal"):
                config, rho_source, rho_table = calibration.calibrate_rho(config, executor)
                print(f"rho_cal = {config.rho_cal:g} ({rho_source})", file=sys.stderr)
            # a method whose planner is another's under this config runs no episodes of its own
            alias = {m: base for m in methods if (base := same_as(m, config)) is not None}
            cells = [(c, alias.get(m, m)) for c, m in cells]
            _episodes(config, executor, cells)
        finally:
            _close_task()
    keep = {(t, i, c, m) for t in config.tasks for i in config.inits for c, m in cells}
    records = [r for r in read_records(out) if (r["task"], r["init"], r["condition"], r["method_key"]) in keep
               and r.get("settings") == settings(r["method_key"], config)]
    ran = list(records)
    for m, base in alias.items():  # its records are the other's, relabelled, in the conditions it runs in
        conds = {c for c, k in config.cells() if k == m} if not config.quick else set()
        note = get_method(m).same_as.note
        records += [{**r, "method_key": m, "method": f"{r['method']} ({note})"}
                    for r in ran if r["method_key"] == base and r["condition"] in conds]
    summary = summarize(records)
    record = _result(args, config, methods, summary, records, time.perf_counter() - t0,
                     kappa_source=kappa_source, rho_source=rho_source, rho_table=rho_table)
    write(out, record)
    if config.quick:
        print(f"{QUICK_NOTE}:")
    print(tables(summary))
    print(f"wrote {out}/libero.json, libero.md", file=sys.stderr)
    return 0
