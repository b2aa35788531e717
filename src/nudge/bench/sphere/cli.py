"""The sphere-manifold task's commands (torch-free: argparse and argument checks only).

``nudge bench sphere`` (:class:`Bench`: every method, the paper's table, figures;
:mod:`.run`), ``nudge bench sphere-demos`` (:class:`Demos`: the demonstrations;
:mod:`.demos`), ``nudge bench sphere-train`` (:class:`Train`: the policy; :mod:`.train`) and
``nudge demo sphere`` (:data:`DEMO`, :mod:`.demo`). Each ``run`` checks every argument
before importing torch, so a bad value is a one-line error in well under a second. The
task is defined for the Panda (its demonstrations, the shipped policy and the Bullet
contact checker are the Panda's), so ``--robot`` accepts only ``panda`` and says so.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nudge.bench.kit.commands import (Command, add_training_arguments, check_count, check_fraction, check_seed,
                                      check_writable)

__all__ = ["COMMANDS", "DEMO", "Bench", "Demos", "Train", "SPHERE_ROBOTS", "MAX_EPISODES"]

SPHERE_ROBOTS = ("panda",)
MAX_EPISODES = 100_000  # test or calibration episodes of one run (200 is the benchmark)
_ROBOT_HELP = ("robot (default panda; the sphere-manifold task is Panda-only: its demonstrations, the shipped "
               "policy and the contact checker use the Panda's kinematics and meshes)")


def _check_robot(args: argparse.Namespace) -> None:
    if args.robot not in SPHERE_ROBOTS:
        from nudge.robot.model import builtin_robots

        known = builtin_robots()
        what = "a built-in robot, but" if args.robot in known else f"not a built-in robot ({', '.join(known)}), and"
        raise ValueError(f"--robot {args.robot!r} is {what} the sphere-manifold task is Panda-only: "
                         f"use --robot panda (or leave --robot out)")


class Bench:
    """``nudge bench sphere``: arguments and checks here, the benchmark in :mod:`.run`."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("out/sphere"), help="output folder (default out/sphere)")
        p.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
        p.add_argument("--calibration", type=int, default=200,
                       help="calibration episodes for kappa, rho and the Gauss-Newton step (default 200)")
        p.add_argument("--seed", type=int, default=1, help="test-episode seed (default 1)")
        p.add_argument("--policy", type=Path, default=None, help="checkpoint (default: the shipped one)")
        p.add_argument("--quick", action="store_true",
                       help="8 test and 8 calibration episodes, no rho sweep: a smoke test of the pipeline (CI), "
                            "not a result")
        p.add_argument("--no-figures", action="store_true", help="write the table and JSON only")
        p.add_argument("--redraw-figures", action="store_true",
                       help="redraw the figures from <out>/sphere.json without rerunning the benchmark (the methods "
                            "roll out again; contact is re-checked, against the record, on the drawn episodes only)")
        p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def check_arguments(args: argparse.Namespace) -> None:
        """Raise ``ValueError`` with a one-line message for arguments the benchmark cannot run."""
        _check_robot(args)
        check_count("--episodes", args.episodes, maximum=MAX_EPISODES)
        check_count("--calibration", args.calibration, maximum=MAX_EPISODES)
        check_count("--threads", args.threads)
        check_seed("--seed", args.seed)
        if args.quick and (args.episodes != 200 or args.calibration != 200):
            raise ValueError("--quick runs 8 test and 8 calibration episodes; give either --quick or "
                             "--episodes/--calibration")
        if args.redraw_figures and (args.quick or args.no_figures):
            raise ValueError("--redraw-figures redraws the figures of the run in --out; it takes neither --quick "
                             "nor --no-figures")
        if args.redraw_figures and not (args.out / "sphere.json").is_file():
            raise ValueError(f"--redraw-figures needs {args.out / 'sphere.json'} (a finished run); "
                             f"run `nudge bench sphere --out {args.out}` first")
        check_writable("--out", args.out)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        Bench.check_arguments(args)
        from . import run

        return run.run(args)


class Demos:
    """``nudge bench sphere-demos``: the demonstrations (:mod:`.demos`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, default=Path("data/sphere_demos.npz"),
                       help="output file (default data/sphere_demos.npz)")
        p.add_argument("--n", type=int, default=21_760, help="number of demonstrations (default 21,760, the paper's)")
        p.add_argument("--seed", type=int, default=0, help="random seed of starts and goals (default 0)")
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        _check_robot(args)
        check_count("--n", args.n, maximum=10_000_000)
        check_seed("--seed", args.seed)
        check_writable("--out", args.out, folder=False)
        import nudge
        from .demos import generate_demos

        demos = generate_demos(nudge.load_robot(args.robot), n=args.n, seed=args.seed)
        demos.save(args.out)
        print(f"wrote {len(demos)} demonstrations ({len(demos.q)} states) to {args.out}")
        return 0


class Train:
    """``nudge bench sphere-train``: the DDPM policy (:mod:`.train`)."""

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--demos", type=Path, default=Path("data/sphere_demos.npz"),
                       help="demonstrations from nudge bench sphere-demos (default data/sphere_demos.npz)")
        p.add_argument("--out", type=Path, default=Path("data/sphere_policy.safetensors"),
                       help="checkpoint to write; a loss plot is written beside it "
                            "(default data/sphere_policy.safetensors)")
        add_training_arguments(p, steps=30_000, batch=512, hidden=512, threads=2)
        p.add_argument("--state-noise", type=float, default=0.05,
                       help="state-noise augmentation std in rad; 0 = off (default 0.05)")
        p.add_argument("--noise-frac", type=float, default=0.5, help="fraction of samples perturbed (default 0.5)")
        p.add_argument("--recover-steps", type=int, default=8,
                       help="deltas over which a perturbation is taken back (default 8)")
        p.add_argument("--robot", default="panda", help=_ROBOT_HELP)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        _check_robot(args)
        for name in ("steps", "batch", "hidden", "depth", "threads", "recover_steps"):
            check_count("--" + name.replace("_", "-"), getattr(args, name))
        check_count("--state-noise", args.state_noise, minimum=0)
        check_fraction("--noise-frac", args.noise_frac)
        check_seed("--seed", args.seed)
        check_writable("--out", args.out, folder=False)
        import nudge
        from .demos import Demos as DemoSet
        from .train import TrainConfig, train

        demos = DemoSet.load(args.demos)
        cfg = TrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, threads=args.threads,
                          hidden=args.hidden, depth=args.depth, state_noise=args.state_noise,
                          noise_frac=args.noise_frac, recover_steps=args.recover_steps)
        train(nudge.load_robot(args.robot), demos, args.out, cfg)
        print(f"wrote {args.out}, {Path(args.out).with_suffix('.loss.png')}")
        return 0


COMMANDS = (
    Command("sphere", "every method on the sphere-manifold benchmark: table, JSON, figures",
            "nudge.bench.sphere.cli:Bench"),
    Command("sphere-demos", "generate the sphere-manifold task's 21,760 demonstrations",
            "nudge.bench.sphere.cli:Demos"),
    Command("sphere-train", "train the sphere-manifold diffusion policy (DDPM)", "nudge.bench.sphere.cli:Train"),
)

DEMO = Command("sphere", "the shipped sphere-manifold policy unguided and with NUDGE: a table and two figures "
                         "(seconds)", "nudge.bench.sphere.demo",
               description="The shipped sphere-manifold policy on 20 episodes of the benchmark's scene, unguided "
                           "and with NUDGE at the benchmark's chosen rho and kappa: prints a table, writes two "
                           "figures.")
