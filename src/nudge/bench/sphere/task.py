"""The sphere-manifold task: geometry, the TCP rule, start/goal sampling and geodesic paths.

Design (SPEC section 7 leaves the centre and the orientation open; these are ours):

* Sphere centre ``c = (0.45, 0, 0.40)`` m in the Panda base frame, radius ``r = 0.25`` m:
  in front of the robot at about shoulder height (joint 2 sits at z = 0.333 m).
* The TCP (``panda_hand_tcp``) is held pointing straight down with the hand's x axis
  along the base x axis (``R = diag(1, -1, -1)``, the orientation of Franka's ready pose).
  On the lower hemisphere the hand, wrist and forearm then sit *above* the TCP, inside
  the sphere where the boxes are; on the upper hemisphere they stay outside. Every point
  of the sphere is reachable with this orientation (IK from the ready pose converges for
  4,000 of 4,000 uniform samples).
* Start and goal directions are uniform on the band of the sphere with direction
  height ``d_z`` in [-0.7, -0.1] (latitudes -44 to -6 degrees), at least 60 degrees
  apart and at most 170 (near-antipodal great circles are ill-defined). Why a band:
  with the TCP pointing down, the hand and wrist column above it crosses the box region
  only when the TCP is near the bottom of the sphere. Endpoints uniform on the whole
  sphere put 26% of episodes' start or goal inside a box and leave only 14% of the
  remaining demonstration paths in contact. From the band, the great circles dip under
  the endpoints through the bottom of the sphere: 46% of demonstration paths touch a
  random box, while only 20% of boxes touch the start or goal (and are resampled).
* The TCP moves along the great circle at a constant ``step_angle`` per control step
  (0.06 rad = 1.5 cm of arc), then holds at the goal. Joints come from DLS IK, each
  step seeded with the previous step's solution, the first from the ready pose.
* Joint velocity limits: the robot executes one control step every ``control_period``
  = 0.1 s (10 Hz, the rate the TCP's 1.5 cm steps give 15 cm/s at), and no joint moves
  faster than the Panda's velocity limit from its URDF (Franka's datasheet: 2.175 rad/s
  for joints 1-4, 2.61 rad/s for joints 5-7), so a commanded joint delta is clipped to
  0.2175 / 0.261 rad per step (:meth:`SphereTask.max_joint_step`). The demonstrations
  move a joint by at most 0.08 rad per step (37% of the limit), so the policy trained on
  them is unaffected; what the limit stops is a method that jumps the arm.
* Boxes: axis-aligned, sides uniform in [6, 12] cm, centre uniform within +-8 cm of the
  sphere's centre per axis. A box that touches the robot at the episode's start or goal
  configuration is resampled (no method could avoid such a contact).

Shapes: directions and points are ``[..., 3]`` float64, joint paths ``[N, L, 7]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from nudge.ik import IKConfig, solve_ik, solve_ik_sequence

__all__ = ["SphereTask", "Episodes", "make_episodes", "sample_directions", "geodesic", "tcp_poses", "solve_paths"]

_F64 = torch.float64


@dataclass(frozen=True)
class SphereTask:
    """Every constant of the benchmark (defaults are the benchmark's)."""

    center: tuple[float, float, float] = (0.45, 0.0, 0.40)
    radius: float = 0.25
    min_angle_deg: float = 60.0
    max_angle_deg: float = 170.0
    band: tuple[float, float] = (-0.7, -0.1)
    step_angle: float = 0.06
    box_side: tuple[float, float] = (0.06, 0.12)
    box_center_range: float = 0.08
    q_ready: tuple[float, ...] = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    horizon: int = 16
    exec_steps: int = 8
    max_steps: int = 72
    reach_tol: float = 0.3
    control_period: float = 0.1
    on_sphere_tol: float = 0.05
    ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=60))

    def max_joint_step(self, robot) -> torch.Tensor:
        """``[n_q]`` float64: the largest joint motion per control step, ``velocity limit * control_period`` (radians).

        The velocity limits are the robot's own (its URDF's ``<limit velocity=...>``);
        ``control_period <= 0`` or a joint without a finite limit raises.
        """
        if not self.control_period > 0:
            raise ValueError(f"control_period must be > 0 seconds, got {self.control_period!r}")
        v = torch.tensor([j.velocity for j in robot.joints], dtype=_F64)
        if not (torch.isfinite(v).all() and (v > 0).all()):
            raise ValueError(f"{robot.name} needs a finite velocity limit on every joint for the sphere task, got {v.tolist()}")
        return v * self.control_period

    def center_t(self) -> torch.Tensor:
        return torch.tensor(self.center, dtype=_F64)

    def ready_t(self) -> torch.Tensor:
        return torch.tensor(self.q_ready, dtype=_F64)

    def max_path_steps(self) -> int:
        """Control steps of the longest geodesic (``max_angle / step_angle``, rounded up)."""
        return math.ceil(math.radians(self.max_angle_deg) / self.step_angle)

    def sphere_error(self, p_tcp: torch.Tensor) -> torch.Tensor:
        """``| ||p - c|| - r |`` [...] for TCP positions ``p_tcp [..., 3]`` (metres)."""
        c = self.center_t().to(p_tcp)
        return ((p_tcp - c).norm(dim=-1) - self.radius).abs()


def sample_directions(task: SphereTask, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` (start, goal) unit-direction pairs ``[n, 3]`` each, their angle within the task's range."""
    lo, hi = math.cos(math.radians(task.min_angle_deg)), math.cos(math.radians(task.max_angle_deg))
    starts, goals, have = [], [], 0
    while have < n:
        m = 16 * (n - have) + 64
        a = torch.randn(m, 3, generator=gen, dtype=_F64)
        b = torch.randn(m, 3, generator=gen, dtype=_F64)
        a, b = a / a.norm(dim=1, keepdim=True), b / b.norm(dim=1, keepdim=True)
        cos = (a * b).sum(1)
        zlo, zhi = task.band
        keep = (cos <= lo) & (cos >= hi) & (a[:, 2] >= zlo) & (a[:, 2] <= zhi) & (b[:, 2] >= zlo) & (b[:, 2] <= zhi)
        starts.append(a[keep])
        goals.append(b[keep])
        have += int(keep.sum())
    return torch.cat(starts)[:n], torch.cat(goals)[:n]


def geodesic(task: SphereTask, d0: torch.Tensor, d1: torch.Tensor, length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Great-circle directions from ``d0`` to ``d1`` at ``step_angle`` per step, held at ``d1``.

    Args:
        d0, d1: ``[N, 3]`` unit directions.
        length: number of steps after the start; paths shorter than it hold at the goal.

    Returns:
        ``dirs [N, length + 1, 3]`` (row 0 is ``d0``) and ``steps [N]`` long, the number
        of moving steps of each path (``ceil(angle / step_angle)``).
    """
    cos = (d0 * d1).sum(-1).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    steps = torch.ceil(theta / task.step_angle).long().clamp(min=1)
    if int(steps.max()) > length:
        raise ValueError(f"length {length} is shorter than the longest path ({int(steps.max())} steps)")
    i = torch.arange(length + 1, dtype=_F64)
    s = (i[None, :] / steps[:, None].to(_F64)).clamp(max=1.0)          # [N, L+1] fraction of the arc
    ang = s * theta[:, None]
    sin_t = torch.sin(theta)[:, None, None]
    dirs = (torch.sin(theta[:, None] - ang)[..., None] * d0[:, None] + torch.sin(ang)[..., None] * d1[:, None]) / sin_t
    return dirs / dirs.norm(dim=-1, keepdim=True), steps


def tcp_poses(task: SphereTask, dirs: torch.Tensor) -> torch.Tensor:
    """Target TCP poses ``T_base_tcp [..., 4, 4]`` on the sphere for directions ``dirs [..., 3]``."""
    T = torch.zeros(*dirs.shape[:-1], 4, 4, dtype=dirs.dtype)
    T[..., 0, 0], T[..., 1, 1], T[..., 2, 2], T[..., 3, 3] = 1.0, -1.0, -1.0, 1.0
    T[..., :3, 3] = task.center_t().to(dirs) + task.radius * dirs
    return T


def solve_paths(robot, task: SphereTask, d0: torch.Tensor, d1: torch.Tensor, length: int | None = None):
    """Joint paths along the geodesics: ``q [N, length + 1, 7]``, ``steps [N]``, ``ok [N]`` bool.

    ``q[:, 0]`` is the IK of the start pose seeded from the ready pose; step ``i`` is
    seeded with step ``i - 1``'s solution. ``ok`` is False where any step failed to converge.
    """
    length = task.max_path_steps() if length is None else length
    dirs, steps = geodesic(task, d0, d1, length)
    T = tcp_poses(task, dirs)
    n = d0.shape[0]
    start = solve_ik(robot, T[:, 0], task.ready_t().expand(n, 7), IKConfig(max_iters=200))
    rest = solve_ik_sequence(robot, T[:, 1:], start.q, task.ik, mode="sequential")
    q = torch.cat([start.q[:, None], rest.q], dim=1)
    ok = start.converged & rest.converged.all(dim=1)
    return q, steps, ok


@dataclass
class Episodes:
    """Test episodes: identical for every method (all tensors float64, first dim ``E``).

    Attributes:
        q_start, q_goal: ``[E, 7]`` start joints and the demonstration's goal joints.
        p_goal: ``[E, 3]`` goal TCP position (the policy's goal input).
        box_center, box_half: ``[E, 3]`` axis-aligned box centre and half sides (metres).
        seed: the seed they were drawn with.
    """

    q_start: torch.Tensor
    q_goal: torch.Tensor
    p_goal: torch.Tensor
    box_center: torch.Tensor
    box_half: torch.Tensor
    seed: int

    def __len__(self) -> int:
        return int(self.q_start.shape[0])

    def subset(self, n: int) -> "Episodes":
        return Episodes(self.q_start[:n], self.q_goal[:n], self.p_goal[:n], self.box_center[:n],
                        self.box_half[:n], self.seed)


def _sample_boxes(task: SphereTask, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    lo, hi = task.box_side
    half = 0.5 * (lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=_F64))
    center = task.center_t() + task.box_center_range * (2 * torch.rand(n, 3, generator=gen, dtype=_F64) - 1)
    return center, half


def make_episodes(robot, task: SphereTask, n: int, seed: int, checker=None, boxes: bool = True) -> Episodes:
    """``n`` episodes from ``seed``: start/goal pairs whose paths IK solves, and one box each.

    With ``checker`` (a :class:`nudge.bench.sphere.contact.BoxContactChecker`), boxes touching the
    robot at the start or goal configuration are resampled. ``boxes=False`` gives
    obstacle-free episodes (the box is moved far away, 10 m below the base).
    """
    gen = torch.Generator().manual_seed(seed)
    qs, qg, pg, have = [], [], [], 0
    while have < n:
        d0, d1 = sample_directions(task, n - have + 8, gen)
        q, steps, ok = solve_paths(robot, task, d0, d1)
        qs.append(q[ok, 0])
        qg.append(q[ok, -1])
        pg.append(task.center_t() + task.radius * d1[ok])
        have += int(ok.sum())
    q_start, q_goal, p_goal = (torch.cat(x)[:n] for x in (qs, qg, pg))
    center, half = _sample_boxes(task, n, gen)
    if not boxes:
        center = center.clone()
        center[:, 2] = -10.0
    elif checker is not None:
        for _ in range(100):
            bad = checker.in_contact(q_start[:, None], center, half)[:, 0] | checker.in_contact(q_goal[:, None], center, half)[:, 0]
            if not bad.any():
                break
            c2, h2 = _sample_boxes(task, int(bad.sum()), gen)
            center[bad], half[bad] = c2, h2
        else:
            raise RuntimeError("could not place collision-free boxes for some episodes in 100 tries")
    return Episodes(q_start, q_goal, p_goal, center, half, seed)
