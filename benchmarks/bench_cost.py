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

import sys
from pathlib import Path

import torch

import nudge
from nudge.world import Box, Cylinder, Sphere, Union

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import bench_args, machine_info, markdown_table, time_call, write_results  # noqa: E402


def scenes() -> dict:
    """The benchmark's worlds: one box (as in the sphere-manifold task) and a table-top of five."""
    return {"1 box": one_box(), "table-top (5 primitives)": table_top()}


def one_box() -> Box:
    """A 10 cm box in the arm's workspace, like the sphere-manifold benchmark's obstacle."""
    return Box(center=(0.45, 0.05, 0.40), half_extents=(0.05, 0.05, 0.05))


def table_top() -> Union:
    """A table-top scene: table slab, two boxes, a pole and a ball near the arm."""
    return Union([
        Box(center=(0.5, 0.0, -0.02), half_extents=(0.4, 0.6, 0.02)),
        Box(center=(0.45, 0.1, 0.35), half_extents=(0.05, 0.04, 0.06)),
        Box(center=(0.35, -0.3, 0.2), half_extents=(0.06, 0.06, 0.2)),
        Cylinder(center=(0.6, 0.35, 0.3), radius=0.03, half_height=0.3),
        Sphere(center=(0.4, 0.0, 0.6), radius=0.06),
    ])


class PkBaseline:
    """The same cost with pytorch_kinematics FK and autograd."""

    def __init__(self, robot: nudge.Robot, world, d_safe: float):
        import pytorch_kinematics as pk

        urdf = Path(str(nudge.robot.model._builtin_dir("panda") / "panda.urdf")).read_bytes()
        self.chain = pk.build_chain_from_urdf(urdf).to(dtype=torch.float32)
        self.names = self.chain.get_joint_parameter_names()
        self.world, self.d_safe = world, d_safe
        self.links = sorted(set(robot.sphere_links))
        idx = [[i for i, s in enumerate(robot.spheres) if s.link == link] for link in self.links]
        self.order = torch.tensor([i for ids in idx for i in ids])
        self.centers = [torch.tensor([robot.spheres[i].center for i in ids]) for ids in idx]
        self.radii = robot.sphere_radii.float()[self.order]
        self.arm = [self.names.index(n) for n in robot.joint_names]

    def __call__(self, q: torch.Tensor):
        q = q.detach().requires_grad_(True)
        full = torch.full((*q.shape[:-1], len(self.names)), 0.04)
        full = full.index_copy(-1, torch.tensor(self.arm), q)
        fk = self.chain.forward_kinematics(full.reshape(-1, len(self.names)))
        p = torch.cat([fk[link].transform_points(c).reshape(*q.shape[:-1], -1, 3)
                       for link, c in zip(self.links, self.centers)], dim=-2)
        dist = self.world.distance(p)[0]
        value = torch.relu(self.d_safe - dist + self.radii).pow(2).sum((-1, -2))
        (grad,) = torch.autograd.grad(value.sum(), q)
        return value.detach(), grad, self.order


def main(argv: list[str] | None = None) -> int:
    args = bench_args(__doc__, argv)

    robot = nudge.load_robot("panda")
    d_safe = 0.02
    grid = [(16, 1)] if args.quick else [(h, b) for h in (16, 50) for b in (1, 8, 64)]
    repeats = 20 if args.quick else args.repeats
    gen = torch.Generator().manual_seed(0)
    ready = torch.tensor([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.78])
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
