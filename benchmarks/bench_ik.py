"""IK benchmark: success rates, iteration counts and timings of nudge.ik on one CPU thread.

For the Panda and the UR5e:

* accuracy of :func:`nudge.ik.solve_ik` on reachable random targets (FK of random joint
  configurations inside the limits), from warm starts (true joints + U(-0.3, 0.3) rad)
  and from a fixed home pose; "solved" means within 1 mm and 0.01 rad;
* :func:`nudge.ik.solve_ik_sequence` on smooth H = 50 chunks (FK of smooth joint
  paths): parallel from ``q_t``, parallel warm-started with the previous solution of
  a slightly moved chunk (what the guidance loop sees from one denoising step to the
  next), and strictly sequential;
* wall time (median of repeats, float32, ``torch.set_num_threads(1)``; the best of 3 rounds) of one solve
  (batch 1), a batch of 64, a chunk of H = 50, and the implicit gradient
  :func:`nudge.ik.ik_pullback` of a chunk.

Run::

    python benchmarks/bench_ik.py            # writes benchmarks/results/bench_ik.{md,json}
    python benchmarks/bench_ik.py --quick    # fewer targets and repeats, prints only
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

import nudge
from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import time_call, write_results
from nudge.ik import IKConfig, ik_pullback, solve_ik, solve_ik_sequence


HOME = {"panda": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        "ur5e": [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]}
POS_OK, ROT_OK = 1e-3, 1e-2


def random_q(robot, n: int, gen: torch.Generator, dtype) -> torch.Tensor:
    lo, hi = robot.lower_limits.clamp(min=-math.pi), robot.upper_limits.clamp(max=math.pi)
    return (lo + torch.rand(n, robot.n_q, generator=gen, dtype=torch.float64) * (hi - lo)).to(dtype)


def smooth_paths(robot, n: int, H: int, gen: torch.Generator, dtype, amp: float = 0.5) -> torch.Tensor:
    """``[n, H + 1, n_q]`` smooth joint paths inside the limits (row 0 is ``q_t``)."""
    lo, hi = robot.lower_limits.clamp(min=-math.pi), robot.upper_limits.clamp(max=math.pi)
    u = lambda *s: 2 * torch.rand(*s, generator=gen, dtype=torch.float64) - 1  # noqa: E731
    q0 = (lo + hi) / 2 + 0.25 * (hi - lo) * u(n, 1, robot.n_q)
    t = torch.linspace(0, 1, H + 1, dtype=torch.float64)[:, None]
    a, ph = amp * u(n, 1, robot.n_q), math.pi * u(n, 1, robot.n_q)
    return (q0 + a * (torch.sin(math.pi * t + ph) - torch.sin(ph))).clamp(lo, hi).to(dtype)


def shifted(robot, paths: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """The next denoising step's chunk: targets of the path moved by U(-0.02, 0.02) rad per
    joint (constant along the chunk; reachable by construction, a few mm at the EE)."""
    d = 0.02 * (2 * torch.rand(paths.shape[0], 1, robot.n_q, generator=gen, dtype=torch.float64) - 1)
    lo, hi = robot.lower_limits, robot.upper_limits
    return robot.ee_pose((paths[:, 1:] + d.to(paths.dtype)).clamp(lo.to(paths.dtype), hi.to(paths.dtype)))


def stats(res, per_chunk: bool = False) -> dict:
    ok = (res.pos_err < POS_OK) & (res.rot_err < ROT_OK)
    it = res.iterations.amax(-1) if per_chunk else res.iterations
    it = it.double().reshape(-1)
    out = dict(solved=100 * ok.double().mean().item(), converged=100 * res.converged.double().mean().item(),
               it_median=float(it.median()), it_p95=float(it.quantile(0.95)))
    if per_chunk:
        out["chunks_ok"] = 100 * ok.all(-1).double().mean().item()
    return out


def accuracy(robot, n_targets: int, n_chunks: int, gen: torch.Generator, dtype) -> list[dict]:
    rows = []
    q = random_q(robot, n_targets, gen, dtype)
    T = robot.ee_pose(q)
    q_warm = q + 0.3 * (2 * torch.rand(q.shape, generator=gen, dtype=torch.float64) - 1).to(dtype)
    home = torch.tensor(HOME[robot.name], dtype=dtype)
    warm = solve_ik(robot, T, q_warm)
    rows.append(dict(case=f"solve_ik, warm start (+-0.3 rad), {n_targets} targets", **stats(warm)))
    rows.append(dict(case=f"solve_ik, from home, {n_targets} targets", **stats(solve_ik(robot, T, home))))
    paths = smooth_paths(robot, n_chunks, 50, gen, dtype)
    Tc, qt = robot.ee_pose(paths[:, 1:]), paths[:, 0]
    first = solve_ik_sequence(robot, Tc, qt)
    rows.append(dict(case=f"sequence H=50, parallel from q_t, {n_chunks} chunks", **stats(first, True)))
    rows.append(dict(case="sequence H=50, parallel, q_init = previous solution (chunk moved by <= 0.02 rad/joint)",
                     **stats(solve_ik_sequence(robot, shifted(robot, paths, gen), qt, q_init=first.q), True)))
    seq = solve_ik_sequence(robot, Tc, qt, mode="sequential")
    rows.append(dict(case="sequence H=50, sequential", **stats(seq, True)))
    return rows


def timings(robot, repeats: int, gen: torch.Generator, dtype) -> list[dict]:
    n = 10  # average every timing over n different problems
    q = random_q(robot, n, gen, dtype)
    T = robot.ee_pose(q)
    q_warm = q + 0.3 * (2 * torch.rand(q.shape, generator=gen, dtype=torch.float64) - 1).to(dtype)
    home = torch.tensor(HOME[robot.name], dtype=dtype)
    q64 = random_q(robot, 64, gen, dtype)
    T64 = robot.ee_pose(q64)
    q64_warm = q64 + 0.3 * (2 * torch.rand(q64.shape, generator=gen, dtype=torch.float64) - 1).to(dtype)
    paths = smooth_paths(robot, n, 50, gen, dtype)
    Tc, qt = robot.ee_pose(paths[:, 1:]), paths[:, 0]
    prev = [solve_ik_sequence(robot, Tc[i], qt[i]).q for i in range(n)]
    Tc2 = shifted(robot, paths, gen)
    g = torch.randn(n, 50, robot.n_q, generator=gen, dtype=torch.float64).to(dtype)

    def per(fn):  # ms per problem
        return time_call(lambda: [fn(i) for i in range(n)], repeats, warmup=2) / n

    cases = [
        ("solve_ik B=1, warm start", lambda i: solve_ik(robot, T[i], q_warm[i])),
        ("solve_ik B=1, from home", lambda i: solve_ik(robot, T[i], home)),
        ("solve_ik B=64, warm start", lambda i: solve_ik(robot, T64, q64_warm) if i == 0 else None),
        ("sequence H=50 B=1, parallel from q_t", lambda i: solve_ik_sequence(robot, Tc[i], qt[i])),
        ("sequence H=50 B=1, parallel, q_init = previous",
         lambda i: solve_ik_sequence(robot, Tc2[i], qt[i], q_init=prev[i])),
        ("sequence H=50 B=1, sequential", lambda i: solve_ik_sequence(robot, Tc[i], qt[i], mode="sequential")),
        ("ik_pullback H=50 B=1", lambda i: ik_pullback(robot, prev[i], g[i])),
    ]
    rows = []
    for name, fn in cases:
        ms = per(fn) * (n if "B=64" in name else 1)
        rows.append(dict(case=name, ms=ms))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer targets and repeats, no result files")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    dtype = torch.float32
    n_targets, n_chunks = (200, 20) if args.quick else (1000, 100)
    repeats = 5 if args.quick else args.repeats
    acc_rows, time_rows = [], []
    for name in ("panda", "ur5e"):
        robot = nudge.load_robot(name)
        gen = torch.Generator().manual_seed(0)
        acc_rows += [dict(robot=name, **r) for r in accuracy(robot, n_targets, n_chunks, gen, dtype)]
        time_rows += [dict(robot=name, **r) for r in timings(robot, repeats, gen, dtype)]
    acc_cols = [("robot", "robot"), ("case", "case"), ("solved % (1 mm, 0.01 rad)", "solved"),
                ("converged % (1e-4 m, 1e-3 rad)", "converged"), ("chunks all solved %", "chunks_ok"),
                ("iterations median", "it_median"), ("iterations p95", "it_p95")]
    time_cols = [("robot", "robot"), ("case", "case"), ("ms (float32, 1 thread)", "ms")]
    table = (markdown_table(acc_rows, acc_cols) + "\n\nIterations of a chunk are the most any of its steps "
             "took (the batch runs until its slowest step converges; repairs add theirs).\n\n"
             + markdown_table(time_rows, time_cols))
    print("\n" + table)
    if not args.quick:
        record = dict(command="python benchmarks/bench_ik.py", machine=machine_info(), threads=1,
                      dtype="float32", config=repr(IKConfig()), n_targets=n_targets, n_chunks=n_chunks,
                      repeats=repeats, accuracy=acc_rows, timings=time_rows)
        write_results(args.out, "bench_ik", record, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
