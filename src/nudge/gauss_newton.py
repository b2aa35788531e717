"""A per-chunk guided step from the hinge residuals: the Gauss-Newton (Polyak) step.

The paper's update moves every chunk by ``w_k dC/dA`` with one global scale ``w_k`` (set
through ``rho`` and the typical gradient size ``kappa``). The step a chunk needs depends
on how deep its spheres are, not on how large its gradient is: one global scale is too
weak for a chunk deep in the box (the denoiser pulls it back) and too strong for one that
grazes the margin. :class:`GaussNewtonStep` sets the step length per chunk from the
residuals themselves.

Derivation. Write the cost as a sum of squared hinge residuals over the violated spheres
(chunk steps ``i``, spheres ``j``, sub-steps included when the cost has them)::

    C(A) = ||h(A)||^2,   h_ij = [d_safe + r_j - phi(p_ij(A))]_+,   g = dC/dA = 2 J^T h

with ``J = dh/dA`` (the rows of the spheres with ``h > 0``). The residual norm
``f = ||h|| = sqrt(C)`` has the known minimum ``f* = 0`` (every sphere at least
``d_safe`` clear). Polyak's step for a function with known minimum, along its gradient
``grad f = g / (2 sqrt(C))``, is ``delta = -(f - f*) grad f / ||grad f||^2``, that is::

    delta = -eta g,   eta = 2 C / ||g||_2^2          (per chunk, [...])

It is also the exact line search of the Gauss-Newton model along ``-g``: with
``h(A + delta) ~ h + J delta`` the linearised residual's component along ``h`` is
``h^T (h - 2 eta J J^T h) = ||h||^2 - 2 eta ||J^T h||^2 = ||h||^2 - eta ||g||^2 / 2 = 0``
(use ``J^T h = g / 2``). For
one violated sphere it is the Gauss-Newton step ``delta = -h grad h / ||grad h||^2``,
which puts that sphere exactly on the margin to first order; for ``n`` equal residuals it
is the same step, independent of ``n`` (the paper's step grows with ``n``). Its length is
proportional to the depth of penetration, not to the gradient's size.

The guided update with this rule, per chunk::

    s        = min(w_k, gain * eta, (trust_region - moved) / ||g||_inf)      [...]
    A0_tilde = A0_hat - s g

* ``w_k`` (from ``w`` or ``rho`` and ``kappa``, as for the paper's step) caps the step at
  the paper's own: ``w_k = 0`` is the identity, schedules work unchanged, and a large
  ``rho`` lets the residual-based length decide alone;
* ``gain`` scales the Polyak length (1 lands the linearised hinge on zero; more
  overshoots into the margin, against the denoiser's pull back);
* ``trust_region`` bounds the move in action space: ``||A0_tilde - A0_hat||_inf <=
  trust_region`` (normalized action units; the linearisation is only trusted that far,
  and an early, noisy estimate cannot be thrown across modes);
* ``iters`` > 1 repeats the step on the last denoising step (``k = 1``, whose estimate
  the sampler returns): each iteration decodes the moved chunk again and takes the step
  from the new residuals (the Gauss-Newton iteration), with the trust region counted on
  the total move (``moved`` is the l_inf norm of the moves so far, so by the triangle
  inequality the total stays inside it). Other steps take one iteration.

A chunk without violated spheres has ``C = 0`` and ``g = 0``: ``s = 0``, it is returned
unchanged. A chunk with ``C > 0`` but ``g = 0`` (only spheres that cannot move, e.g. on
the base) cannot be helped by any step: ``s = 0`` too, never ``0 / 0``.
A gradient whose squared norm overflows the dtype (float32: ``|g| > 1.8e19``) gets the
same length computed from ``g / ||g||_inf`` (never a zero step from ``C / inf``).

Shapes: ``A [..., H, d]``, ``g [..., H, d]``, ``C [...]``; everything runs inside the
guided step on trusted tensors, without host synchronisation (so it compiles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["GaussNewtonStep"]


@dataclass(frozen=True)
class GaussNewtonStep:
    """The per-chunk Gauss-Newton (Polyak) step rule for :class:`nudge.Guide` (module doc).

    Attributes:
        gain: multiplier of the Polyak length ``2 C / ||g||^2``; a finite number ``> 0``,
            not a bool (1: the linearised hinge lands on zero).
        trust_region: largest total move ``||A0_tilde - A0_hat||_inf`` of one guide call,
            in normalized action units; finite ``> 0`` or ``inf`` (no bound).
        iters: Gauss-Newton iterations on the last denoising step (``k = 1``), an int
            ``>= 1``; every other step takes one. Each iteration costs one guided step.
    """

    gain: float = 1.0
    trust_region: float = math.inf
    iters: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.gain, bool) or not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain)
                                               and self.gain > 0):
            raise ValueError(f"GaussNewtonStep.gain must be a finite number > 0 (1 = the Polyak length), "
                             f"got {self.gain!r}")
        if isinstance(self.trust_region, bool) or not (isinstance(self.trust_region, (int, float))
                                                       and self.trust_region > 0
                and not math.isnan(self.trust_region)):
            raise ValueError(f"GaussNewtonStep.trust_region must be > 0 (normalized action units) or inf, "
                             f"got {self.trust_region!r}")
        if not (isinstance(self.iters, int) and not isinstance(self.iters, bool) and self.iters >= 1):
            raise ValueError(f"GaussNewtonStep.iters must be an int >= 1 (iterations on the last step), "
                             f"got {self.iters!r}")

    def iterations(self, step: int) -> int:
        """Iterations at denoising step ``k = step``: ``iters`` at ``k = 1``, else 1."""
        return self.iters if step == 1 else 1

    def step_size(self, value: torch.Tensor, grad_A: torch.Tensor, w: float,
                  moved: torch.Tensor | None = None) -> torch.Tensor:
        """``s [...]`` = ``min(w, gain 2C / ||g||^2, (trust_region - moved) / ||g||_inf)``, 0 where ``g = 0``.

        Args:
            value: ``C [...]`` at the chunk; grad_A: ``g = dC/dA [..., H, d]`` there.
            w: the guide's weight at this step (the cap; finite ``>= 0``).
            moved: ``[...]`` l_inf length of the moves already taken in this call (None: 0).
        """
        flat = grad_A.flatten(-2)
        gg = flat.pow(2).sum(-1)                                   # ||g||_2^2 [...]
        g_inf = flat.abs().amax(-1) if flat.shape[-1] else gg      # ||g||_inf [...]
        nz = gg > 0
        tiny = torch.finfo(gg.dtype).tiny
        s = torch.where(nz, (2.0 * self.gain) * value / gg.clamp_min(tiny), torch.zeros_like(gg))
        # ||g||^2 beyond the dtype (float32: |g| > 1.8e19): the same length from g / ||g||_inf,
        # where the squares are in [0, 1] (else inf would make it a zero step of an active guide)
        g_top = g_inf.clamp_min(tiny)
        ss = (flat / g_top.unsqueeze(-1)).pow(2).sum(-1)  # ||g||^2 / ||g||_inf^2, in [1, H d]
        s = torch.where(torch.isinf(gg), (2.0 * self.gain) * (value / g_top) / (g_top * ss.clamp_min(1.0)), s)
        s = s.clamp_max(w)
        if math.isfinite(self.trust_region):
            room = self.trust_region if moved is None else (self.trust_region - moved).clamp_min(0.0)
            s = torch.minimum(s, torch.where(nz, room / g_inf.clamp_min(tiny), torch.zeros_like(gg)))
        return s
