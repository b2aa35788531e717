"""The check: is each motion of a joint path safe? (:class:`SafetyCheck`, failing closed).

Also the robot's execution model of joint deltas (:func:`execute_deltas`) and
:func:`map_status`, how a world says it has no usable map. See :mod:`nudge.safety`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from nudge.cost import CollisionCost
from nudge.world.base import map_status

__all__ = ["execute_deltas", "map_status", "Checked", "SafetyCheck"]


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
            # non-finite steps are refused below, so the checker gets finite input: q_t in their
            # place (zeros for a row whose q_t is non-finite)
            q_now = torch.where(finite_now[:, None], q_t, 0.0)
            ok = self._ask_checker(torch.where(finite[..., None], q_path, q_now[:, None]), q_now)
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
