"""Guided sampling with your own denoiser: nudge's DDIM and flow-matching samplers directly.

A toy "policy" whose clean chunk always sweeps the Panda's hand through a box (the
denoiser pulls every sample toward that chunk). Unguided, every sample collides;
with NUDGE on the last 3 of 10 steps, the chunks clear the box. Prints a table.

    python examples/custom_sampler.py
"""

from __future__ import annotations

import torch

import nudge
from nudge.decoders import JointDelta, Normalizer
from nudge.samplers import DiffusionSchedule, ddim_sample, flow_sample

B, H = 8, 16


def main() -> int:
    robot = nudge.load_robot("panda", spheres="arm_hand")
    world = nudge.world.Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    # Joint deltas of at most 0.1 rad per step, normalized to [-1, 1] as a policy would emit them.
    norm = Normalizer.from_stats({"min": [-0.1] * 7, "max": [0.1] * 7}, "min_max")
    decoder = JointDelta(robot, normalizer=norm)
    q_t = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78]).expand(B, 7)
    delta = torch.zeros(H, 7)
    delta[:, 0] = 1.2 / H  # sweep joint 1 through the box
    demo = norm.normalize(delta)  # the chunk the toy policy has learned, [H, 7]

    sched = DiffusionSchedule.from_betas(100, clip_sample=True)

    def eps_model(x, t, cond):  # exact noise prediction for data concentrated at `demo` (+ small spread)
        a = sched.alphas_cumprod[t[0]]
        var = a * 0.05 ** 2 + (1 - a)
        return (1 - a).sqrt() * (x - a.sqrt() * demo) / var

    def velocity_model(x, t, cond):  # the same data under flow matching: v = E[noise - A0 | x_t]
        s = float(t[0])
        var = (1 - s) ** 2 * 0.05 ** 2 + s ** 2
        r = x - (1 - s) * demo
        return s / var * r - (demo + (1 - s) * 0.05 ** 2 / var * r)

    kappa = nudge.calibrate_kappa(cost, decoder, demo.expand(B, H, 7), q_t).kappa
    guide = nudge.Guide(cost, decoder, rho=0.5, kappa=kappa, schedule=("last", 3))
    print(f"kappa = {kappa:.3g} (median l_inf gradient norm on the demo chunk)")
    # Clearance of the arm's spheres from the box, the smallest over all 8 chunks x 16 steps.
    print(f"{'sampler':8s} {'guidance':9s} {'chunks in contact':>18s} {'min clearance, all chunks (mm)':>31s}")
    for name, sample in (("ddim", lambda **kw: ddim_sample(eps_model, None, q_t, num_steps=10, schedule=sched, **kw)),
                         ("flow", lambda **kw: flow_sample(velocity_model, None, q_t, num_steps=10, **kw))):
        for label, g in (("off", None), ("NUDGE", guide)):
            A = sample(guide=g, generator=torch.Generator().manual_seed(0), shape=(B, H, 7))
            q, _ = decoder(A, q_t)
            diag = cost.diagnostics(q)
            hit = int(diag.colliding.flatten(1).any(1).sum())
            print(f"{name:8s} {label:9s} {hit:>12d} / {B} {1e3 * float(diag.min_clearance.min()):>31.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
