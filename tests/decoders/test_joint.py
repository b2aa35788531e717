"""Joint-pose and joint-delta decoders: forward and the pull-back through the whole chain."""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.decoders import JointDelta, JointPose, Normalizer
from nudge.world import Box, Union
from tests.conftest import READY, central_fd, chain_gradient, seeded


def _stats(d):
    g = seeded(3)
    lo = -0.1 - torch.rand(d, generator=g, dtype=torch.float64)
    return {"min": lo, "max": lo + 0.2 + torch.rand(d, generator=g, dtype=torch.float64)}


def test_joint_delta_forward_is_a_cumulative_sum(panda):
    dec = JointDelta(panda)
    A = torch.randn(2, 5, 7, dtype=torch.float64)
    q_t = torch.randn(2, 7, dtype=torch.float64)
    q, _ = dec(A, q_t)
    expect = torch.stack([q_t + A[:, : i + 1].sum(1) for i in range(5)], dim=1)
    torch.testing.assert_close(q, expect)


def test_joint_pose_reads_permuted_dims_and_unnormalizes(panda):
    norm = Normalizer.from_stats(_stats(9), "min_max")
    dims = [8, 0, 1, 2, 3, 4, 5]  # gripper-first layouts exist; dims 6, 7 are extras
    dec = JointPose(panda, action_dim=9, arm_dims=dims, normalizer=norm)
    A = torch.rand(3, 4, 9, dtype=torch.float64) * 2 - 1
    q, _ = dec(A, torch.zeros(3, 7, dtype=torch.float64))
    torch.testing.assert_close(q, norm.unnormalize(A)[..., dims])


@pytest.mark.parametrize("cls", [JointPose, JointDelta])
def test_pullback_matches_finite_differences_through_the_chain(panda, cls):
    """actions (normalized, with a gripper dim) -> joints -> collision cost, float64."""
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    cost = nudge.CollisionCost(panda, world, d_safe=0.03)
    norm = Normalizer.from_stats(_stats(8), "min_max")
    dec = cls(panda, action_dim=8, normalizer=norm)
    q_t = torch.tensor([READY], dtype=torch.float64)
    g = seeded(1)
    if cls is JointPose:
        A = norm.normalize(torch.cat([q_t.expand(6, 7), torch.zeros(6, 1, dtype=torch.float64)], -1))[None]
        A = A + 0.4 * torch.randn(1, 6, 8, generator=g, dtype=torch.float64)
    else:
        A = norm.normalize(torch.zeros(1, 6, 8, dtype=torch.float64)) + 0.3 * torch.randn(
            1, 6, 8, generator=g, dtype=torch.float64)

    grad, C = chain_gradient(dec, cost, A, q_t)
    assert float(C(A)) > 0, "fixture must be in contact"
    fd = central_fd(C, A, batch_dims=1)
    assert float((grad - fd).norm() / fd.norm()) < 1e-5
    assert torch.equal(grad[..., 7], torch.zeros_like(grad[..., 7])), "gripper dim must get zero gradient"


def test_shape_errors_name_the_tensors(panda):
    dec = JointDelta(panda, action_dim=8)
    with pytest.raises(ValueError, match=r"A0_hat must have shape \[\.\.\., H, 8\]"):
        dec(torch.zeros(2, 16, 7), torch.zeros(2, 7))
    with pytest.raises(ValueError, match=r"q_t must have shape \(2, 7\)"):
        dec(torch.zeros(2, 16, 8), torch.zeros(3, 7))
    with pytest.raises(ValueError, match="q_t must have shape"):
        dec(torch.zeros(2, 16, 8), torch.zeros(2, 6))
    with pytest.raises(ValueError, match="arm_dims"):
        JointDelta(panda, action_dim=8, arm_dims=[0, 1, 2])
    bad = torch.zeros(1, 4, 8)
    bad[0, 2, 1] = float("inf")
    with pytest.raises(ValueError, match="A0_hat contains"):
        dec(bad, torch.zeros(1, 7))
