"""The NUDGE guide: one guided update of a clean-chunk estimate (SPEC section 3).

At denoising step ``k`` (``k = K .. 1``; ``K`` is the first, noisiest step)::

    q        = D(A0_hat; q_t)                        decoder
    C, dC/dq = CollisionCost(q)                      whole-body cost, analytic gradient
    dC/dA    = D.pullback(dC/dq)
    A0_tilde = A0_hat - w_k dC/dA                    then optionally clipped to bounds

Weights: give ``w`` directly, or ``rho`` in ``[0, 1)`` with the gradient scale ``kappa``
(the median non-zero l_inf norm of ``dC/dA`` over a calibration set, see
:func:`nudge.calibration.calibrate_kappa`)::

    rho_k = w_k kappa / (1 + w_k kappa)   <=>   w_k = rho_k / (kappa (1 - rho_k))

Step rules: the paper's update above is the default (``step_rule=None``). ``step_rule=``
:class:`~nudge.gauss_newton.GaussNewtonStep` sets the step length per chunk from the hinge
residuals instead (a Polyak / Gauss-Newton step, ``s = min(w_k, gain 2C / ||dC/dA||^2,
trust region)``, optionally iterated on the last step; derivation in
:mod:`nudge.gauss_newton`). ``w``/``rho`` keep their meaning as the largest weight.

Schedules say at which steps the guide acts: ``"all"``, ``("last", n)`` (only
``k <= n``; the real-robot setting guides the last 2 of 10), or one weight per step in
sampling order (first entry for ``k = K``).

A guide with weight 0 at a step, an empty world, a robot without spheres, or an empty
chunk batch (``B = 0`` or ``H = 0``) returns its input tensor itself, so guidance off is
bit-identical to no guidance.

No hidden state: a call's result depends on its arguments only. A decoder's warm start
(the EEF decoders seed IK with the previous step's solution) is explicit: each call
takes ``state`` and returns the next one in ``info.state``; the samplers and
integrations thread it through one sampling run and start every run cold.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import torch

from ._checks import check_weight, is_compiling
from .cost import CollisionCost
from .decoders.base import Decoder
from .gauss_newton import GaussNewtonStep

if TYPE_CHECKING:
    from .calibration import KappaCalibration

__all__ = ["Guide", "GuideInfo", "ChunkEvaluation", "rho_to_w", "w_to_rho"]


def _check_kappa(kappa: object) -> float:
    k = check_weight(kappa, "kappa")
    if not k > 0:
        raise ValueError(f"kappa must be > 0 (the calibrated gradient scale), got {kappa!r}")
    return k


def rho_to_w(rho: float, kappa: float) -> float:
    """``w = rho / (kappa (1 - rho))`` for ``rho`` in ``[0, 1)``, ``kappa`` finite ``> 0``.

    Raises ``ValueError`` when ``kappa`` is not finite and positive (``kappa = inf``
    would make every weight 0: guidance silently off) or the resulting ``w`` is not
    representable in float32 (``rho`` within rounding of 1 over a tiny ``kappa``).
    """
    if not (isinstance(rho, (int, float)) and 0.0 <= rho < 1.0):
        raise ValueError(f"rho must be in [0, 1), got {rho!r}")
    k = _check_kappa(kappa)
    return check_weight(rho / (k * (1.0 - rho)), f"w = rho / (kappa (1 - rho)) for rho={rho!r}, kappa={kappa!r}")


def w_to_rho(w: float, kappa: float) -> float:
    """``rho = w kappa / (1 + w kappa)`` (``w`` finite ``>= 0``, ``kappa`` finite ``> 0``)."""
    w = check_weight(w, "w")
    k = _check_kappa(kappa)
    return w * k / (1.0 + w * k)


def _finite_or(A_new: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """``A_new [..., H, d]`` where each chunk is finite, else that chunk's estimate ``A``: a
    decode or gradient that overflowed (decoder constants at the edge of float32, say) leaves
    its chunk as the policy made it instead of writing NaN. No host synchronisation; the
    same tensor values wherever the step is finite."""
    ok = torch.isfinite(A_new).flatten(-2).all(-1)
    return torch.where(ok[..., None, None], A_new, A)


@dataclass(frozen=True)
class GuideInfo:
    """What one guide call did: a frozen record of what the step computed anyway.

    Costs are per chunk, ``[...]``. Nothing here is recomputed later and nothing refers
    back to the guide; what costs more than the step itself (the cost after the nudge,
    clearances) is an explicit call: :meth:`Guide.evaluate`.

    Attributes:
        step, num_steps: the denoising step ``k`` and ``K``.
        weight: ``w_k`` used (0.0 when the guide was off at this step).
        active: whether ``A0_hat`` was changed.
        reason: why not, when inactive (``"weight 0"``, ``"empty world"``, ``"empty chunk"``, ...).
        cost_before: ``C(A0_hat)`` (None when inactive).
        grad: ``dC/dA [..., H, d]`` at ``A0_hat`` (None when inactive).
        state: the decoder's warm start after this step (an IK solution for the EEF
            decoders, None for joint decoders): pass it as ``state=`` to the next step's
            call. Inactive steps hand back the state they were given.
        step_size: ``[...]`` the per-chunk step length ``s`` of a
            :class:`~nudge.gauss_newton.GaussNewtonStep` guide, summed over its
            iterations (``A0_tilde = A0_hat - s dC/dA`` for one iteration); None for the
            paper's step (its length is ``weight`` for every chunk) and when inactive.
    """

    step: int
    num_steps: int
    weight: float
    active: bool
    reason: str = ""
    cost_before: torch.Tensor | None = None
    grad: torch.Tensor | None = field(default=None, repr=False)
    state: Any = field(default=None, repr=False)
    step_size: torch.Tensor | None = field(default=None, repr=False)

    @property
    def grad_norm_inf(self) -> torch.Tensor | None:
        """``max |dC/dA|`` per chunk ``[...]``."""
        return None if self.grad is None else self.grad.flatten(-2).abs().amax(-1)

    @property
    def grad_norm_2(self) -> torch.Tensor | None:
        """``|dC/dA|_2`` per chunk ``[...]``."""
        return None if self.grad is None else self.grad.flatten(-2).pow(2).sum(-1).sqrt()


@dataclass(frozen=True)
class ChunkEvaluation:
    """The cost and clearance of one chunk batch (:meth:`Guide.evaluate`).

    Attributes:
        cost: ``C(A) [...]`` (with the cost's sub-steps, from ``q_t`` on).
        min_clearance: ``[...]`` smallest sphere clearance ``phi - r`` over the chunk's
            steps and spheres (metres; ``< 0`` is penetration, ``+inf`` in an empty world
            or for an empty chunk, ``H = 0``).
    """

    cost: torch.Tensor
    min_clearance: torch.Tensor


class Guide:
    """NUDGE guidance for one sampler: cost + decoder + weight schedule.

    Args:
        cost: the whole-body collision cost (robot and world).
        decoder: maps the policy's normalized chunk to joints (see :mod:`nudge.decoders`).
        w: raw guidance weight (scalar or one per step).
        rho: normalized weight in ``[0, 1)`` (scalar or one per step); needs ``kappa``.
        kappa: gradient scale from :func:`calibrate_kappa` (a float or a
            :class:`KappaCalibration`).
        schedule: ``"all"`` (default) or ``("last", n)``; a per-step list of ``w``/``rho``
            is itself the schedule.
        clip: ``(low, high)`` bounds in normalized action coordinates applied after the
            nudge (as diffusers' ``clip_sample``), or None.
        step_rule: the step rule: None (default) for the paper's ``A0_hat - w_k dC/dA``, or a
            :class:`~nudge.gauss_newton.GaussNewtonStep` for the per-chunk residual-based
            step (``w_k`` is then its cap).

    What ``rho`` means: ``w_k kappa = rho_k / (1 - rho_k)`` is the l_inf length, in the
    decoder's *input* units, of the paper's step for a chunk whose gradient has the
    calibration's median size ``kappa``. With normalized actions (``[-1, 1]``) ``rho =
    0.15`` moves such a chunk by 0.18 normalized units (9% of an action's range). With raw actions (a decoder
    without a normalizer, radians for joint deltas) the same ``rho`` moves it by 0.18
    *rad* per action: ``kappa`` is measured by :func:`calibrate_kappa` in the same raw
    units, so ``w`` is consistent, but a move of 0.18 rad can cross between modes of
    the policy where 0.18 normalized units could not. Keep ``rho`` small with raw actions
    or bound the move explicitly (``GaussNewtonStep.trust_region``, in the same units).

    ``guide(A0_hat [..., H, d], q_t [..., n_q], step=k, num_steps=K, state=None) -> (A0_tilde, GuideInfo)``;
    ``info.state`` is the decoder's warm start for the next step of the same sampling run.
    """

    def __init__(
        self,
        cost: CollisionCost,
        decoder: Decoder,
        *,
        w: float | Sequence[float] | None = None,
        rho: float | Sequence[float] | None = None,
        kappa: "float | KappaCalibration | None" = None,
        schedule: str | tuple = "all",
        clip: tuple[float, float] | None = None,
        step_rule: GaussNewtonStep | None = None,
    ):
        if (w is None) == (rho is None):
            raise ValueError("give exactly one of w (raw weight) or rho (normalized weight, with kappa)")
        missing = [m for m in ("check", "decode_unchecked", "pullback", "next_state")
                   if not callable(getattr(decoder, m, None))]
        if missing or not hasattr(decoder, "robot") or not hasattr(decoder, "action_dim"):
            raise ValueError(f"decoder {type(decoder).__name__} does not implement the nudge.decoders.Decoder "
                             f"protocol (missing {missing or ['robot', 'action_dim']}); subclass "
                             f"nudge.decoders.ActionDecoder to get check/next_state")
        if decoder.robot is not cost.robot and decoder.robot.joint_names != cost.robot.joint_names:
            raise ValueError(f"decoder drives joints {decoder.robot.joint_names} but the cost's robot has "
                             f"{cost.robot.joint_names}")
        self.cost = cost
        self.decoder = decoder
        self.kappa = None if kappa is None else _check_kappa(getattr(kappa, "kappa", kappa))
        if rho is not None and self.kappa is None:
            raise ValueError("rho needs kappa: calibrate it with nudge.calibrate_kappa(...) or pass w")
        self.rho = rho
        raw = w if w is not None else rho
        values = list(raw) if isinstance(raw, (list, tuple)) else [raw]
        which = "w" if rho is None else "rho"
        # finite, >= 0, float32-representable (a float32 chunk would turn w = 1e39 into inf)
        vals = [check_weight(v, which if len(values) == 1 and not isinstance(raw, (list, tuple))
                             else f"{which}[{i}]") for i, v in enumerate(values)]
        ws = vals if rho is None else [rho_to_w(v, self.kappa) for v in vals]
        self.weights: float | list[float] = ws if isinstance(raw, (list, tuple)) else ws[0]
        if schedule != "all" and not (isinstance(schedule, tuple) and len(schedule) == 2
                                      and schedule[0] == "last" and int(schedule[1]) >= 0):
            raise ValueError(f"schedule must be 'all' or ('last', n), got {schedule!r}")
        self.schedule = schedule
        if clip is not None and not (len(clip) == 2 and clip[0] < clip[1]):
            raise ValueError(f"clip must be (low, high) with low < high, got {clip!r}")
        self.clip = clip
        if step_rule is not None and not isinstance(step_rule, GaussNewtonStep):
            raise ValueError(f"step_rule must be None (the paper's update) or a nudge.GaussNewtonStep(...), "
                             f"got {step_rule!r}")
        self.step_rule = step_rule

    # ------------------------------------------------------------------ weights
    def weight(self, step: int, num_steps: int) -> float:
        """``w_k`` at denoising step ``k = step`` of ``K = num_steps`` (0 when off)."""
        if not (isinstance(step, int) and isinstance(num_steps, int) and 1 <= step <= num_steps):
            raise ValueError(f"step must be an int in [1, num_steps={num_steps}] (k = K .. 1), got {step!r}")
        if isinstance(self.weights, list):
            if len(self.weights) != num_steps:
                raise ValueError(f"per-step weights have {len(self.weights)} entries but the sampler runs "
                                 f"{num_steps} steps")
            return self.weights[num_steps - step]
        if self.schedule != "all" and step > int(self.schedule[1]):
            return 0.0
        return self.weights

    # ------------------------------------------------------------------ the step
    def __call__(self, A0_hat: torch.Tensor, q_t: torch.Tensor, step: int, num_steps: int,
                 state: Any = None) -> tuple[torch.Tensor, GuideInfo]:
        """One guided update (module doc). Returns ``(A0_tilde, GuideInfo)``.

        Args:
            A0_hat: ``[..., H, d]`` the clean-chunk estimate (normalized actions).
            q_t: ``[..., n_q]`` the current joints, one per chunk.
            step, num_steps: ``k`` and ``K`` (``k = K .. 1``).
            state: the decoder's warm start, ``info.state`` of the previous step of the
                same sampling run (None: cold start). The result depends on the
                arguments only.

        The one checked boundary: the decoder's ``check`` validates ``A0_hat`` and
        ``q_t`` once, then decode, cost and pull-back run as trusted kernels. A step
        whose weight is 0 (off the schedule) returns ``A0_hat`` itself without reading
        it: no input checks, no host synchronisation, nothing emitted.
        """
        w = self.weight(step, num_steps)
        if w == 0.0:
            return A0_hat, GuideInfo(step, num_steps, 0.0, False, "weight 0", state=state)
        A, q_t = self.decoder.check(A0_hat, q_t, state)
        reason = ("empty world" if self.cost.world.is_empty
                  else "robot has no spheres" if self.cost.robot.n_spheres == 0
                  else "empty chunk" if A.shape[:-1].numel() == 0 else "")  # B = 0 or H = 0
        if reason:
            return A0_hat, GuideInfo(step, num_steps, 0.0, False, reason, state=state)
        if self.step_rule is not None:
            return self._call_gauss_newton(A, q_t, w, step, num_steps, state)
        if is_compiling() or torch.is_inference_mode_enabled():
            value, grad_A, A0_tilde, state = self._step(A, q_t, w, state)
        else:  # no autograd bookkeeping on the hot path; hand back ordinary tensors
            with torch.inference_mode():
                value, grad_A, A0_tilde, state = self._step(A, q_t, w, state)
            value, grad_A, A0_tilde = value.clone(), grad_A.clone(), A0_tilde.clone()
            state = state.clone() if isinstance(state, torch.Tensor) else state
        return A0_tilde, GuideInfo(step, num_steps, w, True, "", value, grad_A, state)

    def _call_gauss_newton(self, A, q_t, w, step, num_steps, state):
        """:meth:`__call__` with the :class:`GaussNewtonStep` rule, on checked inputs."""
        n = self.step_rule.iterations(step)
        if is_compiling() or torch.is_inference_mode_enabled():
            out = self._gauss_newton(A, q_t, w, n, state)
        else:
            with torch.inference_mode():
                out = self._gauss_newton(A, q_t, w, n, state)
            out = tuple(x.clone() if isinstance(x, torch.Tensor) else x for x in out)
        value, grad_A, A0_tilde, state, s_total = out
        return A0_tilde, GuideInfo(step, num_steps, w, True, "", value, grad_A, state, s_total)

    def _gauss_newton(self, A: torch.Tensor, q_t: torch.Tensor, w: float, iters: int, state: Any):
        """``(C, dC/dA at A, A0_tilde, next state, total step length [...])``, ``iters`` iterations."""
        dec, rule = self.decoder, self.step_rule
        A_i, moved, s_total = A, None, None
        for it in range(iters):
            q, ctx = dec.decode_unchecked(A_i, q_t, state)
            value_i, grad_q = self.cost.evaluate_unchecked(q, q_t)
            grad_i = dec.pullback(ctx, grad_q)
            state = dec.next_state(ctx)
            s = rule.step_size(value_i, grad_i, w, moved)
            if it == 0:
                value, grad_A = value_i, grad_i
            A_i = A_i - s[..., None, None] * grad_i
            if iters > 1:
                move = s * grad_i.flatten(-2).abs().amax(-1)  # this iteration's l_inf move
                moved = move if moved is None else moved + move
            s_total = s if s_total is None else s_total + s
        if self.clip is not None:
            A_i = A_i.clamp(self.clip[0], self.clip[1])
        return value, grad_A, _finite_or(A_i, A), state, s_total

    def step_direction(self, grad_A: torch.Tensor) -> torch.Tensor:
        """The direction a guided step moves against: ``A0_tilde = A0_hat - w_k d``.

        The paper's update (this default) takes ``d = dC/dA [..., H, d]`` itself, the
        very tensor. Override it in a subclass to clip or precondition the step (the
        OmniGuide-style baseline clips its l2 norm per chunk). It runs inside the
        guided step on trusted tensors: no checks, no host synchronisation. A guide with
        a :class:`~nudge.gauss_newton.GaussNewtonStep` rule does not call it: that rule's
        direction is ``dC/dA`` and its length is what the rule sets.
        """
        return grad_A

    def _step(self, A: torch.Tensor, q_t: torch.Tensor, w: float, state: Any):
        """``(C [...], dC/dA [..., H, d], A0_tilde, next state)`` on checked inputs."""
        dec = self.decoder
        q, ctx = dec.decode_unchecked(A, q_t, state)
        value, grad_q = self.cost.evaluate_unchecked(q, q_t)  # q_t: the segment to step 1 (sub-steps)
        grad_A = dec.pullback(ctx, grad_q)
        A0_tilde = A - w * self.step_direction(grad_A)
        if self.clip is not None:
            A0_tilde = A0_tilde.clamp(self.clip[0], self.clip[1])
        return value, grad_A, _finite_or(A0_tilde, A), dec.next_state(ctx)

    def gradient(self, A0_hat: torch.Tensor, q_t: torch.Tensor, state: Any = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(C [...], dC/dA [..., H, d])`` at ``A0_hat`` (no step taken)."""
        A, q_t = self.decoder.check(A0_hat, q_t, state)
        q, ctx = self.decoder.decode_unchecked(A, q_t, state)
        value, grad_q = self.cost(q, q_t)
        return value, self.decoder.pullback(ctx, grad_q)

    def evaluate(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> ChunkEvaluation:
        """Cost and smallest clearance of a chunk ``A [..., H, d]`` from ``q_t [..., n_q]``.

        An explicit, separate computation (a decode and a cost evaluation): use it for
        ``C(A0_tilde)`` after a step, or in a trace. ``state`` seeds the decode as in
        :meth:`__call__`; nothing is kept.
        """
        A, q_t = self.decoder.check(A, q_t, state)
        with torch.inference_mode():
            q, _ = self.decoder.decode_unchecked(A, q_t, state)
            value, _ = self.cost.evaluate_unchecked(q, q_t)
            per_step = self.cost.diagnostics(q).min_clearance  # [..., H]
            clearance = (per_step.amin(-1) if per_step.shape[-1] else  # H = 0: no step, no contact
                         torch.full(per_step.shape[:-1], float("inf"), dtype=A.dtype, device=A.device))
        return ChunkEvaluation(value.clone(), clearance.clone())

    def __repr__(self) -> str:
        what = f"rho={self.rho!r}, kappa={self.kappa!r}" if self.rho is not None else f"w={self.weights!r}"
        rule = "" if self.step_rule is None else f", step_rule={self.step_rule!r}"
        return f"Guide({what}, schedule={self.schedule!r}{rule}, decoder={self.decoder!r}, cost={self.cost!r})"
