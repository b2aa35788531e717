"""``nudge bench ...`` and ``nudge demo``: argument wiring for the task benchmarks."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_bench", "add_demo"]


def _demos(args: argparse.Namespace) -> int:
    import nudge

    from .sphere.demos import generate_demos

    demos = generate_demos(nudge.load_robot("panda"), n=args.n, seed=args.seed)
    demos.save(args.out)
    print(f"wrote {len(demos)} demonstrations ({len(demos.q)} states) to {args.out}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import nudge

    from .sphere.demos import Demos
    from .sphere.train import TrainConfig, train

    cfg = TrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, threads=args.threads,
                      hidden=args.hidden, depth=args.depth, state_noise=args.state_noise,
                      noise_frac=args.noise_frac, recover_steps=args.recover_steps)
    train(nudge.load_robot("panda"), Demos.load(args.demos), args.out, cfg)
    print(f"wrote {args.out}, {Path(args.out).with_suffix('.loss.png')}")
    return 0


def add_bench(sub) -> None:
    from nudge.cli import add_command

    from .sphere import run

    bench = sub.add_parser("bench", help="task benchmarks: the sphere-manifold experiment")
    bsub = bench.add_subparsers(dest="bench", metavar="benchmark")
    bsub.required = True
    add_command(bsub, "sphere", "every method on the sphere-manifold benchmark: table, JSON, figures", run)
    p = bsub.add_parser("sphere-demos", help="generate the 21,760 demonstrations")
    p.add_argument("--out", type=Path, default=Path("data/sphere_demos.npz"))
    p.add_argument("--n", type=int, default=21_760)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_demos)
    p = bsub.add_parser("sphere-train", help="train the sphere-manifold diffusion policy (DDPM)")
    p.add_argument("--demos", type=Path, default=Path("data/sphere_demos.npz"))
    p.add_argument("--out", type=Path, default=Path("data/sphere_policy.safetensors"))
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--hidden", type=int, default=512)
    p.add_argument("--depth", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--state-noise", type=float, default=0.05, help="state-noise augmentation std (rad); 0 = off")
    p.add_argument("--noise-frac", type=float, default=0.5, help="fraction of samples perturbed")
    p.add_argument("--recover-steps", type=int, default=8, help="deltas over which a perturbation is taken back")
    p.set_defaults(func=_train)


def add_demo(sub) -> None:
    from nudge.cli import add_command

    from .sphere import demo

    add_command(sub, "demo", "the shipped policy with and without NUDGE (table + figures, ~5 s)", demo)
