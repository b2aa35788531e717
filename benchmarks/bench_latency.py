"""Inference latency of a flow-matching policy with and without NUDGE, per stage (paper Sec. 5.4).

The paper's table "UR5 inference latency": pi0 on a UR5, H = 50 joint deltas, 10 Euler
flow-matching steps, guidance on the last 2, eager and compiled. pi0 itself cannot run
here, so the action expert is a stand-in: the shipped sphere policy's network (a residual
FiLM MLP, 3.6 M parameters) at H = 50 x 6 on the built-in UR5e, randomly initialised
(timing does not depend on the weights). What is measured is exactly what NUDGE adds: the
same sampler, noise and network, unguided and guided against a voxel ESDF built from one
640x480 depth frame of a table-top scene, with the arm's wrist 3 mm from an obstacle so
the guide really moves the chunk (the run checks that it does). Median of 30 runs after 5 warm-ups, one CPU
thread, B = 1. The ESDF build is listed too; in deployment it runs in the ESDF server's
process, beside the policy, not in its inference path.

    python benchmarks/bench_latency.py            # eager and compiled, writes benchmarks/results/
    python benchmarks/bench_latency.py --quick    # CI smoke run: eager only, prints only
"""

from __future__ import annotations

import math
import statistics
import time

import torch

import nudge
from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import GRIDS, bench_args, camera_frame, write_results
from nudge.bench.kit.denoiser import ChunkDenoiser
from nudge.decoders import JointDelta
from nudge.samplers import flow_sample
from nudge.world import VoxelESDF


H, STEPS, GUIDED = 50, 10, 2
Q0 = torch.tensor([[math.pi, -1.1, 1.75, -2.15, -1.57, 0.0]])  # UR5e's wrist 3 mm from the scene's obstacles


def median_ms(fn, runs: int, warmup: int = 5) -> float:
    """The paper's protocol: median of ``runs`` timed calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


class Timed:
    """Wraps the network or the guide inside the sampler and adds up its time per run."""

    def __init__(self, fn) -> None:
        self.fn, self.total, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kw):
        t0 = time.perf_counter()
        out = self.fn(*args, **kw)
        self.total += time.perf_counter() - t0
        self.calls += 1
        return out


def loop_stages(denoiser, guides: dict, cond, noise, runs: int) -> dict:
    """Per configuration (name -> guide or None): medians over runs of the loop total, the
    mean network step and the time in guide calls, all measured inside the same sampler
    runs. The configurations take turns run by run, so a slow moment on the machine hits
    them alike."""
    rec = {name: ([], [], []) for name in guides}
    for i in range(5 + runs):
        for name, guide in guides.items():
            net_t = Timed(denoiser)
            guide_t = Timed(guide) if guide is not None else None
            t0 = time.perf_counter()
            flow_sample(net_t, cond, Q0, guide_t, STEPS, noise=noise)
            if i >= 5:
                total, step, guidance = rec[name]
                total.append(time.perf_counter() - t0)
                step.append(net_t.total / net_t.calls)
                guidance.append(guide_t.total if guide_t is not None else 0.0)
    return {name: dict(total=1e3 * statistics.median(t), step=1e3 * statistics.median(st),
                       guidance=1e3 * statistics.median(gu)) for name, (t, st, gu) in rec.items()}


class _Scheduled:
    """A guide callable for compiled graphs: the compiled step only where the guide's own
    schedule gives a weight (one graph per guided step, not one per step)."""

    def __init__(self, guide, fn) -> None:
        self.guide, self.fn = guide, fn

    def __call__(self, A0_hat, q_t, step: int, num_steps: int, state=None):
        return (self.fn(A0_hat, q_t, step) if self.guide.weight(step, num_steps) else A0_hat), None


def main(argv: list[str] | None = None) -> None:
    args = bench_args(__doc__, argv, repeats=30)
    runs = 5 if args.quick else args.repeats
    torch.manual_seed(0)
    robot = nudge.load_robot("ur5e")
    origin, extent = GRIDS["1.6 x 1.6 x 1.2 m"]
    frame = camera_frame()
    t_env = median_ms(lambda: VoxelESDF.from_depth(frame, origin, extent=extent), runs)
    esdf = VoxelESDF.from_depth(frame, origin, extent=extent)

    net = ChunkDenoiser(horizon=H, action_dim=robot.n_q, cond_dim=robot.n_q).eval()
    n_params = sum(p.numel() for p in net.parameters())
    for p in net.parameters():  # random, non-zero weights everywhere (the output layer starts at zero)
        torch.nn.init.normal_(p, std=0.02)
    cond = Q0.clone()
    noise = torch.randn(1, H, robot.n_q, generator=torch.Generator().manual_seed(0))
    decoder = JointDelta(robot, action_scale=0.02)  # normalized actions -> 0.02 rad per unit
    guide = nudge.Guide(nudge.CollisionCost(robot, esdf, d_safe=0.02), decoder, w=1.0, schedule=("last", GUIDED))

    def denoiser(x, t, c):
        return net(x, t, c)

    with torch.inference_mode():
        A0 = flow_sample(denoiser, cond, Q0, None, STEPS, noise=noise)
        # Weight 0 is the unguided sampler, bit for bit: the guided runs differ only by the nudge.
        zero = nudge.Guide(guide.cost, decoder, w=0.0, schedule=("last", GUIDED))
        assert torch.equal(flow_sample(denoiser, cond, Q0, zero, STEPS, noise=noise), A0)
        nudged = flow_sample(denoiser, cond, Q0, guide, STEPS, noise=noise)
        shift = float((nudged - A0).abs().max())
        assert shift > 1e-3, "the scene must put the arm within d_safe of an obstacle, or nothing is nudged"
        eager = loop_stages(denoiser, {False: None, True: guide}, cond, noise, runs)
    compiled = {}
    if not (args.quick or args.no_compile):
        net_c = torch.compile(net, dynamic=False)
        step_c = torch.compile(lambda a, q, k: guide(a, q, step=k, num_steps=STEPS)[0], dynamic=False)
        with torch.inference_mode():
            compiled = loop_stages(lambda x, t, c: net_c(x, t, c),
                                   {"none": None, "eager": guide, "compiled": _Scheduled(guide, step_c)}, cond, noise, runs)

    def row(stage, base, nudged):
        delta = nudged if base is None else None if nudged is None else nudged - base
        return dict(stage=stage, policy_ms=base, nudge_ms=nudged, delta_ms=delta)

    c = compiled.get
    rows = [row("ESDF from one 640x480 depth frame (server process)", None, t_env),
            row(f"Denoising loop ({STEPS} steps), eager", eager[False]["total"], eager[True]["total"]),
            row("  action-expert step, mean", eager[False]["step"], eager[True]["step"]),
            row(f"  guide calls (active on the last {GUIDED} steps)", None, eager[True]["guidance"]),
            row("Total, network compiled, guide eager", (c("none") or {}).get("total"),
                (c("eager") or {}).get("total")),
            row("Total, network and guide compiled", (c("none") or {}).get("total"),
                (c("compiled") or {}).get("total")),
            row(f"  guide calls, compiled (active on the last {GUIDED})", None, (c("compiled") or {}).get("guidance"))]
    cols = [("stage", "stage"), ("flow policy (ms)", "policy_ms"), ("+ NUDGE (ms)", "nudge_ms"), ("delta (ms)", "delta_ms")]
    table = markdown_table(rows, cols)
    print(f"UR5e, H = {H}, {STEPS} flow-matching steps, guidance on the last {GUIDED}; stand-in action expert "
          f"with {n_params / 1e6:.1f} M parameters; median of {runs} runs; the nudge moves the chunk by up to "
          f"{shift:.3f} (normalized units)")
    print(table)
    if not args.quick:
        cmd = "python benchmarks/bench_latency.py" + (" --no-compile" if args.no_compile else "")
        record = dict(command=cmd, machine=machine_info(), threads=1, robot="ur5e", H=H, steps=STEPS,
                      guided_steps=GUIDED, expert_params=n_params, runs=runs, q0=Q0[0].tolist(),
                      max_nudge=shift, rows=rows)
        write_results(args.out, "bench_latency", record, table)


if __name__ == "__main__":
    main()
