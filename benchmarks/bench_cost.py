"""Collision cost + gradient to joints: nudge (analytic) vs pytorch_kinematics + autograd.

Both sides compute the same number: the hinge-squared cost of SPEC section 3 over the
Panda's full built-in sphere set on a scene of analytic primitives, and its gradient
with respect to every joint of every chunk step. The baseline builds the FK with
pytorch_kinematics, places the same spheres and differentiates with autograd; both
use the same SDF. Values and gradients are checked to agree before timing.

Run (one CPU thread, as SPEC section 8 states)::

    python benchmarks/bench_cost.py            # full grid, writes benchmarks/results/
    python benchmarks/bench_cost.py --quick    # CI smoke run, prints only
"""

from __future__ import annotations

import torch

import nudge
from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import PkBaseline, bench_args, one_box, table_top, time_call, write_results


def scenes() -> dict:
    """The benchmark's worlds: one box (as in the sphere-manifold task) and a table-top of five."""
    return {"1 box": one_box(), "table-top (5 primitives)": table_top()}


def main(argv: list[str] | None = None) -> int:
    args = bench_args(__doc__, argv)

    robot = nudge.load_robot("panda")
    d_safe = 0.02
    grid = [(16, 1)] if args.quick else [(h, b) for h in (16, 50) for b in (1, 8, 64)]
    repeats = 20 if args.quick else args.repeats
    gen = torch.Generator().manual_seed(0)
    ready = robot.pose("ready", dtype=torch.float32)
    rows = []
    for scene_name, world in scenes().items():
        cost = nudge.CollisionCost(robot, world, d_safe=d_safe)
        baseline = PkBaseline(robot, world, d_safe)
        rows += run_scene(scene_name, robot, cost, baseline, not args.no_compile, grid, repeats, ready, gen)
    cols = [("scene", "scene"), ("H", "H"), ("B", "B"), ("nudge eager (ms)", "nudge_eager_ms"),
            ("nudge inference_mode (ms)", "nudge_inference_mode_ms"), ("nudge compiled, inference_mode (ms)", "nudge_compiled_ms"),
            ("pytorch_kinematics + autograd (ms)", "pk_autograd_ms"), ("speed-up (eager)", "speedup_eager")]
    table = markdown_table(rows, cols)
    print("\n" + table)
    if not args.quick:
        cmd = "python benchmarks/bench_cost.py" + (" --no-compile" if args.no_compile else "")
        record = dict(command=cmd, machine=machine_info(), threads=1, robot="panda", spheres=robot.n_spheres,
                      d_safe=d_safe, scenes={k: repr(v) for k, v in scenes().items()}, repeats=repeats, rows=rows)
        write_results(args.out, "bench_cost", record, table)
    for r in [r for r in rows if r["H"] == 50 and r["B"] == 1]:
        print(f"target H=50 B=1, {r['scene']}: {r['nudge_eager_ms']:.3f} ms eager (goal <= 0.5 ms), "
              f"{r['speedup_eager']:.1f}x vs baseline (goal >= 5x)")
    return 0


def run_scene(scene_name, robot, cost, baseline, compiled, grid, repeats, ready, gen) -> list[dict]:
    """Time every (H, B) of ``grid`` on one world; values are checked against the baseline first."""
    rows = []
    for H, B in grid:
        q = ready + 0.4 * torch.randn(B, H, 7, generator=gen)
        v, g = cost(q)
        v_ref, g_ref, _ = baseline(q)
        ok = torch.allclose(v, v_ref, rtol=1e-3, atol=1e-5) and torch.allclose(g, g_ref, rtol=1e-3, atol=1e-4)
        if not ok:
            raise SystemExit(f"H={H} B={B}: nudge and baseline disagree "
                             f"(value err {float((v - v_ref).abs().max()):.3g}, "
                             f"grad err {float((g - g_ref).abs().max()):.3g})")
        t_eager = time_call(lambda: cost(q), repeats)
        with torch.inference_mode():
            t_inf = time_call(lambda: cost(q), repeats)
        t_base = time_call(lambda: baseline(q), max(repeats // 4, 10))
        t_comp = None
        if compiled:  # under inference mode, as guidance runs inside a policy
            # A fresh compile per configuration: dynamo's per-code-object cache (8 entries)
            # would otherwise fill up across scenes and shapes and fall back to eager.
            torch._dynamo.reset()
            compiled_cost = torch.compile(cost.__call__, dynamic=False)
            with torch.inference_mode():
                compiled_cost(q)  # compile outside the timing
                t_comp = time_call(lambda: compiled_cost(q), repeats)
        rows.append(dict(scene=scene_name, H=H, B=B, spheres=robot.n_spheres, nudge_eager_ms=t_eager,
                         nudge_inference_mode_ms=t_inf, nudge_compiled_ms=t_comp, pk_autograd_ms=t_base,
                         speedup_eager=t_base / t_eager, in_contact=float((v > 0).float().mean())))
        print(f"{scene_name:26s} H={H:3d} B={B:3d}  nudge {t_eager:7.3f} ms  (inference_mode {t_inf:7.3f}, compiled "
              f"{'-' if t_comp is None else f'{t_comp:7.3f}'})  pk+autograd {t_base:7.3f} ms  "
              f"-> {t_base / t_eager:5.1f}x", flush=True)
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
