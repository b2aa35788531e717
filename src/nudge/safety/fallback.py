"""The fallback: what runs instead of a plan that failed its check, and what holding still means
in a plan's units (:class:`Hold`). See :mod:`nudge.safety`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Protocol, Sequence, runtime_checkable

import torch

__all__ = ["Hold", "JointHold", "ActionHold", "Backup", "Fallback"]

_FALLBACKS = {
    "backup": "the unexecuted tail of the last safe plan, then hold",
    "prefix": "the plan's steps before its first unsafe one, then hold (the backup when there are none)",
}


def _check_executed(executed) -> None:
    if isinstance(executed, bool) or not isinstance(executed, int) or executed < 0:
        raise ValueError(f"executed must be an int >= 0 (steps run since the last call), got {executed!r}")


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
