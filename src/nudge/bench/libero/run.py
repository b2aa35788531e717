"""``nudge bench libero``: the policy in closed loop on LIBERO-Object, unguided and with NUDGE.

Episodes are tasks x init states x obstacle condition (``none`` / ``one`` / ``three``) x
method; obstacle draws (``--seed``) and sampler noise (``--noise-seed``) are identical
across methods (:mod:`.rollout`). Test episodes use init states 0-9; kappa is calibrated
on the unguided policy's chunks from non-test init states (``--calib-inits``, one
obstacle) unless ``--kappa`` is given, and saved to ``<out>/kappa.json``.

Each finished episode is appended to ``<out>/episodes/task<k>.jsonl`` at once; a rerun
with the same ``--out`` skips the episodes already there (resumable). ``--workers N``
runs whole tasks in N processes (each builds a task's env once). At the end
``<out>/libero.json`` (every record, the summary, kappa, command, machine) and
``<out>/libero.md`` (tables) are written.

    nudge bench libero --out benchmarks/results/libero --workers 2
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

from ..report import machine_info, markdown_table
from .policy import FITTED_SCALE, NOMINAL_SCALE

__all__ = ["add_arguments", "check_arguments", "run", "summarize", "QUICK_NOTE"]

METHODS = ("unguided", "nudge")
QUICK_NOTE = ("quick mode: 1 task, 2 episodes (one obstacle), unguided and NUDGE: a smoke test of the pipeline, "
              "not a result (the benchmark is `nudge bench libero`)")


def _ints(text: str) -> list[int]:
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("out/libero"), help="output folder (default out/libero)")
    p.add_argument("--policy", type=Path, default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--tasks", default="0-9", help="task indices, e.g. 0-9 or 0,3 (default 0-9)")
    p.add_argument("--inits", default="0-9", help="test init states (default 0-9, the test episodes)")
    p.add_argument("--conditions", default="none,one,three", help="obstacle conditions (default none,one,three)")
    p.add_argument("--methods", default="unguided,nudge", help="methods: unguided, nudge (default both)")
    p.add_argument("--rho", type=float, default=0.85, help="NUDGE's normalized weight (default 0.85, the paper's)")
    p.add_argument("--d-safe", type=float, default=0.03, help="the cost's margin in m (default 0.03)")
    p.add_argument("--kappa", type=float, default=None, help="skip calibration and use this kappa")
    p.add_argument("--calib-inits", default="10,11", help="non-test init states for kappa (default 10,11)")
    p.add_argument("--action-scale", default="fitted",
                   help="the decoder's m and rad per unit action: 'fitted' (the controller's measured gain, default), "
                        "'nominal' (0.05 x3, 0.5 x3) or six comma-separated numbers")
    p.add_argument("--seed", type=int, default=0, help="obstacle-draw seed (default 0)")
    p.add_argument("--noise-seed", type=int, default=0, help="sampler-noise seed (default 0)")
    p.add_argument("--max-steps", type=int, default=280, help="control steps per episode (default 280, LIBERO's)")
    p.add_argument("--exec-steps", type=int, default=5, help="actions executed per chunk of 10 (default 5)")
    p.add_argument("--workers", type=int, default=1, help="processes, each running whole tasks (default 1)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process (default 1)")
    p.add_argument("--quick", action="store_true", help=QUICK_NOTE)


def check_arguments(args: argparse.Namespace) -> None:
    """One-line ``ValueError`` for arguments the benchmark cannot run."""
    from .env import TASKS, is_test_init
    from .obstacles import CONDITIONS

    for flag, v in (("--workers", args.workers), ("--threads", args.threads), ("--max-steps", args.max_steps)):
        if v < 1:
            raise ValueError(f"{flag} must be >= 1, got {v}")
    if not 1 <= args.exec_steps <= 10:
        raise ValueError(f"--exec-steps must be in 1..10, got {args.exec_steps}")
    if not (0.0 <= args.rho < 1.0):
        raise ValueError(f"--rho must be in [0, 1), got {args.rho}")
    tasks = _ints(args.tasks)
    if not tasks or any(not 0 <= t < len(TASKS) for t in tasks):
        raise ValueError(f"--tasks must be indices 0..{len(TASKS) - 1}, got {args.tasks!r}")
    if any(not 0 <= i < 50 for i in _ints(args.inits)) or not _ints(args.inits):
        raise ValueError(f"--inits must be init states 0..49, got {args.inits!r}")
    bad = [c for c in args.conditions.split(",") if c not in CONDITIONS]
    if bad:
        raise ValueError(f"unknown --conditions {bad}; valid: {', '.join(CONDITIONS)}")
    bad = [m for m in args.methods.split(",") if m not in METHODS]
    if bad:
        raise ValueError(f"unknown --methods {bad}; valid: {', '.join(METHODS)}")
    if any(is_test_init(i) for i in _ints(args.calib_inits)):
        raise ValueError(f"--calib-inits must not be test init states (0-9), got {args.calib_inits!r}")
    _scale(args.action_scale)


def _scale(text: str) -> tuple[float, ...]:
    if text == "nominal":
        return NOMINAL_SCALE
    if text == "fitted":
        return FITTED_SCALE
    vals = tuple(float(v) for v in text.split(","))
    if len(vals) != 6 or not all(np.isfinite(vals)) or any(v <= 0 for v in vals):
        raise ValueError(f"--action-scale must be 'fitted', 'nominal' or six positive numbers, got {text!r}")
    return vals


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


def _policy(path):
    from .policy import LiberoPolicy, load_pretrained

    return LiberoPolicy.load(path) if path else load_pretrained()


def _init_worker(threads: int) -> None:
    import warnings

    import torch

    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(int(threads))
    warnings.filterwarnings("ignore")


def calibrate_job(cfg: dict, task_index: int) -> dict:
    """kappa's gradient norms on one task's calibration episodes (in a worker)."""
    from .rollout import calibrate

    _init_worker(cfg["threads"])
    task, policy = _task(task_index), _policy(cfg["policy"])
    cal, records, norms = calibrate(task, policy, cfg["calib_inits"], "one", cfg["seed"], cfg["noise_seed"], cfg["d_safe"],
                             cfg["action_scale"], cfg["calib_max_steps"])
    return {"norms": norms.tolist(), "kappa": cal.kappa, "n": cal.n_chunks, "nz": cal.n_nonzero,
            "records": [r.to_dict() for r in records]}


def episodes_job(cfg: dict, task_index: int, todo: list) -> int:
    """Run one task's episodes ``todo`` = [(init, condition, method)], appending each record."""
    from .rollout import Nudge, Unguided, run_episode

    _init_worker(cfg["threads"])
    task, policy = _task(task_index), _policy(cfg["policy"])
    planners = {"unguided": Unguided(policy)}
    if cfg["kappa"] is not None:
        planners["nudge"] = Nudge(policy, cfg["rho"], cfg["kappa"], d_safe=cfg["d_safe"],
                                  action_scale=cfg["action_scale"], robot=task.robot)
    path = Path(cfg["out"]) / "episodes" / f"task{task_index}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    for init, cond, method in todo:
        rec = run_episode(task, planners[method], policy, init, cond, cfg["seed"], cfg["noise_seed"],
                          cfg["max_steps"], cfg["exec_steps"]).to_dict()
        rec["method_key"] = method
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if cfg["progress"]:
            print(f"  task {task_index} init {init} {cond:5s} {method:8s} success {rec['success']!s:5s} "
                  f"steps {rec['steps']:3d} contact {rec['contact_steps']:3d} ({rec['seconds']:.0f} s)",
                  file=sys.stderr, flush=True)
    return len(todo)


def _pool(workers: int):
    if workers <= 1:
        return None
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))


def _map(pool, fn, jobs):
    if pool is None:
        return [fn(*j) for j in jobs]
    futs = [pool.submit(fn, *j) for j in jobs]
    return [f.result() for f in futs]


def read_records(out: Path) -> list[dict]:
    recs = []
    for f in sorted((out / "episodes").glob("task*.jsonl")):
        recs.extend(json.loads(line) for line in f.read_text().splitlines() if line.strip())
    return recs


# --------------------------------------------------------------------------- summary
def summarize(records: list[dict]) -> dict:
    """Per (method, condition) and per (method, condition, task): SR %, CR % (control
    steps in contact over all steps), collision episodes %, mean steps, episodes."""
    def agg(rs):
        steps = sum(r["steps"] for r in rs)
        return {"episodes": len(rs), "success": 100.0 * np.mean([r["success"] for r in rs]),
                "coll_rate": 100.0 * sum(r["contact_steps"] for r in rs) / max(steps, 1),
                "coll_ep": 100.0 * np.mean([r["contact_steps"] > 0 for r in rs]),
                "mean_steps": float(np.mean([r["steps"] for r in rs])),
                "plan_ms": float(np.mean([r["plan_ms"] for r in rs]))}

    groups, per_task = {}, {}
    for r in records:
        groups.setdefault((r["method"], r["condition"]), []).append(r)
        per_task.setdefault((r["method"], r["condition"], r["task"]), []).append(r)
    return {"overall": [{"method": m, "condition": c, **agg(rs)} for (m, c), rs in sorted(groups.items())],
            "per_task": [{"method": m, "condition": c, "task": t, **agg(rs)} for (m, c, t), rs in sorted(per_task.items())]}


_COLS = [("Method", "method"), ("Condition", "condition"), ("Episodes", "episodes"), ("SR %", "success"),
         ("CR %", "coll_rate"), ("Coll. Ep. %", "coll_ep"), ("Mean steps", "mean_steps"), ("Plan ms", "plan_ms")]


def tables(summary: dict) -> str:
    from .env import TASKS

    rows = summary["per_task"]
    for r in rows:
        r["task_name"] = f"{r['task']} {TASKS[r['task']].replace('pick_up_the_', '').replace('_and_place_it_in_the_basket', '')}"
    cols = [("Task", "task_name")] + _COLS
    return (markdown_table(summary["overall"], _COLS, floats="{:.1f}") + "\n\nPer task:\n\n"
            + markdown_table(rows, cols, floats="{:.1f}"))


def _command(args: argparse.Namespace) -> str:
    p = argparse.ArgumentParser()
    add_arguments(p)
    default = p.parse_args([])
    parts = ["nudge bench libero"]
    for k, v in vars(args).items():
        if k in vars(default) and v != getattr(default, k):
            flag = "--" + k.replace("_", "-")
            parts.append(flag if v is True else f"{flag} {v}")
    return " ".join(parts)


def write(out: Path, record: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "libero.json").write_text(json.dumps(record, indent=1) + "\n")
    m = record["machine"]
    k = record.get("kappa")
    md = (f"# LIBERO-Object: the policy in closed loop\n\n"
          + (f"**{QUICK_NOTE}.**\n\n" if record.get("quick") else "")
          + f"Command: `{record['command']}`  \n"
          f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, Python {m['python']}, "
          f"torch {m['torch']}, {m['date']}  \n"
          f"Policy: {record['policy']}  \n"
          f"Obstacle seed {record['seed']}, noise seed {record['noise_seed']}, {record['max_steps']} control steps "
          f"at most, {record['exec_steps']} of 10 actions executed per chunk; NUDGE: rho = {record['rho']}, "
          f"kappa = {('%.4g' % k) if k is not None else '-'} ({record.get('kappa_source', '-')}), "
          f"d_safe = {record['d_safe']} m, action scale {record['action_scale']}.  \n"
          f"SR: LIBERO's success check; CR: control steps with robot/target-obstacle contact (MuJoCo) over all "
          f"steps; Coll. Ep.: episodes with any contact. Wall time {record['total_time_s']:.0f} s.\n\n"
          f"{tables(record['summary'])}\n")
    (out / "libero.md").write_text(md)


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    from .policy import pretrained_path

    if args.quick:
        print(QUICK_NOTE, file=sys.stderr)
        tasks, inits, conds, methods = [0], [0, 1], ["one"], list(METHODS)
        calib_inits, calib_max = [10], 200
    else:
        tasks, inits = _ints(args.tasks), _ints(args.inits)
        conds, methods = args.conditions.split(","), args.methods.split(",")
        calib_inits, calib_max = _ints(args.calib_inits), args.max_steps
    policy_path = str(args.policy) if args.policy else None
    if policy_path is None and not pretrained_path().exists():
        raise FileNotFoundError(f"no shipped LIBERO policy at {pretrained_path()}; pass --policy "
                                f"(train one with `nudge bench libero-train`)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = {"policy": policy_path, "threads": args.threads, "seed": args.seed, "noise_seed": args.noise_seed,
           "d_safe": args.d_safe, "rho": args.rho, "action_scale": _scale(args.action_scale),
           "max_steps": args.max_steps, "exec_steps": args.exec_steps, "calib_inits": calib_inits,
           "calib_max_steps": calib_max, "out": str(out), "progress": True, "kappa": args.kappa}
    t0 = time.perf_counter()
    pool = _pool(min(args.workers, len(tasks)))
    try:
        kappa_source = "given" if "nudge" in methods else "not used"
        if "nudge" in methods and args.kappa is None:
            kpath = out / "kappa.json"
            if kpath.exists():
                cfg["kappa"] = json.loads(kpath.read_text())["kappa"]
                kappa_source = f"{kpath.name}, from an earlier run of this folder"
            else:
                res = _map(pool, calibrate_job, [(cfg, t) for t in tasks])
                norms = np.concatenate([np.asarray(r["norms"], dtype=np.float64) for r in res])
                nz = norms[norms > 0]
                if nz.size == 0:
                    raise RuntimeError("kappa: no calibration chunk came within d_safe of an obstacle")
                cfg["kappa"] = float(np.median(nz))
                kappa_source = (f"median of {nz.size} non-zero of {norms.size} chunk gradients, tasks {tasks}, "
                                f"init states {calib_inits}, one obstacle")
                kpath.write_text(json.dumps({"kappa": cfg["kappa"], "source": kappa_source, "d_safe": args.d_safe,
                                             "action_scale": list(cfg["action_scale"])}, indent=1) + "\n")
            print(f"kappa = {cfg['kappa']:.4g} ({kappa_source})", file=sys.stderr)
        done = {(r["task"], r["init"], r["condition"], r["method_key"]) for r in read_records(out)}
        jobs = []
        for t in tasks:
            todo = [(i, c, m) for c in conds for i in inits for m in methods if (t, i, c, m) not in done]
            if todo:
                jobs.append((cfg, t, todo))
        _map(pool, episodes_job, jobs)
    finally:
        if pool is not None:
            pool.shutdown()
        _close_task()
    keep = {(t, i, c, m) for t in tasks for i in inits for c in conds for m in methods}
    records = [r for r in read_records(out) if (r["task"], r["init"], r["condition"], r["method_key"]) in keep]
    summary = summarize(records)
    from .policy import LiberoPolicy

    pol_path = policy_path or str(pretrained_path())
    info = LiberoPolicy.load(pol_path).info
    record = {"command": _command(args), "machine": machine_info(), "quick": bool(args.quick),
              "policy": f"{Path(pol_path).name} ({info.get('num_demos', '?')} demos, {info.get('steps_done', '?')} steps)",
              "seed": args.seed, "noise_seed": args.noise_seed, "max_steps": args.max_steps,
              "exec_steps": args.exec_steps, "rho": args.rho, "kappa": cfg["kappa"], "kappa_source": kappa_source,
              "d_safe": args.d_safe, "action_scale": list(cfg["action_scale"]), "tasks": tasks, "inits": inits,
              "conditions": conds, "methods": methods, "total_time_s": time.perf_counter() - t0,
              "summary": summary, "episodes": records}
    write(out, record)
    if args.quick:
        print(f"{QUICK_NOTE}:")
    print(tables(summary))
    print(f"wrote {out}/libero.json, libero.md", file=sys.stderr)
    return 0
