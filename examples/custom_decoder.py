"""A decoder of your own: joint deltas through a first-order low-pass filter.

Some controllers smooth the commanded joint velocity: with ``v_0 = 0``,
``v_i = beta v_{i-1} + (1 - beta) a_i`` and ``q_{t+i} = q_t + sum_{j<=i} v_j``. Subclass
``ActionDecoder``, say how many action dims the decoder reads (``native_dim``), and write
the decode and its analytic pull-back; normalization, ``action_scale``, extra action dims
(a gripper) and the input checks come from the base. The script checks the pull-back
against float64 central finite differences through the whole chain (normalizer, scale, a
gripper dim that passes through), then guides a chunk with it, and exits non-zero if a
check fails.

    python examples/custom_decoder.py
"""

from __future__ import annotations

import torch

import nudge
from nudge.decoders import ActionDecoder, Normalizer, revcumsum
from nudge.world import Box, Union


class LowPassDelta(ActionDecoder):
    """Low-pass filtered joint deltas (module doc), ``beta`` in ``[0, 1)``.

    In matrix form ``v = W a`` with ``W [H, H]`` lower triangular,
    ``W_ij = (1 - beta) beta^(i - j)`` for ``i >= j``, and ``q = q_t + cumsum(v)``; so the
    pull-back is ``dC/da = W^T revcumsum(dC/dq)`` (the transpose of each linear step, in
    reverse order).
    """

    def __init__(self, robot, beta: float = 0.6, **kw):
        if not 0.0 <= beta < 1.0:
            raise ValueError(f"beta must be in [0, 1), got {beta!r}")
        self.beta = float(beta)
        self.native_dim = robot.n_q  # one action dim per joint; must be set before super().__init__
        super().__init__(robot, **kw)

    def _filter(self, H: int, like: torch.Tensor) -> torch.Tensor:
        """``W [H, H]`` in the dtype and on the device of ``like``."""
        i = torch.arange(H, device=like.device)
        lag = (i[:, None] - i[None, :]).to(like.dtype)
        return torch.where(lag >= 0, (1 - self.beta) * self.beta ** lag.clamp_min(0), torch.zeros_like(lag))

    def _decode(self, a: torch.Tensor, q_t: torch.Tensor, state=None):
        """``a [..., H, n_q]`` physical deltas (rad), ``q_t [..., n_q]`` -> ``q [..., H, n_q]``."""
        W = self._filter(a.shape[-2], a)
        return q_t.unsqueeze(-2) + torch.cumsum(W @ a, dim=-2), W

    def _pullback(self, W: torch.Tensor, grad_q: torch.Tensor) -> torch.Tensor:
        """``dC/dq [..., H, n_q]`` -> ``dC/da [..., H, n_q]``."""
        return W.transpose(-1, -2) @ revcumsum(grad_q)


def main() -> int:
    failures = []

    def check(ok: bool, what: str) -> None:
        print(f"  [{'ok' if ok else 'FAILED'}] {what}")
        if not ok:
            failures.append(what)

    robot = nudge.load_robot("panda", spheres="arm_hand")
    # A policy's 8-dim action: 7 joint deltas (normalized to [-1, 1] from +-0.1 rad) and a gripper.
    norm = Normalizer.from_stats({"min": [-0.1] * 7 + [0.0], "max": [0.1] * 7 + [1.0]}, "min_max")
    decoder = LowPassDelta(robot, beta=0.6, action_dim=8, normalizer=norm)
    print(decoder)

    print("the pull-back against float64 central differences (h = 1e-6)")
    gen = torch.Generator().manual_seed(0)
    A = torch.rand(2, 12, 8, generator=gen, dtype=torch.float64) * 2 - 1
    q_t = torch.rand(2, 7, generator=gen, dtype=torch.float64) - 0.5
    G = torch.randn(2, 12, 7, generator=gen, dtype=torch.float64)  # a joint-space gradient dC/dq
    q, ctx = decoder(A, q_t)
    analytic = decoder.pullback(ctx, G)
    fd = torch.zeros_like(A)
    h = 1e-6
    for idx in range(A[0].numel()):  # d (sum G * q) / dA, entry by entry (both batch rows at once)
        dA = torch.zeros(A[0].numel(), dtype=torch.float64)
        dA[idx] = h
        dA = dA.view(A.shape[1:])
        plus, _ = decoder(A + dA, q_t)
        minus, _ = decoder(A - dA, q_t)
        fd.view(2, -1)[:, idx] = ((plus - minus) * G).sum((-1, -2)) / (2 * h)
    err = float((analytic - fd).abs().max())
    check(err < 1e-8, f"max |pull-back - finite differences| = {err:.1e}")
    check(bool((analytic[..., 7] == 0).all()), "the gripper dim gets a zero gradient")
    steady = decoder(torch.full((1, 40, 8), 1.0, dtype=torch.float64), torch.zeros(1, 7, dtype=torch.float64))[0]
    step = steady[0, -1] - steady[0, -2]
    check(float((step - 0.1).abs().max()) < 1e-8, "a constant command settles to its delta (0.1 rad per step)")

    print("in a guide: a chunk sweeping the hand through a box")
    world = Union([Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))])
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    q_t = torch.tensor([[-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78]])
    delta = torch.zeros(1, 16, 8)
    delta[..., 0] = 0.1  # joint 1 at full speed, through the box
    A = norm.normalize(delta)
    kappa = nudge.calibrate_kappa(cost, decoder, A, q_t).kappa
    guide = nudge.Guide(cost, decoder, rho=0.5, kappa=kappa)
    before = guide.evaluate(A, q_t)
    for k in range(10, 0, -1):  # the guide's ten updates of one chunk, as a sampler would call it
        A, _ = guide(A, q_t, step=k, num_steps=10)
    after = guide.evaluate(A, q_t)
    print(f"  cost {float(before.cost):.4f} -> {float(after.cost):.4f}, "
          f"min clearance {1e3 * float(before.min_clearance):.1f} -> {1e3 * float(after.min_clearance):.1f} mm")
    check(float(before.cost) > 0 and float(after.cost) < 0.1 * float(before.cost), "guidance lowers the cost tenfold")

    print("a decoder that does not set native_dim fails at construction, saying what to set")

    class Forgetful(ActionDecoder):
        def _decode(self, a, q_t, state=None):
            return a, None

        def _pullback(self, ctx, grad_q):
            return grad_q

    try:
        Forgetful(robot)
        check(False, "Forgetful(robot) raised")
    except ValueError as exc:
        print(f"  ValueError: {exc}")
        check("native_dim" in str(exc), "the message names native_dim")

    print("all checks passed" if not failures else f"{len(failures)} check(s) FAILED")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
