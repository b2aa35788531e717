"""``nudge bench libero``: every method in closed loop on LIBERO-Object.

Episodes are tasks x init states x obstacle condition (``none`` / ``one`` / ``three`` /
``moving``) x method; obstacle draws (``--seed``) and sampler noise (``--noise-seed``) are
identical across methods (:mod:`.rollout`). The methods (:data:`METHODS`; by default each
condition runs the ones of :data:`PLAN`): the policy alone, OmniGuide-style probes and
the RAIL-style ground-truth filter (:mod:`.methods`), NUDGE at ``--rho`` (0.85, the
paper's) and at the rho chosen on calibration episodes, NUDGE + verifier on the ground
truth or on the ESDF, NUDGE with the held object's fitted spheres (:mod:`.held`).

**Calibration** never touches a test episode: kappa from the unguided policy's chunks on
``--calib-inits`` (non-test init states, one obstacle), saved to ``<out>/kappa.json``
unless ``--kappa`` is given; then NUDGE at every ``--calib-rhos`` value on the same init
states with other obstacle draws (obstacle seed ``--seed + 1``), and the rho with the
highest success (ties: the lower contact rate, then the smaller rho) is ``nudge-cal``'s,
saved to ``<out>/rho.json`` with every calibration record.

Each finished episode is appended to ``<out>/episodes/task<k>.jsonl`` at once, with the
settings its method depends on (:func:`settings`); a rerun with the same ``--out`` skips
the episodes already there with the same settings (resumable; a changed ``--d-safe``
reruns the NUDGE cells and keeps the others, and kappa / rho are recalibrated when what
they were calibrated for changed). ``--workers N``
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

from ..kit.report import machine_info, markdown_table
from .policy import FITTED_SCALE, NOMINAL_SCALE

__all__ = ["check_arguments", "run", "summarize", "QUICK_NOTE"]

METHODS = {
    "unguided": "the policy alone",
    "omniguide": "OmniGuide-style: five probes near the EEF, scale 0.4, thresholds 0.2 / 0.1 m, on the same ESDF",
    "rail": "RAIL-style filter on the simulator's ground-truth obstacles (the unguided chunk, checked)",
    "nudge": "NUDGE at --rho (default 0.85, the paper's)",
    "nudge-cal": "NUDGE at the rho chosen on calibration episodes (--calib-rhos)",
    "nudge-verifier": "NUDGE at --rho, then the RAIL-style check on the ground truth",
    "nudge-verifier-esdf": "NUDGE at --rho, then the RAIL-style check on the replan's ESDF",
    "nudge-held": "NUDGE at --rho with the held object's fitted spheres instead of the payload sphere",
}
PLAN = {  # what each condition runs by default (--methods default)
    "none": ("unguided", "nudge"),
    "one": tuple(METHODS),
    "three": ("unguided", "omniguide", "rail", "nudge", "nudge-cal", "nudge-verifier"),
    "moving": ("unguided", "nudge", "nudge-verifier"),
}
QUICK_NOTE = ("quick mode: 1 task, 2 episodes (one obstacle), unguided, NUDGE and NUDGE + verifier: a smoke test of "
              "the pipeline, not a result (the benchmark is `nudge bench libero`)")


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
    bad = [m for m in args.methods.split(",") if m not in METHODS] if args.methods != "default" else []
    if bad:
        raise ValueError(f"unknown --methods {bad}; valid: {', '.join(METHODS)} or 'default'")
    rhos = _floats(args.calib_rhos, "--calib-rhos")
    if not rhos or any(not 0.0 < r < 1.0 for r in rhos):
        raise ValueError(f"--calib-rhos must be values in (0, 1), got {args.calib_rhos!r}")
    if not (np.isfinite(args.verifier_margin) and args.verifier_margin >= 0):
        raise ValueError(f"--verifier-margin must be >= 0 m, got {args.verifier_margin}")
    if any(is_test_init(i) for i in _ints(args.calib_inits)):
        raise ValueError(f"--calib-inits must not be test init states (0-9), got {args.calib_inits!r}")
    _scale(args.action_scale)


def _floats(text: str, flag: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(vals)):
        raise ValueError(f"{flag} must be finite, got {text!r}")
    return vals


def cells(conditions: list[str], methods: str) -> list[tuple[str, str]]:
    """The (condition, method) pairs to run: ``methods`` in every condition, or each
    condition's :data:`PLAN` for ``"default"``."""
    return [(c, m) for c in conditions for m in (PLAN[c] if methods == "default" else methods.split(","))]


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


_SETTINGS = {  # the run settings each method's episodes depend on (beyond policy, seeds and step budget)
    "unguided": (), "omniguide": (), "rail": ("verifier_margin",),
    "nudge": ("rho", "kappa", "d_safe"), "nudge-cal": ("rho_cal", "kappa", "d_safe"),
    "nudge-verifier": ("rho", "kappa", "d_safe", "verifier_margin"),
    "nudge-verifier-esdf": ("rho", "kappa", "d_safe", "verifier_margin"),
    "nudge-held": ("rho", "kappa", "d_safe"),
}
_GLOBAL = ("policy", "max_steps", "exec_steps", "noise_seed", "episode_seed", "action_scale")


def settings(key: str, cfg: dict) -> dict:
    """What episode records of method ``key`` were run with: a resumed run reuses only the
    records whose settings equal the current ones (others stay in the files, unused)."""
    out = {k: cfg[k] for k in _GLOBAL + _SETTINGS[key]}
    out["action_scale"] = [round(float(v), 6) for v in out["action_scale"]]
    for k in ("kappa", "rho", "rho_cal", "d_safe", "verifier_margin"):
        if k in out and out[k] is not None:
            out[k] = round(float(out[k]), 8)
    return out


def make_planner(key: str, cfg: dict, policy, robot):
    """The planner of method ``key`` (:data:`METHODS`) from the run's settings."""
    from .methods import NudgeVerified, OmniGuideStyle, RailStyle
    from .rollout import Nudge, Unguided

    scale, dsafe, k = cfg["action_scale"], cfg["d_safe"], cfg["kappa"]
    if key == "unguided":
        return Unguided(policy)
    if key == "omniguide":
        return OmniGuideStyle(policy, action_scale=scale, robot=robot)
    if key == "rail":
        return RailStyle(policy, cfg["verifier_margin"], action_scale=scale, robot=robot, exec_steps=cfg["exec_steps"])
    if key == "nudge":
        return Nudge(policy, cfg["rho"], k, d_safe=dsafe, action_scale=scale, robot=robot)
    if key == "nudge-cal":
        return Nudge(policy, cfg["rho_cal"], k, d_safe=dsafe, action_scale=scale, robot=robot)
    if key in ("nudge-verifier", "nudge-verifier-esdf"):
        return NudgeVerified(policy, cfg["rho"], k, check="truth" if key == "nudge-verifier" else "esdf",
                             margin=cfg["verifier_margin"], exec_steps=cfg["exec_steps"], d_safe=dsafe,
                             action_scale=scale, robot=robot)
    if key == "nudge-held":
        from .held import HeldObject
        from .robot import libero_robot

        return Nudge(policy, cfg["rho"], k, d_safe=dsafe, action_scale=scale, robot=libero_robot(payload=False),
                     held=HeldObject())
    raise ValueError(f"unknown method {key!r}; valid: {', '.join(METHODS)}")


def episodes_job(cfg: dict, task_index: int, todo: list, path: str | None = None) -> int:
    """Run one task's episodes ``todo`` = [(init, condition, method)], appending each record
    to ``path`` (default ``<out>/episodes/task<k>.jsonl``)."""
    from .rollout import run_episode

    _init_worker(cfg["threads"])
    task, policy = _task(task_index), _policy(cfg["policy"])
    planners = {}
    path = Path(path) if path else Path(cfg["out"]) / "episodes" / f"task{task_index}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    for init, cond, method in todo:
        if method not in planners:
            planners[method] = make_planner(method, cfg, policy, task.robot)
        rec = run_episode(task, planners[method], policy, init, cond, cfg["episode_seed"], cfg["noise_seed"],
                          cfg["max_steps"], cfg["exec_steps"]).to_dict()
        rec["method_key"] = method
        rec["settings"] = settings(method, cfg)
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return len(todo)


def _pool(workers: int):
    if workers <= 1:
        return None
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))


def _map(pool, fn, jobs, progress: tuple | None = None):
    """Run ``fn(*job)`` for every job (in the pool when there is one). ``progress =
    (desc, total, folder)`` shows a bar with an ETA, counting the records appended to
    ``folder``'s ``*.jsonl`` files while the jobs run (a worker appends each episode)."""
    import threading

    bar, stop = None, threading.Event()
    if progress is not None and progress[1] > 0:
        from tqdm import tqdm

        desc, total, folder = progress
        folder = Path(folder)
        count = lambda: sum(len(f.read_text().splitlines()) for f in folder.glob("*.jsonl")) if folder.exists() else 0
        start = count()
        bar = tqdm(total=total, desc=desc, unit="ep", smoothing=0.05, file=sys.stderr)

        def poll():
            while not stop.wait(2.0):
                bar.n = min(count() - start, total)
                bar.refresh()

        threading.Thread(target=poll, daemon=True).start()
    try:
        if pool is None:
            return [fn(*j) for j in jobs]
        futs = [pool.submit(fn, *j) for j in jobs]
        return [f.result() for f in futs]
    finally:
        stop.set()
        if bar is not None:
            bar.n = min(count() - start, total)
            bar.close()


def _read(folder: Path) -> list[dict]:
    recs = []
    for f in sorted(Path(folder).glob("task*.jsonl")):
        recs.extend(json.loads(line) for line in f.read_text().splitlines() if line.strip())
    return recs


def read_records(out: Path) -> list[dict]:
    """Every episode record of a run folder (``<out>/episodes/task<k>.jsonl``)."""
    return _read(Path(out) / "episodes")


# --------------------------------------------------------------------------- summary
def _agg(rs: list[dict]) -> dict:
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
    the mean per-replan timings. Rows are keyed by the method key (:data:`METHODS`) and
    labelled with the planner's name."""
    order = {m: i for i, m in enumerate(METHODS)}
    corder = {c: i for i, c in enumerate(PLAN)}
    groups, per_task, label = {}, {}, {}
    for r in records:
        key = r.get("method_key", r["method"])
        label.setdefault(key, r["method"])
        groups.setdefault((key, r["condition"]), []).append(r)
        per_task.setdefault((key, r["condition"], r["task"]), []).append(r)
    sort = lambda k: (corder.get(k[1], 9), order.get(k[0], 99), k[2:] if len(k) > 2 else ())
    return {"overall": [{"method": label[m], "method_key": m, "condition": c, **_agg(groups[(m, c)])}
                        for (m, c) in sorted(groups, key=sort)],
            "per_task": [{"method": label[m], "method_key": m, "condition": c, "task": t, **_agg(per_task[(m, c, t)])}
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


def _command(args: argparse.Namespace) -> str:
    from .cli import Bench

    p = argparse.ArgumentParser()
    Bench.add_arguments(p)
    default = p.parse_args([])
    parts = ["nudge bench libero"]
    for k, v in vars(args).items():
        if k in vars(default) and v != getattr(default, k):
            flag = "--" + k.replace("_", "-")
            parts.append(flag if v is True else f"{flag} {v}")
    return " ".join(parts)


def write(out: Path, record: dict, figures: bool = True) -> None:
    """``<out>/libero.json`` (everything), ``<out>/libero.md`` (the tables, the paper's
    beside ours, latency, the filters' statistics) and, with ``figures``, the per-task
    bar charts (:mod:`.report`)."""
    from . import results as report

    out.mkdir(parents=True, exist_ok=True)
    (out / "libero.json").write_text(json.dumps(record, indent=1) + "\n")
    m = record["machine"]
    k = record.get("kappa")
    md = (f"# LIBERO-Object: every method in closed loop\n\n"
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


def _calibration_records(folder: Path, cfg: dict) -> list[dict]:
    """The rho-calibration records in ``folder`` (``task<k>_rho<r>.jsonl``) run with the
    current settings, each with its ``rho``."""
    recs = []
    for f in sorted(folder.glob("task*_rho*.jsonl")) if folder.exists() else ():
        rho = float(f.stem.split("_rho")[1])
        want = settings("nudge", {**cfg, "rho": rho, "episode_seed": cfg["seed"] + 1})
        recs.extend({**r, "rho": rho} for r in map(json.loads, f.read_text().splitlines())
                    if r.get("settings") == want)
    return recs


def _calibrate_rho(pool, cfg: dict, tasks: list[int], rhos: list[float], out: Path) -> tuple[float, str, list]:
    """NUDGE at each rho on the calibration episodes (module doc); cached in ``<out>/rho.json``."""
    rpath = out / "rho.json"
    key = {"kappa": cfg["kappa"], "d_safe": cfg["d_safe"], "rhos": list(rhos), "calib_inits": list(cfg["calib_inits"])}
    if rpath.exists():
        saved = json.loads(rpath.read_text())
        if saved.get("for") == key:
            return saved["rho"], f"{rpath.name}, from an earlier run of this folder", saved.get("table", [])
    folder = out / "calibration"
    jobs, total = [], 0
    done = {(r["task"], r["init"], r["rho"]) for r in _calibration_records(folder, cfg)}
    for rho in rhos:
        c = {**cfg, "rho": rho, "episode_seed": cfg["seed"] + 1}
        for t in tasks:
            todo = [(i, "one", "nudge") for i in cfg["calib_inits"] if (t, i, rho) not in done]
            if todo:
                jobs.append((c, t, todo, str(folder / f"task{t}_rho{rho:g}.jsonl")))
                total += len(todo)
    _map(pool, episodes_job, jobs, ("calibrating rho", total, folder))
    recs = _calibration_records(folder, cfg)
    table = []
    for rho in rhos:
        rs = [r for r in recs if r["rho"] == rho and r["task"] in tasks]
        a = _agg(rs)
        table.append({"rho": rho, "episodes": a["episodes"], "success": a["success"], "coll_rate": a["coll_rate"]})
    best = max(table, key=lambda r: (r["success"], -r["coll_rate"], -r["rho"]))
    source = (f"highest SR on {best['episodes']} calibration episodes per value (init states {cfg['calib_inits']}, "
              f"one obstacle, obstacle seed {cfg['seed'] + 1}) among rho = {rhos}")
    rpath.write_text(json.dumps({"rho": best["rho"], "source": source, "table": table, "for": key}, indent=1) + "\n")
    return best["rho"], source, table


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    from .policy import pretrained_path

    if args.quick:
        print(QUICK_NOTE, file=sys.stderr)
        tasks, inits, conds = [0], [0, 1], ["one"]
        todo_cells = [("one", m) for m in ("unguided", "nudge", "nudge-verifier")]
        calib_inits, calib_max = [10], 200
    else:
        tasks, inits, conds = _ints(args.tasks), _ints(args.inits), args.conditions.split(",")
        todo_cells = cells(conds, args.methods)
        calib_inits, calib_max = _ints(args.calib_inits), args.max_steps
    methods = sorted({m for _, m in todo_cells}, key=list(METHODS).index)
    policy_path = str(args.policy) if args.policy else None
    if policy_path is None and not pretrained_path().exists():
        raise FileNotFoundError(f"no shipped LIBERO policy at {pretrained_path()}; pass --policy "
                                f"(train one with `nudge bench libero-train`)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = {"policy": policy_path, "threads": args.threads, "seed": args.seed, "episode_seed": args.seed,
           "noise_seed": args.noise_seed, "d_safe": args.d_safe, "rho": args.rho, "rho_cal": None,
           "action_scale": _scale(args.action_scale), "max_steps": args.max_steps, "exec_steps": args.exec_steps,
           "calib_inits": calib_inits, "calib_max_steps": calib_max, "out": str(out), "kappa": args.kappa,
           "verifier_margin": args.verifier_margin}
    t0 = time.perf_counter()
    pool = _pool(min(args.workers, len(tasks)))
    guided = [m for m in methods if m.startswith("nudge")]
    rho_source, rho_table = "not used", []
    try:
        kappa_source = "given" if guided else "not used"
        if guided and args.kappa is None:
            kpath = out / "kappa.json"
            saved = json.loads(kpath.read_text()) if kpath.exists() else {}
            same = (saved.get("d_safe") == args.d_safe and saved.get("calib_inits", list(calib_inits)) == list(calib_inits)
                    and saved.get("action_scale") == list(cfg["action_scale"]))
            if same:
                cfg["kappa"] = saved["kappa"]
                kappa_source = saved.get("source", f"{kpath.name}, from an earlier run of this folder")
            else:
                print(f"kappa: unguided calibration episodes, tasks {tasks}, init states {calib_inits}", file=sys.stderr)
                res = _map(pool, calibrate_job, [(cfg, t) for t in tasks])
                norms = np.concatenate([np.asarray(r["norms"], dtype=np.float64) for r in res])
                nz = norms[norms > 0]
                if nz.size == 0:
                    raise RuntimeError("kappa: no calibration chunk came within d_safe of an obstacle")
                cfg["kappa"] = float(np.median(nz))
                kappa_source = (f"median of {nz.size} non-zero of {norms.size} chunk gradients, tasks {tasks}, "
                                f"init states {calib_inits}, one obstacle")
                kpath.write_text(json.dumps({"kappa": cfg["kappa"], "source": kappa_source, "d_safe": args.d_safe,
                                             "calib_inits": list(calib_inits),
                                             "action_scale": list(cfg["action_scale"])}, indent=1) + "\n")
            print(f"kappa = {cfg['kappa']:.4g} ({kappa_source})", file=sys.stderr)
        if "nudge-cal" in methods:
            cfg["rho_cal"], rho_source, rho_table = _calibrate_rho(pool, cfg, tasks, _floats(args.calib_rhos, ""), out)
            print(f"nudge-cal: rho = {cfg['rho_cal']:g} ({rho_source})", file=sys.stderr)
            if cfg["rho_cal"] == cfg["rho"]:  # the same planner as nudge: its episodes are nudge's
                todo_cells = [(c, "nudge") if m == "nudge-cal" else (c, m) for c, m in todo_cells]
        have = read_records(out)
        done = {(r["task"], r["init"], r["condition"], r["method_key"]) for r in have
                if r.get("settings") == settings(r["method_key"], cfg)}
        stale = sum(r.get("settings") != settings(r["method_key"], cfg) for r in have if r["method_key"] in METHODS)
        if stale:
            print(f"{stale} episodes in {out / 'episodes'} were run with other settings (d_safe, rho, kappa, ...): "
                  f"kept in the files, not used", file=sys.stderr)
        jobs, total = [], 0
        for t in tasks:
            todo = [(i, c, m) for c, m in dict.fromkeys(todo_cells) for i in inits if (t, i, c, m) not in done]
            if todo:
                jobs.append((cfg, t, todo))
                total += len(todo)
        print(f"{total} episodes to run ({len(done)} already in {out / 'episodes'})", file=sys.stderr)
        _map(pool, episodes_job, jobs, ("libero episodes", total, out / "episodes"))
    finally:
        if pool is not None:
            pool.shutdown()
        _close_task()
    keep = {(t, i, c, m) for t in tasks for i in inits for c, m in todo_cells}
    records = [r for r in read_records(out) if (r["task"], r["init"], r["condition"], r["method_key"]) in keep
               and r.get("settings") == settings(r["method_key"], cfg)]
    if "nudge-cal" in methods and cfg["rho_cal"] == cfg["rho"]:
        cal_conds = {c for c, m in cells(conds, args.methods) if m == "nudge-cal"} if not args.quick else set()
        records += [{**r, "method_key": "nudge-cal", "method": r["method"] + " (calibrated: the same rho)"}
                    for r in records if r["method_key"] == "nudge" and r["condition"] in cal_conds]
    summary = summarize(records)
    from .policy import LiberoPolicy

    pol_path = policy_path or str(pretrained_path())
    info = LiberoPolicy.load(pol_path).info
    record = {"command": _command(args), "machine": machine_info(), "quick": bool(args.quick),
              "policy": f"{Path(pol_path).name} ({info.get('num_demos', '?')} demos, {info.get('steps_done', '?')} steps)",
              "seed": args.seed, "noise_seed": args.noise_seed, "max_steps": args.max_steps,
              "exec_steps": args.exec_steps, "rho": args.rho, "rho_cal": cfg["rho_cal"], "rho_source": rho_source,
              "rho_table": rho_table, "kappa": cfg["kappa"], "kappa_source": kappa_source,
              "d_safe": args.d_safe, "verifier_margin": args.verifier_margin, "action_scale": list(cfg["action_scale"]),
              "tasks": tasks, "inits": inits, "conditions": conds, "methods": methods,
              "total_time_s": time.perf_counter() - t0, "summary": summary, "episodes": records}
    write(out, record)
    if args.quick:
        print(f"{QUICK_NOTE}:")
    print(tables(summary))
    print(f"wrote {out}/libero.json, libero.md", file=sys.stderr)
    return 0
