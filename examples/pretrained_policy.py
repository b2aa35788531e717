"""Guide the shipped sphere-manifold diffusion policy yourself: one state, one box, one chunk.

The same loop you would write for your own policy: build the cost for your robot and
world, take the decoder that matches your actions (here normalized joint deltas), calibrate
kappa on chunks your policy produces near obstacles, and pass the guide to the sampler.
Prints the chunk's clearance and its TCP's distance to the sphere, unguided and guided.

    python examples/pretrained_policy.py
"""

from __future__ import annotations

import torch

import nudge
from nudge.bench.sphere.policy import load_pretrained
from nudge.bench.sphere.task import SphereTask, make_episodes


def main() -> int:
    policy = load_pretrained()                       # DDIM K = 10 over 16 joint deltas
    robot = policy.robot.with_spheres("arm_hand")    # every moving link's spheres
    task = SphereTask()
    ep = make_episodes(policy.robot, task, 64, seed=1)  # starts, goals (boxes unused here)
    box = nudge.world.Box(center=(0.45, 0.0, 0.30), half_extents=(0.05, 0.05, 0.05))  # in the sphere's bottom
    cost = nudge.CollisionCost(robot, box, d_safe=0.02)
    decoder = policy.decoder()                       # normalized deltas -> q_t + cumsum
    q, goal = ep.q_start.float(), ep.p_goal.float()
    noise = torch.randn(64, 16, 7, generator=torch.Generator().manual_seed(0))
    A = policy.sample(q, goal, noise=noise)
    kappa = nudge.calibrate_kappa(cost, decoder, A, q).kappa
    guide = nudge.Guide(cost, decoder, rho=0.15, kappa=kappa)
    A_g = policy.sample(q, goal, guide=guide, noise=noise)
    print(f"kappa = {kappa:.4g}; 64 chunks planned from the benchmark's start states")
    print(f"{'':10s} {'chunks touching (spheres)':>26s} {'min clearance (mm)':>19s} {'TCP off sphere (cm)':>20s}")
    for label, chunk in (("unguided", A), ("NUDGE", A_g)):
        q_traj = decoder(chunk, q)[0]
        d = cost.diagnostics(q_traj)
        touching = int(d.colliding.flatten(1).any(1).sum())
        err = task.sphere_error(policy.robot.ee_pose(q_traj)[..., :3, 3].double()).mean()
        print(f"{label:10s} {touching:>20d} / 64 {1e3 * float(d.min_clearance.min()):>19.1f} {100 * float(err):>20.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
