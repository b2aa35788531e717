"""The decoder protocol and the shared action handling every decoder uses.

A decoder maps a normalized action chunk ``A [..., H, d]`` and the current joints
``q_t [..., n_q]`` to a joint trajectory ``q [..., H, n_q]`` (SPEC section 3), and
pulls a joint-space gradient ``dC/dq [..., H, n_q]`` back to ``dC/dA [..., H, d]``
analytically, so it works inside ``torch.inference_mode()``.

Action handling shared by all decoders (:class:`ActionDecoder`):

- the decoder reads ``arm_dims`` of the action (default: the first ``native_dim``);
  other dims (gripper, ...) pass through and get a zero gradient;
- physical arm action ``a = alpha * A[..., arm_dims] + beta`` with
  ``alpha = action_scale * normalizer.scale`` and ``beta = action_scale * normalizer.offset``
  (the policy's normalization stats, then e.g. LIBERO's OSC scale +-1 -> 0.05 m / 0.5 rad),
  so ``dC/dA[..., arm_dims] = alpha * dC/da``.
"""

from __future__ import annotations

import functools

from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F

from nudge._consts import ConstCache
from .._checks import FLOAT_DTYPES, check_all_finite, check_float32, check_tensor
from ..robot.model import Robot
from .normalize import Normalizer

__all__ = ["Decoder", "ActionDecoder", "revcumsum"]


def revcumsum(x: torch.Tensor) -> torch.Tensor:
    """``sum_{i>=j} x_i`` along dim -2 (the pull-back of a cumulative sum over chunk steps)."""
    return x.sum(-2, keepdim=True) - torch.cumsum(x, dim=-2) + x


def _affine_consts(alpha, beta, dims, dtype: torch.dtype, device: torch.device):
    """``(alpha [k], beta [k], arm dims [k] long)`` in ``dtype`` on ``device``."""
    return (torch.as_tensor(alpha, dtype=dtype, device=device), torch.as_tensor(beta, dtype=dtype, device=device),
            torch.as_tensor(dims, dtype=torch.long, device=device))


@runtime_checkable
class Decoder(Protocol):
    """What :class:`nudge.Guide` needs from a decoder (subclass :class:`ActionDecoder` to
    get everything but the decode and pull-back maths).

    One checked boundary, a trusted kernel inside: :meth:`check` validates a chunk and
    the current joints once; :meth:`decode_unchecked` and :meth:`pullback` then trust
    their inputs (no checks, no host synchronisation beyond what the maths needs, e.g.
    an IK solver's early exit). ``decoder(A, q_t, state)`` is ``check`` then
    ``decode_unchecked``.

    No hidden state: a decoder whose decode benefits from a warm start (an IK seed)
    takes it as ``state`` and hands the next one out through :meth:`next_state`; the
    decoder object itself never changes. ``state=None`` is the cold start, and a
    stateless decoder returns None from :meth:`next_state`.
    """

    robot: Robot
    action_dim: int

    def check(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Validate ``A [..., H, d]``, ``q_t [..., n_q]`` and a warm start ``state`` (when not
        None); raise ``ValueError`` naming the bad one. Returns ``(A, q_t)``."""
        ...

    def decode_unchecked(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        """``A [..., H, d]``, ``q_t [..., n_q]`` (already checked) -> ``(q [..., H, n_q], ctx)``."""
        ...

    def __call__(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        """:meth:`check` then :meth:`decode_unchecked`."""
        ...

    def pullback(self, ctx: Any, grad_q: torch.Tensor) -> torch.Tensor:
        """``dC/dq [..., H, n_q]`` -> ``dC/dA [..., H, d]`` at the chunk ``ctx`` came from."""
        ...

    def next_state(self, ctx: Any) -> Any:
        """The warm start for the next decode of a similar chunk (None when stateless)."""
        ...


class ActionDecoder:
    """Base class: normalization, action scale, arm dims, input checks.

    A subclass (``examples/custom_decoder.py`` is a worked one) provides:

    - ``native_dim`` (int >= 1): how many action dims it reads, ``k`` (e.g.
      ``robot.n_q`` for joint targets, ``3 + rotation size`` for an end-effector pose).
      Set it as a class attribute, or on ``self`` in ``__init__`` *before*
      ``super().__init__(robot, ...)``: the base reads it there to size the action
      (``action_dim`` defaults to it) and raises ``ValueError`` when it is missing or
      not a positive int.
    - ``_decode(a [..., H, k], q_t [..., n_q], state) -> (q [..., H, n_q], ctx)``: ``a``
      are the physical arm actions (:meth:`physical`: normalization and
      ``action_scale`` already applied), ``ctx`` whatever the pull-back needs.
    - ``_pullback(ctx, grad_q [..., H, n_q]) -> dC/da [..., H, k]``: the analytic
      vector-Jacobian product of ``_decode`` w.r.t. ``a`` (the base applies ``alpha``
      and scatters it into the ``d`` action dims, zeros for the dims not read).

    Both are trusted kernels (inputs come checked, same dtype and device; return that
    dtype and device, no autograd needed: they run under ``torch.inference_mode()``).
    A decoder that keeps a warm start overrides :meth:`check_state` and
    :meth:`next_state` (see :class:`Decoder`).

    Args:
        robot: the robot whose joints the chunk drives.
        action_dim: total action width ``d`` (default ``native_dim``).
        arm_dims: indices of the ``native_dim`` dims this decoder reads (default the first).
        normalizer: the policy's action normalizer over all ``d`` dims (default identity).
        action_scale: per-dim physical scale of the arm dims (``[k]`` or a scalar), e.g.
            LIBERO OSC ``(0.05, 0.05, 0.05, 0.5, 0.5, 0.5)``.
    """

    native_dim: int  # no default: each subclass says it (class doc)

    def __init__(
        self,
        robot: Robot,
        *,
        action_dim: int | None = None,
        arm_dims: Sequence[int] | None = None,
        normalizer: Normalizer | None = None,
        action_scale: float | Sequence[float] | None = None,
    ):
        self.robot = robot
        k = getattr(self, "native_dim", None)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"{type(self).__name__} must set native_dim, the number of action dims it reads "
                             f"(an int >= 1, e.g. robot.n_q for joint targets), as a class attribute or on self "
                             f"before super().__init__(robot, ...); got {k!r}")
        k = self.native_dim = int(k)
        d = k if action_dim is None else int(action_dim)
        dims = list(range(k)) if arm_dims is None else [int(i) for i in arm_dims]
        if len(dims) != k or len(set(dims)) != k or not all(0 <= i < d for i in dims):
            raise ValueError(f"{type(self).__name__} reads {k} action dims: arm_dims must be {k} distinct "
                             f"indices in [0, {d}), got {arm_dims!r} (action_dim={d})")
        self.action_dim = d
        self.arm_dims = dims
        self._prefix = dims == list(range(k))
        norm = normalizer or Normalizer.identity(d)
        if norm.dim != d:
            raise ValueError(f"normalizer has {norm.dim} dims but the action has {d}")
        self.normalizer = norm
        scale = np.ones(k) if action_scale is None else np.broadcast_to(np.asarray(action_scale, float), (k,))
        if not (np.isfinite(scale).all() and (scale != 0).all()):
            raise ValueError(f"action_scale must be finite and non-zero, got {action_scale!r}")
        check_float32(scale, "action_scale")
        self.action_scale = scale.copy()
        self._alpha = norm.scale[dims] * scale
        self._beta = norm.offset[dims] * scale
        # float64 constants a float32 chunk would turn into inf (the weights' rule)
        check_float32(self._alpha, "action_scale * normalizer.scale (the arm dims' alpha)")
        check_float32(self._beta, "action_scale * normalizer.offset (the arm dims' beta)")
        self._affine = not (np.all(self._alpha == 1.0) and np.all(self._beta == 0.0))
        self._c = ConstCache(functools.partial(_affine_consts, self._alpha, self._beta, dims))

    # ------------------------------------------------------------------ helpers

    def check(self, A: object, q_t: object, state: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Validate ``A [..., H, d]`` and ``q_t [..., n_q]`` with matching batch dims, and ``state``.

        Both float32 or float64 (float16 / bfloat16 raise: cast the chunk), one device
        (checked before any value is read), one dtype, finite, and not so large that
        their sum overflows; a warm start ``state`` as :meth:`check_state` says: one host
        synchronisation in all.
        """
        d, n_q = self.action_dim, self.robot.n_q
        A = check_tensor(A, "A0_hat", last_dims=(None, d), expected=f"[..., H, {d}]", finite=False,
                         dtypes=FLOAT_DTYPES)
        q_t = check_tensor(q_t, "q_t", last_dims=(n_q,), expected=f"[..., {n_q}]", finite=False,
                           dtypes=FLOAT_DTYPES)
        if q_t.device != A.device:  # before any value is read (that would fail across devices)
            raise ValueError(f"q_t is on device {q_t.device} but A0_hat on {A.device}: both must be on one device")
        if q_t.dtype != A.dtype:
            raise ValueError(f"q_t dtype {q_t.dtype} must match A0_hat ({A.dtype})")
        if q_t.shape[:-1] != A.shape[:-2]:
            raise ValueError(f"q_t must have shape {tuple(A.shape[:-2]) + (n_q,)} to match the chunk "
                             f"{tuple(A.shape)} (one current joint vector per chunk), got {tuple(q_t.shape)}")
        check_all_finite((A, "A0_hat"), (q_t, "q_t"), *self.check_state(state, A))  # the boundary's one sync
        return A, q_t

    def check_state(self, state: Any, A: torch.Tensor) -> list[tuple[torch.Tensor, str]]:
        """Shape-check a warm start for chunk ``A``; returns the tensors whose values the
        boundary's one finiteness test must cover. This decoder keeps no state: anything
        but None raises (a state from another decoder is a bug, not a cold start)."""
        if state is not None:
            raise ValueError(f"{type(self).__name__} keeps no warm start, but a state was given "
                             f"({type(state).__name__}); pass state=None")
        return []

    def physical(self, A: torch.Tensor) -> torch.Tensor:
        """Normalized chunk ``[..., H, d]`` -> physical arm actions ``[..., H, k]``."""
        alpha, beta, idx = self._c(A.dtype, A.device)
        arm = A[..., : self.native_dim] if self._prefix else A.index_select(-1, idx)
        return arm * alpha + beta if self._affine else arm

    # ------------------------------------------------------------------ protocol
    def __call__(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        """Checked decode: ``A [..., H, d]``, ``q_t [..., n_q]`` -> ``(q [..., H, n_q], ctx)``."""
        A, q_t = self.check(A, q_t, state)
        return self.decode_unchecked(A, q_t, state)

    def decode_unchecked(self, A: torch.Tensor, q_t: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        """The decode kernel (inputs as :meth:`check` returns them; see :class:`Decoder`)."""
        return self._decode(self.physical(A), q_t, state)

    def next_state(self, ctx: Any) -> Any:
        """None: this decoder keeps no warm start (see :class:`Decoder`)."""
        return None

    def pullback(self, ctx: Any, grad_q: torch.Tensor) -> torch.Tensor:
        alpha, _, idx = self._c(grad_q.dtype, grad_q.device)
        g = self._pullback(ctx, grad_q)  # [..., H, k] w.r.t. the physical arm actions
        if self._affine:
            g = g * alpha  # w.r.t. the normalized arm dims
        extra = self.action_dim - self.native_dim
        if self._prefix:
            return F.pad(g, (0, extra)) if extra else g
        out = g.new_zeros(*g.shape[:-1], self.action_dim)
        return out.index_copy(-1, idx, g)

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any]:
        raise NotImplementedError

    def _pullback(self, ctx: Any, grad_q: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(robot={self.robot.name!r}, action_dim={self.action_dim}, "
                f"arm_dims={self.arm_dims}, normalizer={self.normalizer.mode!r})")
