"""Distribution preservation with a closed-form Gaussian-mixture denoiser (exact score).

Data: joint-pose chunks of the Panda from two modes, arm swung left (q1 = +0.7) or right
(q1 = -0.7), each N(mu_m, sigma^2 I), equal weights. The denoisers below are the exact
posterior means of that mixture, so any change in the samples comes from guidance alone.

Statistics (N = 512 chunks, common random numbers for guided and unguided, w = 2):
- obstacle between the modes, where only the early, mode-averaged clean estimates reach:
  guiding the last 3 of 10 steps, the fraction in the left mode stays within 3 binomial
  standard errors of the unguided fraction (sd = sqrt(0.25 / N) ~ 0.022) and each mode's
  mean within 3 standard errors (sigma / sqrt(N_m) ~ 0.002 rad) of the unguided mean.
  Guiding all 10 steps keeps the proportions within the same bound, but the early nudges
  of the averaged estimate move the mode means by up to ~0.6 sigma (measured: 18 mrad for
  DDIM, 5 mrad for flow matching), so for that schedule only proportions are asserted;
- obstacle over the left mode: the fraction of chunks in contact drops from about half
  to under 5%, with either schedule.

Every test runs for the paper's step and for the Gauss-Newton step
(``nudge.GaussNewtonStep(gain=2, iters=2)``, the same ``w`` as its cap).
"""

from __future__ import annotations

import math

import pytest
import torch

import nudge
from nudge.decoders import JointPose
from nudge.samplers import DiffusionSchedule, ddim_sample, flow_sample
from nudge.world import Box
from tests.conftest import READY as READY_POSE, seeded

N, H, SIGMA = 512, 2, 0.03
READY = torch.tensor(READY_POSE, dtype=torch.float64)


def _modes():
    mus = []
    for q1 in (0.7, -0.7):
        mu = READY.clone()
        mu[0] = q1
        mus.append(mu.expand(H, 7))
    return torch.stack(mus)  # [M, H, 7]


MU = _modes()


def _posterior(x, scale, var):
    """Mode weights of x ~ sum_m N(scale * mu_m, var I)."""
    d2 = ((x[:, None] - scale * MU[None]) ** 2).sum((-1, -2))  # [N, M]
    return torch.softmax(-d2 / (2 * var), dim=-1)


class GmmEps:
    def __init__(self, sched):
        self.abar = sched.alphas_cumprod.double()

    def __call__(self, x, t, cond):
        a = self.abar[t[0]]
        var = a * SIGMA ** 2 + (1 - a)
        w = _posterior(x, a.sqrt(), var)
        score = -(w[..., None, None] * (x[:, None] - a.sqrt() * MU[None])).sum(1) / var
        return -(1 - a).sqrt() * score


def gmm_velocity(x, t, cond):
    t = float(t[0])
    var = (1 - t) ** 2 * SIGMA ** 2 + t ** 2
    w = _posterior(x, 1 - t, var)
    r = x[:, None] - (1 - t) * MU[None]
    e_a0 = MU[None] + (1 - t) * SIGMA ** 2 / var * r
    e_n = t / var * r
    return (w[..., None, None] * (e_n - e_a0)).sum(1)


def _run(kind, guide):
    robot_q = READY.expand(N, 7)
    noise = torch.randn(N, H, 7, generator=seeded(11), dtype=torch.float64)
    if kind == "ddim":
        sched = DiffusionSchedule.from_betas(100, clip_sample=False)
        return ddim_sample(GmmEps(sched), None, robot_q, guide, 10, schedule=sched, noise=noise)
    return flow_sample(gmm_velocity, None, robot_q, guide, 10, noise=noise)


STEPS = {"paper": None, "gauss-newton": nudge.GaussNewtonStep(gain=2.0, iters=2)}


def _hand(panda, q1):
    q = READY.clone()
    q[0] = q1
    return panda.ee_pose(q)[:3, 3]


def _box_at(p):
    return Box(center=tuple(p.tolist()), half_extents=(0.05, 0.05, 0.05))


def _stats(A):
    left = A[:, 0, 0] > 0
    return left, float(left.double().mean())


@pytest.mark.parametrize("step", list(STEPS))
@pytest.mark.parametrize("schedule", [("last", 3), "all"])
@pytest.mark.parametrize("kind", ["ddim", "flow"])
def test_obstacle_between_modes_keeps_proportions_and_means(panda, kind, schedule, step):
    world = _box_at(_hand(panda, 0.0))  # where the averaged estimate of early steps reaches
    guide = nudge.Guide(nudge.CollisionCost(panda, world, d_safe=0.03), JointPose(panda), w=2.0,
                        schedule=schedule, step_rule=STEPS[step])
    bare, guided = _run(kind, None), _run(kind, guide)
    assert not torch.equal(bare, guided), "the obstacle must be touched during sampling"
    left_b, p_b = _stats(bare)
    left_g, p_g = _stats(guided)
    assert abs(p_g - p_b) <= 3 * math.sqrt(0.25 / N), (p_b, p_g)
    if schedule == "all":
        return  # means move by up to ~0.6 sigma (module doc)
    for mask_b, mask_g in ((left_b, left_g), (~left_b, ~left_g)):
        m_b, m_g = bare[mask_b].mean(0), guided[mask_g].mean(0)
        se_m = SIGMA / math.sqrt(int(mask_g.sum()))
        assert float((m_g - m_b).abs().max()) <= 3 * se_m, float((m_g - m_b).abs().max())


@pytest.mark.parametrize("step", list(STEPS))
@pytest.mark.parametrize("schedule", [("last", 3), "all"])
@pytest.mark.parametrize("kind", ["ddim", "flow"])
def test_obstacle_over_a_mode_is_left(panda, kind, schedule, step):
    world = _box_at(_hand(panda, 0.7))
    cost = nudge.CollisionCost(panda, world, d_safe=0.0)
    guide = nudge.Guide(nudge.CollisionCost(panda, world, d_safe=0.03), JointPose(panda), w=2.0,
                        schedule=schedule, step_rule=STEPS[step])
    bare, guided = _run(kind, None), _run(kind, guide)
    hit_b = float((cost(bare)[0] > 0).double().mean())
    hit_g = float((cost(guided)[0] > 0).double().mean())
    assert hit_b > 0.4, hit_b
    assert hit_g < 0.05, hit_g
