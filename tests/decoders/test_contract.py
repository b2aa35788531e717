"""The subclass contract of ActionDecoder: a decoder that does not say how many action dims it
reads (``native_dim``) fails at construction with a message that says what to set."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.decoders import ActionDecoder


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda")


class _NoDim(ActionDecoder):
    def _decode(self, a, q_t, state=None):
        return a, None

    def _pullback(self, ctx, grad_q):
        return grad_q


class _ClassDim(_NoDim):
    native_dim = 7


@pytest.mark.parametrize("bad", [None, 0, -1, 2.5, True, "7"])
def test_a_missing_or_bad_native_dim_raises_at_construction(robot, bad):
    cls = _NoDim if bad is None else type("_Bad", (_NoDim,), {"native_dim": bad})
    with pytest.raises(ValueError, match=r"must set native_dim, the number of action dims it reads .*"
                                         r"before super\(\).__init__"):
        cls(robot)


def test_native_dim_as_a_class_attribute_sizes_the_action(robot):
    dec = _ClassDim(robot, action_dim=8)
    assert dec.native_dim == 7 and dec.action_dim == 8 and dec.arm_dims == list(range(7))
    A = torch.randn(1, 4, 8, dtype=torch.float64)
    q, _ = dec(A, torch.zeros(1, 7, dtype=torch.float64))
    assert torch.equal(q, A[..., :7])
