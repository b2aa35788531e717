"""Float32 limits of the decoders (issue 23, bugs 3 and 4).

A far EEF target (one waypoint at 1e20 m) stays finite through IK (the target is clamped
to +-1e18 m per coordinate, see nudge.ik), and a decoder constant beyond float32's range
raises at construction, naming the constant.
"""

from __future__ import annotations

import pytest
import torch

import nudge
from nudge.decoders import EEFDelta, EEFPose, JointDelta, JointPose, Normalizer
from nudge.ik import IKConfig, solve_ik
from nudge.world import Box, Union
from tests.conftest import READY



def _far_chunk(d: int, far: float, axis: int = 0) -> torch.Tensor:
    A = torch.zeros(2, 6, d)
    A[..., 0], A[..., 2] = 0.02, 0.01
    A[1, 3, axis] = far  # one waypoint of the second chunk far away
    return A


@pytest.mark.parametrize("axis", [0, 3], ids=["position", "rotation"])
@pytest.mark.parametrize("far", [1e20, 1e30, -3e38])
@pytest.mark.parametrize("cls, kw", [(EEFPose, {}), (EEFDelta, {}), (EEFDelta, {"frame": "ee"}),
                                     (EEFPose, {"rotation": "quaternion"}), (EEFDelta, {"rotation": "rot6d"})],
                         ids=["pose", "delta-base", "delta-ee", "pose-quaternion", "delta-rot6d"])
def test_far_eef_targets_give_a_finite_guided_chunk_in_float32(panda, cls, kw, far, axis):
    """A far waypoint, in position or in rotation (was NaN: the rotation's squared norm
    overflowed float32 at 1e20), decodes to finite joints and a finite guided chunk."""
    dec = cls(panda, **kw)
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    guide = nudge.Guide(nudge.CollisionCost(panda, world, d_safe=0.03), dec, w=1.0)
    q_t = torch.tensor(READY).expand(2, 7)
    A = _far_chunk(dec.action_dim, far, axis)
    if kw.get("rotation") == "quaternion":
        A[..., 3] += 1.0  # the identity rotation, wxyz
    if kw.get("rotation") == "rot6d":
        A[..., 3], A[..., 7] = A[..., 3] + 1.0, A[..., 7] + 1.0  # the identity's first two columns
    if cls is EEFPose:
        A[..., :3] += panda.ee_pose(q_t)[:, None, :3, 3]  # absolute targets near the hand
    q, ctx = dec(A, q_t)
    assert bool(torch.isfinite(q).all())
    if axis == 0:
        assert not bool(ctx.ik.converged[1, 3])  # unreachable, reported as such
    out, _ = guide(A, q_t, step=1, num_steps=1)
    assert bool(torch.isfinite(out).all())


@pytest.mark.parametrize("dtype, far", [(torch.float32, 1e20), (torch.float64, 1e200)])
def test_solve_ik_of_a_far_target_is_finite_and_unconverged(panda, dtype, far):
    q_t = torch.tensor(READY, dtype=dtype)
    T = panda.ee_pose(q_t).clone()
    T[0, 3] = far
    res = solve_ik(panda, T, q_t, IKConfig(max_iters=5))
    assert bool(torch.isfinite(res.q).all()) and bool(torch.isfinite(res.pos_err).all())
    assert not bool(res.converged)
    # a reachable target is untouched by the clamp: same answer as before
    T2 = panda.ee_pose(q_t).clone()
    T2[0, 3] += 0.01
    assert bool(solve_ik(panda, T2, q_t).converged)


@pytest.mark.parametrize("make, name", [
    (lambda r: JointDelta(r, action_scale=1e39), "action_scale"),
    (lambda r: JointPose(r, action_scale=[1.0] * 6 + [-1e39]), "action_scale"),
    (lambda r: JointDelta(r, normalizer=Normalizer.from_stats({"min": [-1e39] * 7, "max": [1e39] * 7})),
     r"Normalizer\('min_max'\).scale"),
    (lambda r: JointDelta(r, normalizer=Normalizer.from_stats({"mean": [1e39] * 7, "std": [1.0] * 7},
                                                             "mean_std")), r"Normalizer\('mean_std'\).offset"),
    (lambda r: EEFDelta(r, action_scale=1e20, normalizer=Normalizer.from_stats({"min": [-1e20] * 6,
                                                                                 "max": [1e20] * 6})),
     "alpha"),
], ids=["scale", "scale-one-dim", "minmax-1e39", "mean-1e39", "product"])
def test_decoder_constants_beyond_float32_raise_naming_the_constant(panda, make, name):
    with pytest.raises(ValueError, match=name + ".*not representable in float32"):
        make(panda)


def test_constants_within_float32_still_decode(panda):
    dec = JointDelta(panda, action_scale=1e-3,
                     normalizer=Normalizer.from_stats({"min": [-3e30] * 7, "max": [3e30] * 7}))
    q, _ = dec(torch.full((1, 4, 7), 1e-30), torch.tensor(READY)[None])
    assert bool(torch.isfinite(q).all())


def test_a_decode_that_overflows_float32_leaves_the_chunk_as_the_policy_made_it(panda):
    """Constants within float32 whose products overflow (a normalizer spanning +-3e38; was: an
    all-NaN guided chunk reported active) decode to non-finite joints: the guide then returns
    that chunk's estimate unchanged, never NaN, and guides the other chunks as before."""
    norm = Normalizer.from_stats({"min": [-3e38] * 7, "max": [3e38] * 7})
    wide, fine = JointDelta(panda, normalizer=norm), JointDelta(panda)
    world = Union([Box(center=(0.45, 0.0, 0.45), half_extents=(0.06, 0.08, 0.06))])
    q_t = torch.tensor(READY).expand(2, 7)
    A = torch.full((2, 4, 7), 0.5)
    out, info = nudge.Guide(nudge.CollisionCost(panda, world, d_safe=0.03), wide, w=1.0)(A, q_t, step=1, num_steps=1)
    assert bool(torch.isfinite(out).all()) and torch.equal(out, A)
    A = torch.zeros(2, 4, 7)
    A[0, :, 0] = 0.3  # the first chunk sweeps into the box, the second stays put
    guide = nudge.Guide(nudge.CollisionCost(panda, world, d_safe=0.03), fine, w=1.0)
    out, _ = guide(A, q_t, step=1, num_steps=1)
    ref = A - guide.gradient(A, q_t)[1]
    assert torch.equal(out, ref)  # finite steps: bit for bit the paper's update
