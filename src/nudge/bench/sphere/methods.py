"""The methods the sphere benchmark compares, each a :class:`~nudge.bench.kit.planner.Planner`.

``Vanilla`` samples the policy unguided; ``Nudge`` samples it with a :class:`nudge.Guide`
(whole-body spheres, the episode's box, constant ``rho`` on every denoising step; the
paper's step or a :class:`nudge.GaussNewtonStep`); ``NudgeVerified`` is
:class:`nudge.NudgeVerifier`: the guided chunk, checked, with the RAIL-style fallback only
where it fails. The baselines of SPEC section 6 are in :mod:`nudge.baselines` and are
wrapped here the same way.

Every method is built once per configuration and run on a batch of episodes:
``begin(episodes)`` builds the episodes' world (and resets per-episode state),
``plan((q [E, 7], p_goal [E, 3]), noise [E, H, 7]) -> deltas [E, H, 7]`` at every replan
(the observation is :class:`~nudge.bench.sphere.rollout.Observation`), ``stats()`` the
counts stored with the records (``rejected_chunks`` of the filters).
"""

from __future__ import annotations

import torch

import nudge
from nudge.baselines import PostProjection, omniguide_style
from nudge.safety import SafetyFilter
from .box_per_row import BoxPerRow
from .policy import SpherePolicy
from .task import Episodes

__all__ = ["Vanilla", "Nudge", "NudgeVerified", "PostProjected", "OmniGuideStyle", "RailStyle", "episode_world",
           "step_name"]


def _deltas(q: torch.Tensor, q_traj: torch.Tensor) -> torch.Tensor:
    """Joint path ``q_traj [E, H, 7]`` planned from ``q [E, 7]`` -> the deltas that execute it."""
    return torch.diff(torch.cat([q[:, None], q_traj], dim=1), dim=1)


def episode_world(episodes: Episodes) -> BoxPerRow:
    """Each episode's box as one per-row SDF (float64 masters)."""
    return BoxPerRow(episodes.box_center, episodes.box_half)


class Vanilla:
    """The unguided policy."""

    name = "Vanilla"

    def __init__(self, policy: SpherePolicy) -> None:
        self.policy = policy

    def begin(self, episodes: Episodes) -> None:
        pass

    def plan(self, obs, noise):
        q, p_goal = obs
        return self.policy.deltas(self.policy.sample(q, p_goal, noise=noise))

    def stats(self) -> dict:
        return {}


def step_name(step: nudge.GaussNewtonStep | None) -> str:
    """A short table label of a step rule ("" for the paper's)."""
    if step is None:
        return ""
    parts = [f"gain {step.gain:g}"] + ([f"tr {step.trust_region:g}"] if step.trust_region != float("inf") else []) \
        + ([f"{step.iters} it"] if step.iters > 1 else [])
    return f" GN ({', '.join(parts)})"


class Nudge:
    """NUDGE: the guided DDIM sampler with ``rho`` fixed across the 10 denoising steps.

    Args:
        policy: the benchmark policy.
        rho: normalized guidance scale in [0, 1).
        kappa: calibration factor (``nudge.calibrate_kappa`` on the calibration episodes).
        d_safe: safety margin of the hinge (metres).
        spheres: which sphere subset of the Panda guides (default "arm_hand": every
            moving link; the base spheres cannot move).
        step_rule: the guide's step rule (None: the paper's; or a :class:`nudge.GaussNewtonStep`).
    """

    def __init__(self, policy: SpherePolicy, rho: float, kappa: float, d_safe: float = 0.02,
                 spheres: str = "arm_hand", schedule="all", step_rule: nudge.GaussNewtonStep | None = None) -> None:
        self.policy, self.rho, self.kappa, self.d_safe, self.schedule = policy, rho, kappa, d_safe, schedule
        self.step_rule = step_rule
        self.robot = policy.robot.with_spheres(spheres)
        self.name = f"NUDGE{step_name(step_rule)} rho={rho:g}" if isinstance(rho, (int, float)) else f"NUDGE{step_name(step_rule)} rho={list(rho)}"
        self.guide = None

    def begin(self, episodes: Episodes) -> None:
        cost = nudge.CollisionCost(self.robot, episode_world(episodes), d_safe=self.d_safe)
        self.guide = nudge.Guide(cost, self.policy.decoder(), rho=self.rho, kappa=self.kappa, schedule=self.schedule,
                                 step_rule=self.step_rule)

    def plan(self, obs, noise):
        q, p_goal = obs
        return self.policy.deltas(self.policy.sample(q, p_goal, guide=self.guide, noise=noise))

    def stats(self) -> dict:
        return {}


class NudgeVerified(Nudge):
    """NUDGE + verifier (:class:`nudge.NudgeVerifier`): the guided chunk, checked as RAIL-style checks it.

    The check is the RAIL-style one (the ``arm_hand`` spheres against the episode's box with
    a ``margin``, two interpolated configurations between steps, on the path the robot
    executes under its velocity limit), with the margin relative to where the robot stands
    (``relative``: ``min(margin, clearance at q_t)``; 8% of the calibration episodes start
    inside the 1 cm sphere margin without touching the box, and the absolute check would
    freeze them); a chunk that fails gets the fallback (``"backup"``: the verified tail of
    the last safe plan, then a hold; or ``"prefix"``). Arguments as :class:`Nudge`, plus
    ``margin``, ``fallback`` and ``relative`` (:class:`nudge.safety.SafetyFilter`).
    """

    def __init__(self, policy: SpherePolicy, rho: float, kappa: float, d_safe: float = 0.02, margin: float = 0.01,
                 spheres: str = "arm_hand", schedule="all", step_rule: nudge.GaussNewtonStep | None = None,
                 fallback: str = "backup", relative: bool = True) -> None:
        super().__init__(policy, rho, kappa, d_safe, spheres, schedule, step_rule)
        self.margin, self.fallback, self.relative = margin, fallback, relative
        self.name = f"NUDGE{step_name(step_rule)} rho={rho:g} + verifier"

    def begin(self, episodes: Episodes) -> None:
        super().begin(episodes)
        check = SafetyFilter(self.robot, episode_world(episodes), margin=self.margin,
                             max_step=self.policy.task.max_joint_step(self.robot), fallback=self.fallback,
                             relative=self.relative)
        self.verifier = nudge.NudgeVerifier(self.guide, check)
        self.backup, self.executed, self.rejected = None, 0, 0

    def plan(self, obs, noise):
        q, p_goal = obs
        A = self.policy.sample(q, p_goal, guide=self.guide, noise=noise)
        out, verdict = self.verifier(A, q, self.executed, self.backup)
        self.backup, self.executed = verdict.backup, self.policy.task.exec_steps
        self.rejected += int(verdict.fallback.sum())
        return _deltas(q, out)

    def stats(self) -> dict:
        return {"rejected_chunks": self.rejected}


class PostProjected:
    """Post-Projection: the unguided chunk, its joints then projected out of collision."""

    name = "Post-Projection"

    def __init__(self, policy: SpherePolicy, d_safe: float = 0.02, steps: int = 100, lr: float = 1.0,
                 spheres: str = "arm_hand") -> None:
        self.policy, self.d_safe, self.steps, self.lr = policy, d_safe, steps, lr
        self.robot = policy.robot.with_spheres(spheres)

    def begin(self, episodes: Episodes) -> None:
        cost = nudge.CollisionCost(self.robot, episode_world(episodes), d_safe=self.d_safe)
        self.proj = PostProjection(cost, steps=self.steps, lr=self.lr)

    def plan(self, obs, noise):
        q, p_goal = obs
        q_traj = self.policy.decoder()(self.policy.sample(q, p_goal, noise=noise), q)[0]
        q_proj = self.proj.project(q_traj)
        return _deltas(q, q_proj)

    def stats(self) -> dict:
        return {}


class OmniGuideStyle:
    """OmniGuide-style guidance: EEF + four wrist probe points (:func:`nudge.baselines.omniguide_style`)."""

    name = "OmniGuide-style"

    def __init__(self, policy: SpherePolicy, scale: float = 0.4) -> None:
        self.policy, self.scale = policy, scale

    def begin(self, episodes: Episodes) -> None:
        self.guide = omniguide_style(self.policy.robot, episode_world(episodes), self.policy.decoder(), scale=self.scale)

    def plan(self, obs, noise):
        q, p_goal = obs
        return self.policy.deltas(self.policy.sample(q, p_goal, guide=self.guide, noise=noise))

    def stats(self) -> dict:
        return {}


class RailStyle:
    """RAIL-style safety filter: unsafe chunks replaced by the last safe plan's tail, then a hold."""

    name = "RAIL-style"

    def __init__(self, policy: SpherePolicy, margin: float = 0.01, spheres: str = "arm_hand",
                 relative: bool = False) -> None:
        self.policy, self.margin, self.relative = policy, margin, relative
        self.robot = policy.robot.with_spheres(spheres)
        if relative:
            self.name = "RAIL-style, relative margin"

    def begin(self, episodes: Episodes) -> None:
        self.filter = SafetyFilter(self.robot, episode_world(episodes), margin=self.margin,
                                   max_step=self.policy.task.max_joint_step(self.robot), relative=self.relative)
        self.executed = 0
        self.rejected = 0

    def plan(self, obs, noise):
        q, p_goal = obs
        q_traj = self.policy.decoder()(self.policy.sample(q, p_goal, noise=noise), q)[0]
        out, safe = self.filter.filter(q_traj, q, self.executed)
        self.executed = self.policy.task.exec_steps
        self.rejected += int((~safe).sum())
        return _deltas(q, out)

    def stats(self) -> dict:
        return {"rejected_chunks": self.rejected}
