"""Shared test helpers: the Panda and its READY pose, seeded generators, finite differences.

``READY`` is the built-in Panda's ``ready`` pose (its ``robot.yml``; see that folder's
README), as a tuple so ``torch.tensor(READY)`` gives float32 and
``torch.tensor(READY, dtype=torch.float64)`` float64. The reference files (used for
comparison only, never shipped) are found by ``tests/_reference.py``'s ``reference_dir``.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

import nudge

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "src" / "nudge" / "robot" / "assets"

# The Panda's ``ready`` pose, q [7]: the TCP at about (0.48, 0, 0.41) m, the hand pointing down.
READY: tuple[float, ...] = tuple(nudge.load_robot("panda").pose("ready").tolist())

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.fixture(scope="session")
def panda():
    """The built-in Panda with its default spheres (robots are immutable: one per session)."""
    return nudge.load_robot("panda")


def seeded(seed: int) -> torch.Generator:
    """A CPU generator seeded with ``seed``."""
    return torch.Generator().manual_seed(seed)


@pytest.fixture
def gen() -> torch.Generator:
    """A fresh generator seeded with 0 for every test."""
    return seeded(0)


def random_q(robot, n: int, gen: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """``[n, n_q]`` uniform within the joint limits (``[-pi, pi]`` for unbounded joints)."""
    lo = robot.lower_limits.clamp(min=-torch.pi)
    hi = robot.upper_limits.clamp(max=torch.pi)
    u = torch.rand(n, robot.n_q, generator=gen, dtype=torch.float64)
    return (lo + u * (hi - lo)).to(dtype)


def central_fd(f, x: torch.Tensor, eps: float = 1e-6, batch_dims: int = 0) -> torch.Tensor:
    """Central differences ``(f(x + eps e_i) - f(x - eps e_i)) / (2 eps)``: the Jacobian of ``f``.

    ``x [*B, *E]`` float64, where ``B`` is its first ``batch_dims`` dimensions: ``f(x)
    [*B, *Y]`` must have row ``b`` depend on ``x[b]`` only, so every row is perturbed at
    once (``prod(E)`` pairs of evaluations). With ``batch_dims = 0`` (no such assumption)
    ``f(x)`` may have any shape ``[*Y]``. Returns ``[*B, *Y, *E]``; for a scalar ``f`` that
    is the gradient, shaped like ``x``.

    Raises:
        ValueError: ``x`` is not float64 (float32 differences are too coarse to test by).
    """
    if x.dtype != torch.float64:
        raise ValueError(f"central_fd needs a float64 x, got {x.dtype}")
    E = x.shape[batch_dims:]
    cols = []
    for i in range(math.prod(E)):
        d = torch.zeros(math.prod(E), dtype=x.dtype, device=x.device)
        d[i] = eps
        d = d.view(E)
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    J = torch.stack(cols, dim=-1)
    return J.reshape(*J.shape[:-1], *E)


def chain_gradient(decoder, cost, A: torch.Tensor, q_t: torch.Tensor):
    """Analytic ``dC/dA`` through decoder and cost, and the cost function of ``A``."""
    def C(a):
        return cost(decoder(a, q_t)[0])[0]

    q, ctx = decoder(A, q_t)
    return decoder.pullback(ctx, cost(q)[1]), C
