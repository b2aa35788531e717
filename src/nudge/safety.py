"""Hard safety for action chunks: the check, apart from the fallback.

A chunk is a *plan* in some units: joint targets, or actions (e.g. end-effector deltas
and a gripper command) that a decoder turns into joints. Two independent pieces act on it::

    plan [B, H, d]  --(execution model / decoder)-->  path [B, H, n_q]   the joints it reaches
    SafetyCheck(path, q_t)          -> step_ok [B, H], reason            is each motion safe?
    Fallback(plan, step_ok, backup) -> out [B, H, d], safe [B], Backup   what runs instead

:class:`SafetyCheck` judges a joint path against any SDF (the robot's spheres clear every
obstacle by ``margin`` at every step and at ``substeps`` interpolated configurations
between steps; optionally ``relative``: ``min(margin, clearance at q_t)``) or against
any checker ``(q_path [B, H, n_q], q_t [B, n_q]) -> safe [B] or [B, H]`` bool. It fails
closed:

* a non-finite configuration (in the path or in ``q_t``) is never safe, whoever checks it;
* a world that says it has no usable map (:func:`map_status`: a
  :class:`~nudge.world.service.LiveWorld` with no map, a map stale past its client's
  ``max_age_s``, or an :class:`~nudge.world.EmptyWorld` carrying a reason) makes every row
  unsafe, and the reason says why: "no map" never reads as "no obstacle" here, although
  guidance may treat it as "no guidance".

:class:`Fallback` replaces the plan of a row that failed: ``"backup"`` (RAIL-style) runs
the unexecuted tail of the last safe plan (already checked) and then holds; ``"prefix"``
runs the steps before the first unsafe one and then holds (the backup only when the first
step is unsafe). What *holding still* means depends on the plan's units, so it is a small
protocol, :class:`Hold`: :class:`JointHold` for joint targets (stay where the robot is),
:class:`ActionHold` for delta actions (zero motion, chosen dims such as a gripper kept as
last commanded). The fallback's state is explicit: each call takes the previous
:class:`Backup` and returns the next.

:class:`SafetyFilter` composes them for one plan kind: joint plans (the robot's execution
model :func:`execute_deltas` under a velocity limit, the output being the executed path)
or action plans (``hold=`` an action hold; the path from ``decoder`` or given per call).
``nudge.NudgeVerifier`` and the RAIL-style baseline (``nudge.baselines.rail_style``) are
built on it.

Shapes: plans ``[B, H, d]`` (``d = n_q`` for joint plans), paths ``[B, H, n_q]``,
``q_t [B, n_q]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, ClassVar, Protocol, Sequence, runtime_checkable

import torch

from nudge.cost import CollisionCost

__all__ = ["execute_deltas", "map_status", "SafetyCheck", "Checked", "Hold", "JointHold", "ActionHold", "Backup",
           "Fallback", "SafetyFilter", "Verdict"]

_FALLBACKS = {
    "backup": "the unexecuted tail of the last safe plan, then hold",
    "prefix": "the plan's steps before its first unsafe one, then hold (the backup when there are none)",
}


def execute_deltas(q_t: torch.Tensor, deltas: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                   max_step: torch.Tensor | None = None) -> torch.Tensor:
    """The joints a robot reaches commanding ``deltas``: ``q_i = clip(q_{i-1} + clip(d_i, -m, m), lower, upper)``.

    Args:
        q_t: ``[B, n_q]`` current joints.
        deltas: ``[B, H, n_q]`` commanded joint deltas, one per control step (radians).
        lower, upper: ``[n_q]`` joint limits.
        max_step: ``[n_q]`` largest joint motion per control step (velocity limit times
            control period; radians), or None for no velocity limit.

    Returns ``q [B, H, n_q]``, step by step (a clipped step is not made up later). The
    per-joint clip is a saturating joint-velocity controller: each joint moves as far as
    its limit allows in the commanded direction.
    """
    q, out = q_t, []
    for i in range(deltas.shape[-2]):
        d = deltas[..., i, :]
        if max_step is not None:
            d = torch.minimum(torch.maximum(d, -max_step), max_step)
        q = torch.minimum(torch.maximum(q + d, lower), upper)
        out.append(q)
    return torch.stack(out, dim=-2) if out else deltas.clone()


def map_status(world) -> str:
    """Why ``world`` has no usable map now, or '' when it has one.

    The availability protocol: a world that can be without a map (a
    :class:`~nudge.world.service.LiveWorld`, an :class:`~nudge.world.EmptyWorld` standing
    for "no map") has a method ``map_status() -> str``; any other SDF (primitives, a voxel
    ESDF loaded from a file) always has its map.
    """
    status = getattr(world, "map_status", None)
    return str(status()) if callable(status) else ""


def _check_executed(executed) -> None:
    if isinstance(executed, bool) or not isinstance(executed, int) or executed < 0:
        raise ValueError(f"executed must be an int >= 0 (steps run since the last call), got {executed!r}")


def _rows(mask: torch.Tensor) -> list[int]:
    return torch.nonzero(mask).flatten().tolist()


@dataclass(frozen=True)
class Checked:
    """What :class:`SafetyCheck` found on one batch of paths.

    Attributes:
        step_ok: ``[B, H]`` bool, the motion into step ``i`` is safe (a whole-chunk checker's
            row verdict on every step of the row).
        reason: '' when every row is safe; else why rows were refused (no map, non-finite
            joints, below the margin / refused by the checker, with the rows).
    """

    step_ok: torch.Tensor
    reason: str

    @property
    def safe(self) -> torch.Tensor:
        """``[B]`` bool: every step of the row is safe."""
        return self.step_ok.all(-1)


class SafetyCheck:
    """Is the motion ``q_t -> path[0] -> ... -> path[-1]`` safe? (module doc).

    Args:
        robot: the robot (its spheres when checking against ``world``).
        world: the SDF the spheres are checked against, or None when ``checker`` is given.
        margin: required sphere clearance (metres; with ``world``).
        substeps: interpolated configurations checked between consecutive steps (with ``world``).
        relative: with ``world``, the threshold is ``min(margin, clearance at q_t)`` per row
            (a robot already inside the conservative margin may keep its clearance, not lose more).
        checker: instead of ``world``, any check ``(q_path [B, H, n_q], q_t [B, n_q]) ->``
            ``[B]`` bool (True: the whole motion is safe) or ``[B, H]`` bool (True: the
            motion into step ``i`` is safe).

    ``check(path, q_t, per_step=True) -> Checked``; ``step_safe(path, q_t) -> [B, H]``
    (``check`` per step); ``is_safe(path, q_t) -> [B]`` (``check`` per chunk). With ``world``
    and ``relative=False``, ``per_step=False`` judges whole chunks by the hinge cost
    (``cost == 0`` over the chunk and its interpolated configurations from ``q_t`` on: the
    RAIL-style test; every step of a row gets the row's verdict), ``per_step=True`` each
    step by its clearance (what a prefix needs).
    """

    def __init__(self, robot, world=None, *, margin: float = 0.01, substeps: int = 2, relative: bool = False,
                 checker: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None) -> None:
        if (world is None) == (checker is None):
            raise ValueError("give exactly one of world (an SDF the robot's spheres are checked against) "
                             "or checker (a callable (q_path [B, H, n_q], q_t [B, n_q]) -> safe [B] or [B, H])")
        if checker is not None and not callable(checker):
            raise ValueError(f"checker must be callable (q_path, q_t) -> safe [B] or [B, H], got {type(checker).__name__}")
        if relative and world is None:
            raise ValueError("relative=True needs world (the clearance at q_t comes from the SDF); a checker "
                             "decides safety itself")
        self.robot, self.world, self.checker = robot, world, checker
        self.margin, self.substeps, self.relative = float(margin), substeps, bool(relative)
        self.cost = None if world is None else CollisionCost(robot, world, d_safe=margin, substeps=substeps)

    def check(self, q_path: torch.Tensor, q_t: torch.Tensor, per_step: bool = True) -> Checked:
        """The verdict per step and the reason (module doc: non-finite joints and a missing map fail)."""
        B, H = q_path.shape[:2]
        finite_now = torch.isfinite(q_t).all(-1)                                          # [B]
        finite = torch.isfinite(q_path).all(-1) & finite_now[:, None]                      # [B, H]
        status = "" if self.world is None else map_status(self.world)
        if status:
            return Checked(torch.zeros(B, H, dtype=torch.bool, device=q_path.device), f"no map: {status}")
        if self.checker is not None:
            ok = self._ask_checker(q_path, q_t)
        else:
            ok = self._clearance_ok(torch.where(finite[..., None], q_path, 0.0),
                                    torch.where(finite_now[:, None], q_t, 0.0), per_step)
            status = map_status(self.world)  # asked again: a map that went away during the check counts
            if status:
                return Checked(torch.zeros(B, H, dtype=torch.bool, device=q_path.device), f"no map: {status}")
        step_ok = ok & finite
        bad = ~step_ok.all(-1)
        if not bool(bad.any()):
            return Checked(step_ok, "")
        nonfinite = ~finite.all(-1)
        parts = []
        if bool(nonfinite.any()):
            parts.append(f"rows {_rows(nonfinite)}: non-finite joints")
        if bool((bad & ~nonfinite).any()):
            what = "refused by the checker" if self.checker is not None else f"clearance below the margin ({self.margin} m)"
            parts.append(f"rows {_rows(bad & ~nonfinite)}: {what}")
        return Checked(step_ok, "; ".join(parts))

    def step_safe(self, q_path: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H]`` bool: the motion into step ``i`` is safe (:meth:`check`)."""
        return self.check(q_path, q_t).step_ok

    def is_safe(self, q_path: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the whole motion is safe (:meth:`check` per chunk)."""
        return self.check(q_path, q_t, per_step=False).safe

    def _ask_checker(self, q_path: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        B, H = q_path.shape[:2]
        got = self.checker(q_path, q_t)
        if got is None:
            raise TypeError(f"checker returned None: it must return a bool tensor of shape {(B,)} (True: the whole "
                            f"motion is safe) or {(B, H)} (True: the motion into step i is safe)")
        safe = torch.as_tensor(got, device=q_path.device)
        if safe.dtype != torch.bool or safe.shape not in (q_path.shape[:1], q_path.shape[:2]):
            raise ValueError(f"checker must return a bool tensor of shape {(B,)} or {(B, H)}, "
                             f"got {safe.dtype} {tuple(safe.shape)}")
        return safe[:, None].expand(B, H) if safe.dim() == 1 else safe

    def _clearance_ok(self, q_path: torch.Tensor, q_t: torch.Tensor, per_step: bool) -> torch.Tensor:
        """``[B, H]`` against the world, on finite joints."""
        B, H = q_path.shape[:2]
        if not (per_step or self.relative):  # the RAIL-style whole-chunk test: the hinge cost is exactly 0
            value, _ = self.cost(q_path, q_t)
            return (value <= 0)[:, None].expand(B, H)
        n = self.substeps + 1
        prev = torch.cat([q_t[:, None], q_path[:, :-1]], dim=1)                           # [B, H, n_q]
        frac = torch.arange(1, n + 1, dtype=q_path.dtype, device=q_path.device) / n        # [n]
        dense = prev[:, :, None] + frac[:, None] * (q_path - prev)[:, :, None]             # [B, H, n, n_q]
        clearance = self.cost.diagnostics(dense.reshape(B, H * n, -1)).min_clearance.view(B, H, n).amin(-1)
        threshold = torch.full((B,), self.margin, dtype=q_path.dtype, device=q_path.device)
        if self.relative:
            now = self.cost.diagnostics(q_t[:, None]).min_clearance[:, 0]
            threshold = torch.minimum(threshold, now)
        return clearance >= threshold[:, None]


# ---------------------------------------------------------------- what holding still means
@runtime_checkable
class Hold(Protocol):
    """What holding still means in a plan's units (the fallback's one extension point).

    Attributes / methods:
        joints: True when the plan's steps are joint positions (then a backup is used only
            by rows whose robot stands where the plan says it should; action plans are
            commands, so the controller is trusted to have run them).
        now(q_t [B, n_q], last [B, d] | None) -> [B, d]: the step that holds still now,
            given the last step commanded (None: nothing commanded yet).
        after(step [B, d]) -> [B, d]: the step that holds still after commanding ``step``.
    """

    joints: bool

    def now(self, q_t: torch.Tensor, last: torch.Tensor | None) -> torch.Tensor: ...

    def after(self, step: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class JointHold:
    """Holding a joint-position plan: stay where the robot is (``now`` is ``q_t``; after a
    step, that step again)."""

    joints: ClassVar[bool] = True

    def now(self, q_t: torch.Tensor, last: torch.Tensor | None) -> torch.Tensor:
        return q_t

    def after(self, step: torch.Tensor) -> torch.Tensor:
        return step


class ActionHold:
    """Holding a delta-action plan: every dim zero (no motion) except ``keep``, which repeat
    the last command (e.g. a gripper open/close command).

    Args:
        keep: the dims held as last commanded (e.g. ``[6]``: LIBERO's gripper).
        initial: ``[d]`` the hold before anything was commanded (default zeros; e.g. the
            gripper's open command in ``keep``; its other dims must be zero).
    """

    joints = False

    def __init__(self, keep: Sequence[int] = (), initial: Sequence[float] | torch.Tensor | None = None) -> None:
        self.keep = tuple(int(k) for k in keep)
        if len(set(self.keep)) != len(self.keep) or any(k < 0 for k in self.keep):
            raise ValueError(f"keep must be distinct dims >= 0 (the action dims held as last commanded), got {keep!r}")
        self.initial = None if initial is None else torch.as_tensor(initial, dtype=torch.float64)
        if self.initial is not None:
            ok = self.initial.ndim == 1 and bool(torch.isfinite(self.initial).all()) and \
                all(k < self.initial.shape[0] for k in self.keep)
            moving = self.initial.clone()
            moving[list(self.keep)] = 0
            if not ok or bool(moving.any()):
                raise ValueError(f"initial must be [d] finite numbers, zero outside keep={list(self.keep)} "
                                 f"(holding moves nothing), got {initial!r}")

    def now(self, q_t: torch.Tensor, last: torch.Tensor | None) -> torch.Tensor:
        if last is not None:
            return self.after(last)
        if self.initial is None:
            raise ValueError("ActionHold needs initial= (the [d] hold before any command) when nothing was "
                             "commanded yet (no backup)")
        return self.initial.to(q_t)[None].expand(q_t.shape[0], -1)

    def after(self, step: torch.Tensor) -> torch.Tensor:
        out = torch.zeros_like(step)
        out[..., list(self.keep)] = step[..., list(self.keep)]
        return out

    def __repr__(self) -> str:
        return f"ActionHold(keep={list(self.keep)}, initial={None if self.initial is None else self.initial.tolist()})"


# ---------------------------------------------------------------- the fallback
@dataclass(frozen=True)
class Backup:
    """The last plan that ran, per row: ``path [B, H, d]`` (in the plan's units: verified
    steps, fallbacks and holds), planned from joints ``start [B, n_q]``, and ``last``
    ``[B, d]`` the step commanded before it (None: none)."""

    path: torch.Tensor
    start: torch.Tensor
    last: torch.Tensor | None = None

    def last_command(self, executed: int) -> torch.Tensor | None:
        """``[B, d]``: the step commanded last after ``executed`` steps of this plan ran."""
        return self.last if executed == 0 else self.path[:, min(executed, self.path.shape[1]) - 1]

    def follows(self, q_t: torch.Tensor, executed: int) -> torch.Tensor:
        """``[B]`` bool (joint plans): rows whose robot stands where this plan says it should after ``executed`` steps."""
        expected = self.start if executed == 0 else self.path[:, executed - 1]
        return (expected - q_t).abs().amax(-1) < 1e-4


def _then_hold(steps: torch.Tensor, hold: Hold, H: int) -> torch.Tensor:
    """``steps [B, n, d]`` (n >= 1) padded to ``H`` steps with the hold after the last one."""
    B, n, _ = steps.shape
    if n >= H:
        return steps[:, :H]
    return torch.cat([steps, hold.after(steps[:, -1])[:, None].expand(B, H - n, -1)], dim=1)


@dataclass(frozen=True)
class Fallback:
    """What runs where a plan failed its check (module doc).

    Args:
        mode: ``"backup"`` (RAIL-style: the last safe plan's unexecuted tail, then hold) or
            ``"prefix"`` (the failing plan's steps before its first unsafe one, then hold; the
            backup when it has none).
        hold: what holding still means in the plan's units (:class:`JointHold`, :class:`ActionHold`).

    ``fallback(plan [B, H, d], step_ok [B, H], q_t [B, n_q], executed=0, backup=None) ->
    (out [B, H, d], safe [B], Backup)``: ``out`` is ``plan`` where every step is safe.
    ``executed`` is the number of steps of the previous output run since it was planned
    (the backup continues after them); ``backup`` the previous call's (None at the start:
    failing rows hold).
    """

    mode: str = "backup"
    hold: Hold = field(default_factory=JointHold)

    def __post_init__(self) -> None:
        if self.mode not in _FALLBACKS:
            raise ValueError(f"fallback must be one of {', '.join(f'{k!r} ({v})' for k, v in _FALLBACKS.items())}; "
                             f"got {self.mode!r}")
        if not isinstance(self.hold, Hold):
            raise ValueError(f"hold must implement nudge.safety.Hold (joints, now, after), got {type(self.hold).__name__}")

    def __call__(self, plan: torch.Tensor, step_ok: torch.Tensor, q_t: torch.Tensor, executed: int = 0,
                 backup: Backup | None = None) -> tuple[torch.Tensor, torch.Tensor, Backup]:
        _check_executed(executed)
        B, H, d = plan.shape
        if step_ok.shape != (B, H) or step_ok.dtype != torch.bool:
            raise ValueError(f"step_ok must be a bool tensor of shape {(B, H)}, got {step_ok.dtype} {tuple(step_ok.shape)}")
        if backup is not None and backup.path.shape[0] != B:
            raise ValueError(f"batch size changed from {backup.path.shape[0]} to {B}; start again without a backup "
                             f"(reset() for the stateful filter)")
        hold = self.hold
        last = None if backup is None else backup.last_command(executed)
        now = hold.now(q_t, last).to(plan)                                        # [B, d]
        held = now[:, None].expand(B, H, d)
        if backup is None or executed >= backup.path.shape[1]:
            fallback = held
        else:
            fallback = _then_hold(backup.path[:, executed:], hold, H)
            if hold.joints:  # the tail continues from where the robot is only if the robot followed it
                fallback = torch.where(backup.follows(q_t, executed)[:, None, None], fallback, held)
        safe = step_ok.all(-1)
        if self.mode == "prefix":  # the verified prefix, then hold at its end; the backup when it is empty
            n_ok = torch.cumprod(step_ok.long(), dim=1).sum(1)                   # [B]
            idx = torch.minimum(torch.arange(H, device=plan.device)[None], (n_ok - 1).clamp_min(0)[:, None])
            prefix = torch.gather(plan, 1, idx[..., None].expand(B, H, d))
            after = hold.after(prefix)
            prefix = torch.where((torch.arange(H, device=plan.device)[None] < n_ok[:, None])[..., None], prefix, after)
            fallback = torch.where((n_ok > 0)[:, None, None], prefix, fallback)
        out = torch.where(safe[:, None, None], plan, fallback)
        return out, safe, Backup(out.clone(), q_t.clone(), None if last is None else last.clone())


# ---------------------------------------------------------------- the two composed
@dataclass(frozen=True)
class Verdict:
    """What one filter call decided.

    Attributes:
        safe: ``[B]`` bool, the plan passed the check (it runs as planned).
        path: ``[B, H, n_q]`` the joint path the check saw (for joint plans, the executed path).
        backup: the state to pass as ``backup=`` to the next call (the output itself).
        step_ok: ``[B, H]`` bool, the check per step.
        reason: '' when every row passed; else why rows were refused (e.g. "no map: stale
            ESDF ...", non-finite joints, below the margin).
    """

    safe: torch.Tensor
    path: torch.Tensor = field(repr=False)
    backup: Backup = field(repr=False)
    step_ok: torch.Tensor = field(repr=False)
    reason: str = ""

    @property
    def fallback(self) -> torch.Tensor:
        """``[B]`` bool: rows that got the fallback instead of their plan."""
        return ~self.safe


class SafetyFilter:
    """Check each plan; fall back per row where it fails (module doc).

    :meth:`verify` is the filter without state (the backup in and out); :meth:`filter`
    keeps the backup on the object for a loop that prefers that.

    Args:
        robot: the robot (its joint limits; its spheres when checking against ``world``).
        world, margin, substeps, relative, checker: the check (:class:`SafetyCheck`).
        max_step: joint plans: ``[n_q]`` (or a float for every joint) largest joint motion
            per control step, radians (joint-velocity limit times control period); None: no limit.
        fallback: ``"backup"`` or ``"prefix"`` (:class:`Fallback`).
        hold: None for joint plans (:class:`JointHold`); for action plans what holding still
            means (e.g. :class:`ActionHold`).
        decoder: action plans: ``decoder(plan, q_t) -> (path, ctx)`` gives the joints the
            plan reaches (any :class:`nudge.decoders.Decoder`); without it each call passes ``path=``.

    Joint plans: what is verified is what runs. The plan is first passed through the robot's
    execution model, :func:`execute_deltas` (each step's joint delta clipped to ``max_step``,
    then the joints clipped to their limits), and the filter hands back that executed path.
    """

    def __init__(self, robot, world=None, margin: float = 0.01, substeps: int = 2, max_step=None,
                 checker: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                 fallback: str = "backup", relative: bool = False, *, hold: Hold | None = None,
                 decoder=None) -> None:
        self.fallback = Fallback(fallback, JointHold() if hold is None else hold)
        self.safety_check = SafetyCheck(robot, world, margin=margin, substeps=substeps, relative=relative, checker=checker)
        self.robot, self.decoder = robot, decoder
        if self.fallback.hold.joints and decoder is not None:
            raise ValueError("decoder= is for action plans (give hold=, what holding still means in their units)")
        if max_step is not None:
            if not self.fallback.hold.joints:
                raise ValueError("max_step is the execution model of joint plans; an action plan's path comes "
                                 "from its decoder")
            m = torch.as_tensor(max_step, dtype=torch.float64).expand(robot.n_q).clone()
            if not (torch.isfinite(m).all() and (m > 0).all()):
                raise ValueError(f"max_step must be finite and > 0 per joint (radians per control step), got {max_step!r}")
            max_step = m
        self.max_step = max_step
        self._backup: Backup | None = None  # the stateful filter()'s last plan; verify() takes it explicitly

    def reset(self) -> None:
        """Forget the last plan (call between episodes)."""
        self._backup = None

    def is_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the joint motion ``q_t -> q_traj[0] -> ...`` is safe (as given, not executed)."""
        return self.safety_check.check(q_traj, q_t, per_step=self.fallback.mode == "prefix").safe

    def step_safe(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H]`` bool: the joint motion into step ``i`` is safe (:class:`SafetyCheck`)."""
        return self.safety_check.step_safe(q_traj, q_t)

    def executed(self, q_traj: torch.Tensor, q_t: torch.Tensor) -> torch.Tensor:
        """``[B, H, n_q]``: the path the robot runs for the planned ``q_traj`` from ``q_t`` (:func:`execute_deltas`)."""
        robot = self.robot
        deltas = torch.diff(torch.cat([q_t[:, None], q_traj], dim=1), dim=1)
        m = None if self.max_step is None else self.max_step.to(q_traj)
        return execute_deltas(q_t, deltas, robot.lower_limits.to(q_traj), robot.upper_limits.to(q_traj), m)

    def verify(self, plan: torch.Tensor, q_t: torch.Tensor, executed: int = 0, backup: Backup | None = None,
               path: torch.Tensor | None = None) -> tuple[torch.Tensor, Verdict]:
        """The filter without state: the caller passes the last :class:`Backup` and gets the next.

        Args:
            plan: ``[B, H, d]`` the chunk from ``q_t`` (joint targets, or actions with ``hold=``).
            q_t: ``[B, n_q]`` current joints.
            executed: steps of the previous output executed since it was planned.
            backup: the previous call's ``verdict.backup`` (None: none yet; failing rows hold).
            path: action plans without a ``decoder``: ``[B, H, n_q]`` the joints the plan reaches.

        Returns ``out [B, H, d]`` (joint plans: the executed path where safe; the fallback
        elsewhere) and the :class:`Verdict`.
        """
        _check_executed(executed)
        if not bool(torch.isfinite(q_t).all()):
            raise ValueError(f"q_t has non-finite values {q_t.tolist()}: where the robot stands is unknown, nothing "
                             f"can be verified from there")
        if self.fallback.hold.joints:
            if path is not None:
                raise ValueError("path= is for action plans; a joint plan's path is its execution (max_step, limits)")
            plan = path = self.executed(plan, q_t)  # verify (and hand back) exactly what the robot will run
        elif path is None:
            if self.decoder is None:
                raise ValueError("an action plan needs its joint path: path= [B, H, n_q], or decoder= on the filter")
            path, _ = self.decoder(plan, q_t)
        if path.shape[:2] != plan.shape[:2]:
            raise ValueError(f"path must have the plan's batch and steps {tuple(plan.shape[:2])}, got {tuple(path.shape)}")
        checked = self.safety_check.check(path, q_t, per_step=self.fallback.mode == "prefix")
        out, safe, nxt = self.fallback(plan, checked.step_ok, q_t, executed, backup)
        return out, Verdict(safe, path, nxt, checked.step_ok, checked.reason)

    def filter(self, plan: torch.Tensor, q_t: torch.Tensor, executed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`verify` with the backup kept on the filter (call :meth:`reset` between episodes).

        Returns ``out [B, H, d]`` and ``safe [B]`` (False where the fallback was used).
        """
        out, verdict = self.verify(plan, q_t, executed, self._backup)
        self._backup = verdict.backup
        return out, verdict.safe

    def __repr__(self) -> str:
        kind = "joint plans" if self.fallback.hold.joints else f"action plans, {self.fallback.hold!r}"
        return f"SafetyFilter({self.robot.name!r}, {kind}, fallback={self.fallback.mode!r})"
