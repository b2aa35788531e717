"""Quick start: whole-body collision cost and its gradient for a Panda chunk.

A joint-delta chunk sweeps the arm through a box. We evaluate the NUDGE collision cost
of the decoded joint trajectory and follow its analytic gradient (what the guide does
inside a sampler, here as plain gradient steps) until the chunk clears the box. Prints a
table and writes a before/after figure.

    python examples/quickstart.py --out out/quickstart.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

import nudge


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/quickstart.png"))
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)

    # The base spheres would touch the floor forever; the "arm_hand" subset leaves them out.
    robot = nudge.load_robot("panda", spheres="arm_hand")
    world = nudge.world.Union([
        nudge.world.Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05)),
        nudge.world.HalfSpace(normal=(0, 0, 1), offset=0.0),  # the floor
    ])
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)

    # A 16-step chunk from a ready pose, sweeping joint 1 across the box.
    q_start = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78], dtype=torch.float64)
    delta = torch.zeros(16, 7, dtype=torch.float64)
    delta[:, 0] = 1.2 / 16
    q_traj = q_start + torch.cumsum(delta, dim=0)

    value0, _ = cost(q_traj)
    diag0 = cost.diagnostics(q_traj)
    q = q_traj.clone()
    with torch.inference_mode():  # the analytic gradient needs no autograd
        for _ in range(args.steps):
            value, grad = cost(q)
            q = q - 2.0 * grad
    diag = cost.diagnostics(q)

    # Clearance: distance of a sphere's surface from the world (box and floor), the smallest over
    # all 16 steps here; the figure shows one step, and its titles give that step's own smallest.
    print(f"{'':18s} {'cost':>10s} {'min clearance, all 16 steps':>28s} {'steps in contact':>17s}")
    for label, v, d in [("chunk", value0, diag0), ("after gradient", cost(q)[0], diag)]:
        print(f"{label:18s} {float(v):10.4f} {1e3 * float(d.min_clearance.min()):25.1f} mm "
              f"{int(d.colliding.any(-1).sum()):>10d} / 16")
    print("links that violated d_safe before:", ", ".join(diag0.violating_links()) or "none")
    print(f"max joint change: {float((q - q_traj).abs().max()):.3f} rad")

    from nudge.viz import plot_scene

    args.out.parent.mkdir(parents=True, exist_ok=True)
    k = int(torch.argmin(diag0.min_clearance))
    titles = [f"chunk step {k + 1} of 16 (its deepest contact)", f"step {k + 1} after following -dC/dq"]
    plot_scene(robot, [q_traj[k], q[k]], world, titles, str(args.out), d_safe=0.03)  # adds "min clearance" of that step
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
