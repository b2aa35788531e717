"""One guided chunk of the shipped sphere policy as a trace file (``nudge view demo``).

The chunk is the one the demo's denoising figure shows: on the demo's scene (the
benchmark's task, episodes of seed 1), the unguided policy is rolled out; in the first
episode whose arm spheres penetrate the box, the chunk is planned again from the state
at the replan that led into that contact, with the rollout's own noise, unguided and
with NUDGE at the demo's settings (:data:`~.demo.DEMO_RHO`, :data:`~.demo.DEMO_KAPPA`,
d_safe 0.02 m, the ``arm_hand`` spheres). :func:`demo_trace` returns it as a
:class:`nudge.viz.trace.RunTrace` (kind ``"chunk"``).
"""

from __future__ import annotations

__all__ = ["demo_trace", "EPISODES"]

EPISODES = 20  # the demo's default episode count: the chunk is picked among these


def demo_trace(rho: float | None = None, kappa: float | None = None, d_safe: float = 0.02):
    """The trace of one guided chunk of the demo (module doc)."""
    import torch

    import nudge
    from nudge.viz.trace import trace_guided_run
    from nudge.world import Box

    from .contact import BoxContactChecker
    from .demo import DEMO_KAPPA, DEMO_RHO
    from .methods import Vanilla, episode_world
    from .policy import load_pretrained
    from .rollout import replan_noise, rollout
    from .task import make_episodes

    rho = DEMO_RHO if rho is None else rho
    kappa = DEMO_KAPPA if kappa is None else kappa
    policy = load_pretrained()
    task, robot = policy.task, policy.robot.with_spheres("arm_hand")
    episodes = make_episodes(policy.robot, task, EPISODES, seed=1, checker=BoxContactChecker())
    res = rollout(Vanilla(policy), episodes, task, policy.robot, seed=0, progress=False)
    cost = nudge.CollisionCost(robot, episode_world(episodes), d_safe=d_safe)
    with torch.inference_mode():
        hit = cost.diagnostics(res.q[:, 1:].float()).min_clearance < 0  # [E, T]
    rows = hit.any(1).nonzero().flatten().tolist()
    e = rows[0] if rows else 0
    first = int(hit[e].nonzero()[0, 0]) + 1 if rows else 1  # 1-based control step of the first penetration
    r = (first - 1) // task.exec_steps
    q0 = res.q[e, r * task.exec_steps].float()[None]
    goal = episodes.p_goal[e:e + 1].float()
    noise = replan_noise(len(episodes), task, policy.robot.n_q, seed=0, r=r)[e:e + 1]
    box = Box(episodes.box_center[e], episodes.box_half[e])
    guide = nudge.Guide(nudge.CollisionCost(robot, box, d_safe=d_safe), policy.decoder(), rho=rho, kappa=kappa)

    def sample(g):
        return policy.sample(q0, goal, guide=g, noise=noise, return_trace=True)

    note = (f"episode {e} of the demo's scene (seed 1), replan {r}: the unguided rollout's spheres first "
            f"penetrate the box at control step {first}" if rows else
            "no episode of the demo's scene has the unguided arm penetrating the box: episode 0, replan 0")
    return trace_guided_run(sample, guide, q0[0], title=f"sphere demo: NUDGE rho={rho:g}, kappa={kappa:.4g}",
                            note=note, spheres="arm_hand")
