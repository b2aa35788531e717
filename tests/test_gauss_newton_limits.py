"""GaussNewtonStep at its limits (issue 23): a bool gain is refused, and a gradient whose
squared norm overflows float32 still gets a positive step (never a zero step of an active guide)."""

from __future__ import annotations

import pytest
import torch

from nudge.gauss_newton import GaussNewtonStep


@pytest.mark.parametrize("kw", [dict(gain=True), dict(gain=False), dict(trust_region=True)])
def test_bools_are_not_numbers(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        GaussNewtonStep(**kw)


@pytest.mark.parametrize("dtype, big", [(torch.float32, 1e20), (torch.float32, 1e25), (torch.float64, 1e160)])
def test_a_gradient_whose_square_overflows_gets_the_polyak_length(dtype, big):
    g = torch.zeros(2, 4, 3, dtype=dtype)
    g[0] = big
    g[0, 0, 0] = -big
    g[1, 1, 2] = 2.0  # an ordinary chunk beside it keeps its exact step
    C = torch.tensor([1e30 if dtype == torch.float32 else 1e300, 3.0], dtype=dtype)
    s = GaussNewtonStep().step_size(C, g, w=1.0)
    assert bool(torch.isfinite(s).all()) and float(s[0]) > 0
    want = 2 * float(C[0]) / (12 * big * big)  # 2 C / ||g||^2, in exact (Python) arithmetic
    assert float(s[0]) == pytest.approx(want, rel=1e-5)
    assert float(s[1]) == min(1.0, 2 * 3.0 / 4.0)
    assert bool(torch.isfinite(s[:, None, None] * g).all())
