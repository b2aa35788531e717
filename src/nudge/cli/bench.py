"""`nudge bench ...`: the task benchmarks' commands.

`nudge bench sphere` runs every method on the sphere-manifold benchmark;
`sphere-demos` and `sphere-train` regenerate its demonstrations and its policy. The
sphere-manifold task is defined for the Panda (its demonstrations, the shipped policy
and the Bullet contact checker are the Panda's), so `--robot` accepts only `panda`
there and says so; a task that runs on other robots takes any built-in name.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ._command import add_command

__all__ = ["add_arguments", "run", "check_positive", "check_fraction"]

SPHERE_ROBOTS = ("panda",)
_ROBOT_HELP = ("robot (default panda; the sphere-manifold task is Panda-only: its demonstrations, the shipped "
               "policy and the contact checker use the Panda's kinematics and meshes)")


def check_positive(name: str, value, minimum=1) -> None:
    """Raise ``ValueError`` naming the option unless ``value`` is finite and ``>= minimum``."""
    if not (math.isfinite(value) and value >= minimum):
        raise ValueError(f"{name} must be >= {minimum:g}, got {value!r}")


def check_fraction(name: str, value: float) -> None:
    """Raise ``ValueError`` naming the option unless ``0 <= value <= 1``."""
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")


def _check_robot(args: argparse.Namespace) -> None:
    if args.robot not in SPHERE_ROBOTS:
        from nudge.robot.model import builtin_robots

        known = builtin_robots()
        what = "a built-in robot, but" if args.robot in known else f"not a built-in robot ({', '.join(known)}), and"
        raise ValueError(f"--robot {args.robot!r} is {what} the sphere-manifold task is Panda-only: "
                         f"use --robot panda (or leave --robot out)")


class _Sphere:
    """``nudge bench sphere``: arguments and validation here, the benchmark in ``bench/sphere/run.py``."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        from nudge.bench.sphere import run as sphere_run

        sphere_run.add_arguments(p)
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from nudge.bench.sphere import run as sphere_run

        _check_robot(args)
        return sphere_run.run(args)


class _Demos:
    """``nudge bench sphere-demos``."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("data/sphere_demos.npz"),
                       help="output file (default data/sphere_demos.npz)")
        p.add_argument("--n", type=int, default=21_760, help="number of demonstrations (default 21,760, the paper's)")
        p.add_argument("--seed", type=int, default=0, help="random seed of starts and goals (default 0)")
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        import nudge
        from nudge.bench.sphere.demos import generate_demos

        _check_robot(args)
        check_positive("--n", args.n)
        demos = generate_demos(nudge.load_robot(args.robot), n=args.n, seed=args.seed)
        demos.save(args.out)
        print(f"wrote {len(demos)} demonstrations ({len(demos.q)} states) to {args.out}")
        return 0


class _Train:
    """``nudge bench sphere-train``."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--demos", type=Path, default=Path("data/sphere_demos.npz"),
                       help="demonstrations from nudge bench sphere-demos (default data/sphere_demos.npz)")
        p.add_argument("--out", type=Path, default=Path("data/sphere_policy.safetensors"),
                       help="checkpoint to write; a loss plot is written beside it (default data/sphere_policy.safetensors)")
        p.add_argument("--steps", type=int, default=30_000, help="optimizer steps (default 30,000)")
        p.add_argument("--batch", type=int, default=512, help="batch size (default 512)")
        p.add_argument("--hidden", type=int, default=512, help="hidden width of the denoiser (default 512)")
        p.add_argument("--depth", type=int, default=4, help="residual blocks of the denoiser (default 4)")
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
        p.add_argument("--state-noise", type=float, default=0.05,
                       help="state-noise augmentation std in rad; 0 = off (default 0.05)")
        p.add_argument("--noise-frac", type=float, default=0.5, help="fraction of samples perturbed (default 0.5)")
        p.add_argument("--recover-steps", type=int, default=8,
                       help="deltas over which a perturbation is taken back (default 8)")
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        import nudge
        from nudge.bench.sphere.demos import Demos
        from nudge.bench.sphere.train import TrainConfig, train

        _check_robot(args)
        for name in ("steps", "batch", "hidden", "depth", "threads", "recover_steps"):
            check_positive("--" + name.replace("_", "-"), getattr(args, name))
        check_positive("--state-noise", args.state_noise, minimum=0)
        check_fraction("--noise-frac", args.noise_frac)
        demos = Demos.load(args.demos)
        cfg = TrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, threads=args.threads,
                          hidden=args.hidden, depth=args.depth, state_noise=args.state_noise,
                          noise_frac=args.noise_frac, recover_steps=args.recover_steps)
        train(nudge.load_robot(args.robot), demos, args.out, cfg)
        print(f"wrote {args.out}, {Path(args.out).with_suffix('.loss.png')}")
        return 0


def _int_list(text: str) -> list[int]:
    """``"10-19,25"`` -> ``[10, ..., 19, 25]``."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


class _LiberoDemos:
    """``nudge bench libero-demos``: the scripted expert's demonstrations (``bench/libero/demos.py``)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("data/libero_demos"),
                       help="output folder, one LIBERO-layout HDF5 file per task (default data/libero_demos)")
        p.add_argument("--tasks", default="all",
                       help="LIBERO-Object task indices (0-9) or names, comma-separated, ranges like 0-4 "
                            "(default all)")
        p.add_argument("--inits", default="10-49",
                       help="init states, e.g. 10-49 or 10,12 (default 10-49; 0-9 are test episodes and refused)")
        p.add_argument("--variants", type=int, default=1,
                       help="demos per init state, each with its own draw (default 1)")
        p.add_argument("--seed", type=int, default=0, help="random seed of the expert's variation (default 0)")
        p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from nudge.bench.libero import require_libero, task_index
        from nudge.bench.libero.demos import digest, demo_path, generate, plan

        check_positive("--workers", args.workers)
        check_positive("--variants", args.variants)
        if args.tasks == "all":
            tasks = list(range(10))
        else:
            tasks = []
            for part in args.tasks.split(","):
                part = part.strip()
                if part and (part[0].isdigit()):
                    tasks.extend(task_index(i) for i in _int_list(part))
                elif part:
                    tasks.append(task_index(part))
        try:
            inits = _int_list(args.inits)
        except ValueError:
            raise ValueError(f"--inits must be integers or ranges like 10-49, got {args.inits!r}") from None
        plan(tasks, inits, args.variants)  # refuses test init states before anything is built
        try:
            require_libero()
        except ImportError as e:  # the missing extra: one line under the usage, not a traceback
            raise ValueError(str(e)) from None
        summary = generate(args.out, tasks, inits, seed=args.seed, workers=args.workers, variants=args.variants,
                           progress=not args.no_progress)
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


class _Libero:
    """``nudge bench libero``: the policy in closed loop, unguided and NUDGE (``bench/libero/run.py``)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        from nudge.bench.libero import run as libero_run

        libero_run.add_arguments(p)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from nudge.bench.libero import run as libero_run

        return libero_run.run(args)  # checks the flags (RunConfig) before it needs the libero extra


class _LiberoTrain:
    """``nudge bench libero-train``: the flow-matching policy from the demonstrations (``bench/libero/train.py``)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--demos", type=Path, default=Path("data/libero_demos"),
                       help="folder (or one file) of nudge bench libero-demos HDF5 files (default data/libero_demos)")
        p.add_argument("--out", type=Path, default=Path("data/libero_policy.safetensors"),
                       help="checkpoint to write; loss log, loss plot and a provenance README beside it "
                            "(default data/libero_policy.safetensors)")
        p.add_argument("--steps", type=int, default=20_000, help="optimizer steps (default 20,000)")
        p.add_argument("--batch", type=int, default=256, help="batch size (default 256)")
        p.add_argument("--hidden", type=int, default=256, help="hidden width of the denoiser (default 256)")
        p.add_argument("--depth", type=int, default=4, help="residual blocks of the denoiser (default 4)")
        p.add_argument("--lr", type=float, default=3e-4, help="peak learning rate (default 3e-4)")
        p.add_argument("--inits", default=None,
                       help="train on the demos of these init states only, e.g. 10-24 (default: every demo found)")
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        import sys

        from nudge.bench.libero.train import TrainConfig, data_digest, load_demos, train, write_readme

        for name in ("steps", "batch", "hidden", "depth", "threads"):
            check_positive("--" + name, getattr(args, name))
        if not (math.isfinite(args.lr) and args.lr > 0):
            raise ValueError(f"--lr must be > 0, got {args.lr!r}")
        inits = None
        if args.inits is not None:
            try:
                inits = _int_list(args.inits)
            except ValueError:
                raise ValueError(f"--inits must be integers or ranges like 10-24, got {args.inits!r}") from None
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``nudge bench`` benchmarks, one sub-command each."""
    sub = parser.add_subparsers(dest="benchmark", metavar="benchmark", required=True)
    add_command(sub, "sphere", "every method on the sphere-manifold benchmark: table, JSON, figures", _Sphere)
    add_command(sub, "sphere-demos", "generate the sphere-manifold task's 21,760 demonstrations", _Demos)
    add_command(sub, "sphere-train", "train the sphere-manifold diffusion policy (DDPM)", _Train)
    add_command(sub, "libero-demos", "generate LIBERO-Object demonstrations with the scripted expert "
                "(LIBERO's HDF5 layout; resumable)", _LiberoDemos)
    add_command(sub, "libero-train", "train the LIBERO-Object flow-matching policy on the demonstrations", _LiberoTrain)
    add_command(sub, "libero", "the LIBERO-Object policy in closed loop, unguided and NUDGE: table, JSON", _Libero)


def run(args: argparse.Namespace) -> int:
    """Never called: each benchmark's own ``run`` is the parsed ``func``."""
    return args.func(args)
