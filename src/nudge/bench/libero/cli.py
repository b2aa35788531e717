"""The LIBERO-Object task's commands (torch-free: argparse and argument checks only).

``nudge bench libero`` (:class:`Bench`, :mod:`.run`), ``libero-demos`` (:class:`Demos`,
:mod:`.demos`), ``libero-train`` (:class:`Train`, :mod:`.train`), the studies behind
docs/libero.md ``libero-check`` (:class:`Check`, :mod:`.check`), ``libero-fidelity``
(:class:`Fidelity`, :mod:`.fidelity`) ``libero-video`` (:class:`Video`, :mod:`.video`) and ``libero-trace`` (:class:`TraceEpisode`, :mod:`.trace`),
and ``nudge demo libero`` (:data:`DEMO`, :mod:`.demo`). Each ``run`` checks what it can
before importing torch or the simulator; the simulator needs the ``libero`` extra, which
the commands name when it is missing.

Init states: every task ships 50 (0..49). 0-9 are the test episodes (the paper's ten per
task; ``nudge bench libero --inits``), 10-49 feed the demonstrations and calibration
(``--calib-inits``, ``libero-demos --inits``), which refuse test init states.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nudge.bench.kit.commands import Command, add_training_arguments, check_count, check_seed, check_writable
from nudge.bench.kit.ranges import parse_flag

from .env import N_INITS, TASKS, TEST_INITS
from .methods import METHODS  # the registry (torch-free): names and descriptions
from .obstacles import CONDITIONS

__all__ = ["COMMANDS", "DEMO", "POLICY_NAMES", "Bench", "Demos", "Train", "Recovery", "Check", "Fidelity",
           "Video", "TraceEpisode", "int_ranges"]

# the shipped policies' short names (policy.SHIPPED; a test keeps the two equal)
POLICY_NAMES = ("default", "dart")
RECOVERY_DIRECTIONS = ("up", "side")  # recovery.DIRECTIONS (a test keeps the two equal)
_TEST = f"{TEST_INITS[0]}-{TEST_INITS[-1]}"  # "0-9"
_INITS_NOTE = (f"each task has init states 0..{N_INITS - 1}: {_TEST} are the test episodes, "
               f"{TEST_INITS[-1] + 1}-{N_INITS - 1} the demonstrations' and calibration's")


def int_ranges(flag: str, text: str, low: int, high: int, what: str) -> list[int]:
    """``"10-19,25"`` -> ``[10, ..., 19, 25]``, each value in ``low..high``
    (:func:`nudge.bench.kit.ranges.parse_flag`: errors name ``flag``)."""
    return parse_flag(flag, text, low, high, what)


def _tasks(flag: str, text: str) -> list[int]:
    """Task indices or names, comma-separated, ranges like 0-4; ``all`` for every task."""
    if text == "all":
        return list(range(len(TASKS)))
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if part in TASKS:
            out.append(TASKS.index(part))
        elif part:
            out.extend(int_ranges(flag, part, 0, len(TASKS) - 1, "the task indices"))
    if not out:
        raise ValueError(f"{flag} {text!r}: give task indices 0..{len(TASKS) - 1} or names")
    return out


class Bench:
    """``nudge bench libero``: arguments here; :class:`.config.RunConfig` checks them once."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("out/libero"), help="output folder (default out/libero)")
        p.add_argument("--policy", default=None,
                       help="checkpoint: a file, or a shipped policy's name, 'default' or 'dart' (default: 'default', "
                            "the policy the committed tables were made with)")
        p.add_argument("--tasks", default=f"0-{len(TASKS) - 1}",
                       help=f"task indices 0..{len(TASKS) - 1}, e.g. 0-9 or 0,3 (default 0-9)")
        p.add_argument("--inits", default=_TEST,
                       help=f"init states of the test episodes, e.g. 0-4 or 0,3 (default {_TEST}: the test "
                            f"episodes, the paper's 100 per cell; 0-4 gives 50); {_INITS_NOTE}, and any of "
                            f"0..{N_INITS - 1} is accepted here")
        p.add_argument("--conditions", default=",".join(CONDITIONS),
                       help=f"obstacle conditions, comma-separated: {', '.join(CONDITIONS)} "
                            f"(default {','.join(CONDITIONS)})")
        p.add_argument("--methods", default="default",
                       help="comma-separated methods run in every condition, or 'default' (each condition's "
                            "own set): " + "; ".join(f"{m.name}: {m.description}" for m in METHODS.values()))
        p.add_argument("--calib-rhos", default="0.5,0.7,0.85",
                       help="rho values tried on calibration episodes for nudge-cal (default 0.5,0.7,0.85)")
        p.add_argument("--verifier-margin", type=float, default=0.02,
                       help="the RAIL-style check's sphere clearance in m (default 0.02: the EEF decoder's p95 "
                            "error over 5 executed steps is about 1.4 cm)")
        p.add_argument("--rho", type=float, default=0.85, help="NUDGE's normalized weight (default 0.85, the paper's)")
        p.add_argument("--d-safe", type=float, default=0.02,
                       help="the cost's margin in m (default 0.02, chosen on calibration episodes among "
                            "0.01 / 0.02 / 0.03)")
        p.add_argument("--kappa", type=float, default=None, help="skip calibration and use this kappa")
        p.add_argument("--calib-inits", default="10,11",
                       help=f"init states for kappa and rho, not test ones (default 10,11; {_INITS_NOTE})")
        p.add_argument("--action-scale", default="fitted",
                       help="the decoder's m and rad per unit action: 'fitted' (the controller's measured gain, "
                            "default), 'nominal' (0.05 x3, 0.5 x3) or six comma-separated numbers")
        p.add_argument("--seed", type=int, default=0, help="obstacle-draw seed (default 0)")
        p.add_argument("--noise-seed", type=int, default=0, help="sampler-noise seed (default 0)")
        p.add_argument("--max-steps", type=int, default=280, help="control steps per episode (default 280, LIBERO's)")
        p.add_argument("--exec-steps", type=int, default=5, help="actions executed per chunk of 10 (default 5)")
        p.add_argument("--workers", type=int, default=1, help="local processes, each running whole tasks (default 1)")
        p.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                       help="run the tasks on Ray instead of local processes: 'auto' (a running cluster, else a "
                            "local instance) or a cluster address; needs the ray extra, and --out on a filesystem "
                            "every node sees")
        p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process (default 1)")
        p.add_argument("--quick", action="store_true",
                       help="1 task, 2 episodes (one obstacle), unguided, NUDGE and NUDGE + verifier: a smoke test "
                            "of the pipeline, not a result")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        check_seed("--seed", args.seed)
        check_seed("--noise-seed", args.noise_seed)
        from .config import RunConfig

        config = RunConfig.from_args(args)  # every value checked once (torch-free), then --out, then the run
        check_writable("--out", config.out)
        from . import run as libero_run

        return libero_run.run(args, config)


class Demos:
    """``nudge bench libero-demos``: the scripted expert's demonstrations (:mod:`.demos`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("data/libero_demos"),
                       help="output folder, one LIBERO-layout HDF5 file per task (default data/libero_demos)")
        p.add_argument("--tasks", default="all",
                       help="LIBERO-Object task indices (0-9) or names, comma-separated, ranges like 0-4 "
                            "(default all)")
        p.add_argument("--inits", default=f"{TEST_INITS[-1] + 1}-{N_INITS - 1}",
                       help=f"init states, e.g. 10-49 or 10,12 (default {TEST_INITS[-1] + 1}-{N_INITS - 1}; "
                            f"{_TEST} are the test episodes and refused)")
        p.add_argument("--variants", type=int, default=1,
                       help="demos per init state, each with its own draw (default 1)")
        p.add_argument("--seed", type=int, default=0, help="random seed of the expert's variation (default 0)")
        p.add_argument("--dart", type=float, default=0.0, metavar="SIGMA",
                       help="DART-style collection: std of an AR(1) disturbance on the executed position deltas "
                            "(LIBERO units, about 1.2 cm per unit and step; e.g. 0.3), the expert labelling its clean "
                            "action (default 0: none)")
        p.add_argument("--dart-rho", type=float, default=0.8, help="the disturbance's AR(1) coefficient (default 0.8)")
        p.add_argument("--pushes", type=float, default=0.0, metavar="P",
                       help="probability per episode of one larger push (3-9 cm, up or sideways) during the carry "
                            "(default 0)")
        p.add_argument("--spread", default="default", choices=("default", "wide"),
                       help="the expert's parameter ranges: default, or wide (carry heights, offsets, speeds, dwell)")
        p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        check_seed("--seed", args.seed)
        import math

        from . import require_libero
        from .demos import demo_path, digest, generate, plan

        for flag, v, lo, hi in (("--dart", args.dart, 0.0, 1.0), ("--dart-rho", args.dart_rho, 0.0, 0.999),
                                ("--pushes", args.pushes, 0.0, 1.0)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{flag} must be in [{lo:g}, {hi:g}], got {v!r}")
        check_count("--workers", args.workers)
        check_count("--variants", args.variants)
        tasks = _tasks("--tasks", args.tasks)
        inits = int_ranges("--inits", args.inits, 0, N_INITS - 1, "the init states")
        plan(tasks, inits, args.variants)  # refuses test init states before anything is built
        check_writable("--out", args.out)
        require_libero()
        from .expert import Collection

        collection = Collection(dart=args.dart, dart_rho=args.dart_rho, pushes=args.pushes, spread=args.spread)
        summary = generate(args.out, tasks, inits, seed=args.seed, workers=args.workers, variants=args.variants,
                           progress=not args.no_progress, collection=collection)
        n_ok = n_fail = 0
        for name, s in summary.items():
            n_ok, n_fail = n_ok + s["ok"], n_fail + s["failed"]
            run = s["ok"] + s["failed"]
            mean_s = sum(s["seconds"]) / run if run else float("nan")
            print(f"{name}: {s['ok']} written, {s['failed']} failed, {s['skipped']} already done"
                  + (f", {mean_s:.1f} s/episode" if run else ""))
        print(f"{n_ok} demonstrations written, {n_fail} failed expert episodes (not written)")
        for t in tasks:
            path = demo_path(args.out, t)
            if path.exists():
                print(f"{path}  sha256 {digest(path)[:16]}")
        return 0


class Train:
    """``nudge bench libero-train``: the flow-matching policy from the demonstrations (:mod:`.train`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--demos", type=Path, default=Path("data/libero_demos"),
                       help="folder (or one file) of nudge bench libero-demos HDF5 files (default data/libero_demos)")
        p.add_argument("--out", type=Path, default=Path("data/libero_policy.safetensors"),
                       help="checkpoint to write; loss log, loss plot and a provenance README beside it "
                            "(default data/libero_policy.safetensors)")
        add_training_arguments(p, steps=20_000, batch=256, hidden=256, lr=3e-4, threads=1)
        p.add_argument("--inits", default=None,
                       help="train on the demos of these init states only, e.g. 10-24 (default: every demo found)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        check_seed("--seed", args.seed)
        import math
        import sys

        for name in ("steps", "batch", "hidden", "depth", "threads"):
            check_count("--" + name, getattr(args, name))
        if not (math.isfinite(args.lr) and args.lr > 0):
            raise ValueError(f"--lr must be > 0, got {args.lr!r}")
        inits = None if args.inits is None else int_ranges("--inits", args.inits, 0, N_INITS - 1, "the init states")
        check_writable("--out", args.out, folder=False)
        from .train import TrainConfig, data_digest, load_demos, train, write_readme

        episodes = load_demos(args.demos, inits)
        if not episodes:
            raise ValueError(f"no demonstrations in {args.demos}" + (f" for init states {args.inits}" if inits else ""))
        files = sorted(Path(args.demos).glob("*.hdf5")) if Path(args.demos).is_dir() else [Path(args.demos)]
        cfg = TrainConfig(steps=args.steps, batch=args.batch, hidden=args.hidden, depth=args.depth, lr=args.lr,
                          seed=args.seed, threads=args.threads)
        prov = {"data": {"files": f"{len(files)} files under {args.demos}", "sha256": data_digest(episodes)}}
        policy = train(episodes, args.out, cfg, progress=not args.no_progress, provenance=prov)
        command = "nudge bench libero-train " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else "nudge bench libero-train"
        readme = write_readme(args.out, policy.info, command)
        print(f"wrote {args.out}, {Path(args.out).with_suffix('.loss.png')}, {readme}")
        return 0


class Recovery:
    """``nudge bench libero-recovery``: success after a displacement at the start of the carry (:mod:`.recovery`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--policies", default=",".join(POLICY_NAMES),
                       help=f"comma-separated checkpoints: files or shipped names ({', '.join(POLICY_NAMES)}); "
                            f"default {','.join(POLICY_NAMES)}")
        p.add_argument("--out", type=Path, default=Path("out/libero_recovery"),
                       help="output folder: episodes/, recovery.json, recovery.md (default out/libero_recovery)")
        p.add_argument("--tasks", default=f"0-{len(TASKS) - 1}", help=f"task indices 0..{len(TASKS) - 1} (default all)")
        p.add_argument("--inits", default=_TEST, help=f"init states (default {_TEST}, the test episodes; {_INITS_NOTE})")
        p.add_argument("--displacements", default="0.05,0.10",
                       help="displacements in m, comma-separated, each in (0, 0.3] (default 0.05,0.10)")
        p.add_argument("--directions", default=",".join(RECOVERY_DIRECTIONS),
                       help=f"comma-separated: up (+z), side (horizontal, left of the way to the basket); "
                            f"default {','.join(RECOVERY_DIRECTIONS)}")
        p.add_argument("--noise-seed", type=int, default=0, help="sampler-noise seed (default 0, the benchmark's)")
        p.add_argument("--max-steps", type=int, default=280, help="control steps per episode (default 280, LIBERO's)")
        p.add_argument("--exec-steps", type=int, default=5, help="actions executed per chunk of 10 (default 5)")
        p.add_argument("--workers", type=int, default=1, help="local processes, each running whole tasks (default 1)")
        p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process (default 1)")

    @staticmethod
    def config(args: argparse.Namespace):
        """The checked :class:`.recovery.RecoveryConfig` fields of the parsed flags (a dict; torch-free)."""
        import math

        policies = [p.strip() for p in str(args.policies).split(",") if p.strip()]
        if not policies:
            raise ValueError(f"--policies {args.policies!r}: give at least one of {', '.join(POLICY_NAMES)} or a file")
        for pol in policies:
            if pol not in POLICY_NAMES and not Path(pol).is_file():
                raise ValueError(f"--policies: {pol!r} is neither a shipped policy ({', '.join(POLICY_NAMES)}) "
                                 f"nor a checkpoint file")
        if len(set(policies)) != len(policies):
            raise ValueError(f"--policies {args.policies!r}: a policy is named twice")
        disp = []
        for part in str(args.displacements).split(","):
            try:
                v = float(part)
            except ValueError:
                raise ValueError(f"--displacements {args.displacements!r}: {part.strip()!r} is not a number (m)") from None
            if not (math.isfinite(v) and 0 < v <= 0.3):
                raise ValueError(f"--displacements: each must be in (0, 0.3] m, got {v!r}")
            disp.append(v)
        dirs = [d.strip() for d in str(args.directions).split(",") if d.strip()]
        bad = [d for d in dirs if d not in RECOVERY_DIRECTIONS]
        if bad or not dirs:
            raise ValueError(f"--directions {args.directions!r}: valid are {', '.join(RECOVERY_DIRECTIONS)}")
        check_count("--max-steps", args.max_steps)
        check_count("--exec-steps", args.exec_steps, 1, 10)
        check_count("--workers", args.workers)
        check_count("--threads", args.threads)
        return dict(out=Path(args.out), policies=tuple(policies),
                    tasks=tuple(int_ranges("--tasks", args.tasks, 0, len(TASKS) - 1, "the task indices")),
                    inits=tuple(int_ranges("--inits", args.inits, 0, N_INITS - 1, "the init states")),
                    displacements=tuple(disp), directions=tuple(dirs), noise_seed=int(args.noise_seed),
                    max_steps=int(args.max_steps), exec_steps=int(args.exec_steps), workers=int(args.workers),
                    threads=int(args.threads))

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        import sys

        fields = Recovery.config(args)
        check_writable("--out", args.out)
        from . import require_libero
        from .recovery import RecoveryConfig, run

        require_libero()
        return run(RecoveryConfig(**fields), command="nudge bench libero-recovery " + " ".join(sys.argv[3:]))


class Check:
    """``nudge bench libero-check``: step timings, FK and ESDF against the simulator, pictures (:mod:`.check`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--task", default="0", help="task index 0-9 or name (default 0)")
        p.add_argument("--figures", type=Path, default=None,
                       help="folder for the PNGs of the conditions (default: no figures)")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        _tasks("--task", args.task)
        if args.figures is not None:
            check_writable("--figures", args.figures)
        from . import require_libero
        from .check import run

        require_libero()
        return run(args)


class Fidelity:
    """``nudge bench libero-fidelity``: the OSC controller's response and the EEF decoder's fidelity (:mod:`.fidelity`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("data/libero_fidelity"),
                       help="folder for fidelity.json and the recorded runs (default data/libero_fidelity)")
        p.add_argument("--figure", type=Path, default=None, help="PNG of the chunk errors (default: none)")
        p.add_argument("--tasks", default="0,2,7", help="task indices, comma-separated (default 0,2,7)")
        p.add_argument("--seed", type=int, default=0, help="random seed of the random-action rollouts (default 0)")
        p.add_argument("--demos", type=Path, default=None,
                       help="also compare chunks over these demos (nudge bench libero-demos --out ...)")
        p.add_argument("--demos-per-task", type=int, default=None,
                       help="at most this many demos per task from --demos (default: all)")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        check_seed("--seed", args.seed)
        _tasks("--tasks", args.tasks)
        if args.demos_per_task is not None:
            check_count("--demos-per-task", args.demos_per_task)
        check_writable("--out", args.out)
        if args.figure is not None:
            check_writable("--figure", args.figure, folder=False)
        from . import require_libero
        from .fidelity import run

        require_libero()
        return run(args)


class Video:
    """``nudge bench libero-video``: one episode per method as a GIF with the planned TCP path (:mod:`.video`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("out/libero"),
                       help="folder for the GIFs; its kappa.json is read unless --kappa is given (default out/libero)")
        p.add_argument("--task", type=int, default=0, help=f"task index 0..{len(TASKS) - 1} (default 0)")
        p.add_argument("--init", type=int, default=0, help=f"init state 0..{N_INITS - 1} (default 0, a test episode)")
        p.add_argument("--condition", default="one", choices=CONDITIONS, help="obstacle condition (default one)")
        p.add_argument("--methods", default="unguided,omniguide,rail,nudge,nudge-verifier",
                       help=f"comma-separated methods of {', '.join(METHODS)} "
                            f"(default unguided,omniguide,rail,nudge,nudge-verifier)")
        p.add_argument("--fps", type=int, default=7, help="GIF frames per second (default 7)")
        p.add_argument("--kappa", type=float, default=None, help="kappa (default: <out>/kappa.json)")
        p.add_argument("--rho", type=float, default=0.85, help="NUDGE's normalized weight (default 0.85, the paper's)")
        p.add_argument("--every", type=int, default=3, help="keep every k-th control step (default 3)")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        _tasks("--task", str(args.task))
        int_ranges("--init", str(args.init), 0, N_INITS - 1, "the init states")
        bad = [m for m in args.methods.split(",") if m not in METHODS]
        if bad:
            raise ValueError(f"--methods: unknown {', '.join(bad)}; valid: {', '.join(METHODS)}")
        check_count("--fps", args.fps)
        check_count("--every", args.every)
        check_writable("--out", args.out)
        from . import require_libero
        from .video import run

        require_libero()
        return run(args)


class TraceEpisode:
    """``nudge bench libero-trace``: one recorded episode re-simulated into a trace file for ``nudge view`` (:mod:`.trace`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--record", type=Path, default=Path("benchmarks/results/libero"),
                       help="a nudge bench libero --out folder (its episodes/task<k>.jsonl; default "
                            "benchmarks/results/libero, the committed run)")
        p.add_argument("--task", type=int, default=0, help=f"task index 0..{len(TASKS) - 1} (default 0)")
        p.add_argument("--init", type=int, default=0, help=f"init state 0..{N_INITS - 1} (default 0)")
        p.add_argument("--condition", default="one", choices=CONDITIONS, help="obstacle condition (default one)")
        p.add_argument("--method", default="nudge", choices=list(METHODS), help="the record's method (default nudge)")
        p.add_argument("--max-distance", type=float, default=0.03,
                       help="keep each replan's ESDF voxels within this distance in m (default 0.03)")
        p.add_argument("--out", type=Path, default=None,
                       help="trace file to write (default out/libero/trace_task<k>_init<i>_<condition>_<method>.npz)")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        import math
        import sys

        _tasks("--task", str(args.task))
        int_ranges("--init", str(args.init), 0, N_INITS - 1, "the init states")
        if not (math.isfinite(args.max_distance) and 0 <= args.max_distance <= 0.2):
            raise ValueError(f"--max-distance must be in 0..0.2 m, got {args.max_distance}")
        out = args.out or Path("out/libero") / f"trace_task{args.task}_init{args.init}_{args.condition}_{args.method}.npz"
        check_writable("--out", out, folder=False)
        from . import require_libero
        from .trace import episode_trace, find_record

        find_record(args.record, args.task, args.init, args.condition, args.method)  # before LIBERO loads
        require_libero()
        from nudge.viz.trace import save_trace

        trace = episode_trace(args.record, args.task, args.init, args.condition, args.method, args.max_distance)
        print(trace.meta["note"], file=sys.stderr)
        print(f"wrote {save_trace(trace, out)} ({out.stat().st_size / 1e3:.0f} kB); open it with: nudge view {out}",
              file=sys.stderr)
        return 0


COMMANDS = (
    Command("libero", "the LIBERO-Object policy in closed loop, every method and obstacle condition: table, JSON",
            "nudge.bench.libero.cli:Bench"),
    Command("libero-demos", "generate LIBERO-Object demonstrations with the scripted expert "
                            "(LIBERO's HDF5 layout; resumable)", "nudge.bench.libero.cli:Demos"),
    Command("libero-train", "train the LIBERO-Object flow-matching policy on the demonstrations",
            "nudge.bench.libero.cli:Train"),
    Command("libero-recovery", "obstacle-free success after a 5 / 10 cm displacement (up, sideways) at the start "
                               "of the carry, per policy: JSON and a table", "nudge.bench.libero.cli:Recovery"),
    Command("libero-check", "where a step's time goes, FK and the ESDF against the simulator, the conditions' "
                            "pictures (docs/libero.md)", "nudge.bench.libero.cli:Check"),
    Command("libero-fidelity", "the OSC controller's response to an action and the EEF decoder's fidelity "
                               "(docs/libero.md)", "nudge.bench.libero.cli:Fidelity"),
    Command("libero-video", "one episode per method as a GIF with the planned TCP path drawn in",
            "nudge.bench.libero.cli:Video"),
    Command("libero-trace", "one recorded episode re-simulated into a trace file for nudge view (robot, obstacles, "
                            "each replan's chunk and ESDF)", "nudge.bench.libero.cli:TraceEpisode"),
)

DEMO = Command("libero", "one NUDGE-guided LIBERO-Object episode with an obstacle, as a GIF (libero extra; "
                         "about a minute)", "nudge.bench.libero.demo")
