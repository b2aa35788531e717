"""One NUDGE guide step (decode + FK + SDF + gradient to actions) at H = 50 on the Panda.

Decoders: joint delta, and EEF delta (IK per chunk step), with IK seeded by the previous
denoising step's solution (the decoder's default in a sampler) and seeded from ``q_t``. The baseline in
the same run is the same guide step computed with pytorch_kinematics + autograd
(joint delta; the EEF-delta baseline would need a differentiable IK, which that
library does not provide). The compiled column is for joint deltas only: the IK loop
stays eager (compiling it was only 1.5x faster, docs/ik.md). One CPU thread, best-of-3 median
over repeats.

The Gauss-Newton step (``nudge.GaussNewtonStep``) on the same joint-delta chunks: one
iteration (every step but the last), and two iterations (the last step, ``k = 1``, with
``iters=2``); the "vs the paper's step" column divides by the paper's step on the same
chunks, timed in rounds interleaved with it (best round of three each).

    python benchmarks/bench_guide.py            # full grid, writes benchmarks/results/
    python benchmarks/bench_guide.py --quick    # CI smoke run, prints only
"""

from __future__ import annotations

import torch

import nudge
from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import PkBaseline, bench_args, one_box, time_call, write_results
from nudge.decoders import JointDelta

READY = torch.tensor([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.78])


def joint_delta_case(robot, cost, B, H, gen):
    """A joint-delta chunk near the box, and a guide over it."""
    dec = JointDelta(robot)
    guide = nudge.Guide(cost, dec, w=1e-2)
    q_t = READY + 0.3 * torch.randn(B, 7, generator=gen)
    A = 0.02 * torch.randn(B, H, 7, generator=gen)
    return guide, A, q_t


def gauss_newton_case(robot, cost, B, H, gen, iters=1):
    """The joint-delta case with the Gauss-Newton step rule (``iters`` iterations at ``k = 1``)."""
    guide, A, q_t = joint_delta_case(robot, cost, B, H, gen)
    return nudge.Guide(cost, guide.decoder, w=1e-2, step_rule=nudge.GaussNewtonStep(iters=iters)), A, q_t


def eef_delta_case(robot, cost, B, H, gen, reuse=True):
    """An EEF-delta chunk (base-frame position + axis-angle deltas) and a guide over it.

    ``reuse=True`` is the decoder's default inside a sampler: IK is seeded with the
    previous denoising step's solution (the ``state`` a sampler threads from step to step;
    here the state of one earlier call on the same chunk); ``reuse=False`` seeds every
    step from ``q_t``.
    """
    from nudge.decoders.eef import EEFDelta

    dec = EEFDelta(robot, reuse_solution=reuse)
    guide = nudge.Guide(cost, dec, w=1e-2)
    q_t = READY + 0.3 * torch.randn(B, 7, generator=gen)
    A = torch.cat([0.004 * torch.randn(B, H, 3, generator=gen), 0.01 * torch.randn(B, H, 3, generator=gen)], -1)
    return guide, A, q_t


def baseline_step(baseline: PkBaseline, guide: nudge.Guide, A, q_t):
    """The same joint-delta guide step with pytorch_kinematics FK and autograd."""
    A = A.detach().requires_grad_(True)
    q = q_t.unsqueeze(-2) + torch.cumsum(A, dim=-2)
    _, grad_q, _ = baseline(q)
    (grad_A,) = torch.autograd.grad(q, A, grad_q)
    return A.detach() - guide.weights * grad_A


def main(argv: list[str] | None = None) -> int:
    args = bench_args(__doc__, argv)
    robot = nudge.load_robot("panda")
    world = one_box()
    cost = nudge.CollisionCost(robot, world, d_safe=0.02)
    baseline = PkBaseline(robot, world, 0.02)
    H = 50
    batches = [1] if args.quick else [1, 8, 64]
    repeats = 20 if args.quick else args.repeats
    gen = torch.Generator().manual_seed(0)
    cases = {"joint delta": joint_delta_case,
             "joint delta, Gauss-Newton step": gauss_newton_case,
             "joint delta, Gauss-Newton step, 2 iterations (k = 1)": lambda *a: gauss_newton_case(*a, iters=2)}
    try:
        from nudge.decoders import eef  # noqa: F401

        cases["EEF delta (IK seeded by the previous step)"] = eef_delta_case
        cases["EEF delta (IK seeded from q_t)"] = lambda *a: eef_delta_case(*a, reuse=False)
    except ImportError:
        pass
    rows = []
    for name, make in cases.items():
        for B in batches:
            gen.manual_seed(B)  # the same chunks for every step rule at this B
            guide, A, q_t = make(robot, cost, B, H, gen)
            state = guide(A, q_t, 1, 10)[1].state  # the warm start a sampler hands the next step (None: cold)
            step = lambda: guide(A, q_t, 1, 10, state=state)  # noqa: E731
            t_eager = time_call(step, repeats)
            t_comp = None
            if not args.no_compile and name.startswith("joint delta"):  # the IK loop stays eager (docs/ik.md)
                torch._dynamo.reset()  # a fresh compile per configuration (dynamo caches per code object)
                compiled = torch.compile(lambda a, q: guide(a, q, 1, 10)[0], dynamic=False)
                with torch.inference_mode():  # as guidance runs inside a policy
                    compiled(A, q_t)
                    t_comp = time_call(lambda: compiled(A, q_t), repeats)
            t_base = speedup = None
            if name == "joint delta":
                ours = guide(A, q_t, 1, 10)[0]
                ref = baseline_step(baseline, guide, A, q_t)
                if not torch.allclose(ours, ref, atol=1e-5, rtol=1e-4):
                    raise SystemExit(f"B={B}: guide and baseline disagree by {float((ours - ref).abs().max()):.3g}")
                t_base = time_call(lambda: baseline_step(baseline, guide, A, q_t), max(repeats // 4, 10))
                speedup = t_base / t_eager
            vs_paper = None
            if name.startswith("joint delta, Gauss-Newton"):  # the paper's step on the same chunks, interleaved
                paper = nudge.Guide(cost, guide.decoder, w=guide.weights)
                paper_step = lambda: paper(A, q_t, 1, 10)  # noqa: E731
                ours, theirs = [], []
                for _ in range(3):
                    ours.append(time_call(step, repeats, rounds=1))
                    theirs.append(time_call(paper_step, repeats, rounds=1))
                vs_paper = min(ours) / min(theirs)
            rows.append(dict(decoder=name, H=H, B=B, eager_ms=t_eager, compiled_ms=t_comp,
                             pk_autograd_ms=t_base, speedup_eager=speedup, vs_paper_step=vs_paper))
            print(f"{name:44s} H={H} B={B:3d}  eager {t_eager:7.3f} ms  compiled "
                  f"{'-' if t_comp is None else f'{t_comp:7.3f}'}  baseline "
                  f"{'-' if t_base is None else f'{t_base:7.3f}'}", flush=True)
    cols = [("decoder", "decoder"), ("H", "H"), ("B", "B"), ("guide step eager (ms)", "eager_ms"),
            ("compiled, inference_mode (ms)", "compiled_ms"), ("pytorch_kinematics + autograd (ms)", "pk_autograd_ms"),
            ("speed-up (eager)", "speedup_eager"), ("vs the paper's step (eager)", "vs_paper_step")]
    table = markdown_table(rows, cols)
    print("\n" + table)
    if not args.quick:
        cmd = "python benchmarks/bench_guide.py" + (" --no-compile" if args.no_compile else "")
        write_results(args.out, "bench_guide", dict(command=cmd, machine=machine_info(), threads=1, robot="panda",
                                                    spheres=robot.n_spheres, world=repr(world), repeats=repeats,
                                                    rows=rows), table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
