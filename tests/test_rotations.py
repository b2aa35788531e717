"""Rotation representations, SO(3) exp/log and their Jacobians (nudge.rotations)."""

from __future__ import annotations

import math

import pytest
import torch

from nudge import rotations as rot
from tests.conftest import central_fd

D = torch.float64
# Angles that exercise the special cases: 0, Taylor branches, generic, near pi, pi.
ANGLES = [0.0, 1e-12, 1e-8, 1e-4, 0.1, 0.4999, 0.5001, 1.0, 2.5, math.pi - 1e-3, math.pi - 1e-6, math.pi]


def unit(n: int, gen: torch.Generator) -> torch.Tensor:
    v = torch.randn(n, 3, generator=gen, dtype=D)
    return v / v.norm(dim=-1, keepdim=True)


def random_R(n: int, gen: torch.Generator) -> torch.Tensor:
    angle = math.pi * torch.rand(n, 1, generator=gen, dtype=D)
    return rot.axis_angle_to_matrix(unit(n, gen) * angle)


def vee(M: torch.Tensor) -> torch.Tensor:
    return torch.stack([M[..., 2, 1], M[..., 0, 2], M[..., 1, 0]], dim=-1)


def fd_omega(rep: str, a: torch.Tensor, frame: str, h: float = 1e-6) -> torch.Tensor:
    """Central differences of ``R(a)``: ``vee(dR R^T)`` (space) or ``vee(R^T dR)`` (body)."""
    R = rot.to_matrix(rep, a)[..., None, :, :]  # [..., 1, 3, 3]
    dR = central_fd(lambda x: rot.to_matrix(rep, x), a, eps=h, batch_dims=a.ndim - 1).movedim(-1, -3)  # [..., n, 3, 3]
    M = dR @ R.transpose(-1, -2) if frame == "space" else R.transpose(-1, -2) @ dR
    return vee(M).transpose(-1, -2)  # [..., 3, n]


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


# ------------------------------------------------------------------- exp / log
@pytest.mark.parametrize("angle", ANGLES)
def test_axis_angle_round_trip(angle, gen):
    r = unit(16, gen) * angle
    R = rot.axis_angle_to_matrix(r)
    eye = torch.eye(3, dtype=D)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye.expand_as(R), atol=1e-14)
    assert torch.allclose(torch.linalg.det(R), torch.ones(16, dtype=D), atol=1e-14)
    r2 = rot.matrix_to_axis_angle(R)
    assert torch.allclose(rot.axis_angle_to_matrix(r2), R, atol=1e-13)
    assert torch.allclose(r2.norm(dim=-1), torch.full((16,), angle, dtype=D), atol=1e-9)
    if angle < math.pi - 1e-4:  # at pi, r and -r are the same rotation
        assert torch.allclose(r2, r, atol=1e-12)


def test_exp_matches_matrix_exponential(gen):
    r = unit(8, gen) * torch.rand(8, 1, generator=gen, dtype=D) * 3
    assert torch.allclose(rot.axis_angle_to_matrix(r), torch.linalg.matrix_exp(rot.skew(r)), atol=1e-13)


def test_exp_small_angle_is_first_order(gen):
    r = unit(4, gen) * 1e-9
    R = rot.axis_angle_to_matrix(r)
    assert torch.allclose(R, torch.eye(3, dtype=D) + rot.skew(r), atol=1e-17)


def test_exp_and_log_gradients_at_zero_angle():
    """At the identity the Taylor branches carry the exact first-order derivatives.

    ``Exp(r) = I + [r]x + O(|r|^2)``, so ``dExp/dr_i = [e_i]x`` at ``r = 0``. For a
    quaternion ``(w, v)`` near ``s (1, 0, 0, 0)``, ``log(R(q)) = 2 atan2(|v|, w) v / |v|
    = (2 / s) v + O(|v|^2)``, so its Jacobian is ``(2 / s) [0 | I]`` (no ``w`` part).
    """
    J = torch.autograd.functional.jacobian(rot.axis_angle_to_matrix, torch.zeros(3, dtype=D))
    eye = torch.eye(3, dtype=D)
    for i in range(3):
        assert torch.equal(J[..., i], rot.skew(eye[i])), i
    # A weighted sum: d<W, Exp(r)>/dr at 0 is vee(W - W^T).
    W = torch.tensor([[0.3, -1.2, 0.7], [2.0, 0.1, -0.4], [0.5, 1.1, -0.9]], dtype=D)
    r = torch.zeros(3, dtype=D, requires_grad=True)
    (rot.axis_angle_to_matrix(r) * W).sum().backward()
    torch.testing.assert_close(r.grad, vee(W - W.T), rtol=0, atol=1e-15)
    for s in (1.0, 2.5):
        q = torch.tensor([s, 0.0, 0.0, 0.0], dtype=D)
        Jq = torch.autograd.functional.jacobian(lambda x: rot.matrix_to_axis_angle(rot.quaternion_to_matrix(x)), q)
        expect = torch.cat([torch.zeros(3, 1, dtype=D), (2.0 / s) * eye], dim=1)
        torch.testing.assert_close(Jq, expect, rtol=0, atol=1e-12)


# ------------------------------------------------------------------- quaternions
@pytest.mark.parametrize("angle", ANGLES)
def test_quaternion_round_trip(angle, gen):
    axis = unit(16, gen)
    q = torch.cat([torch.full((16, 1), math.cos(angle / 2), dtype=D), math.sin(angle / 2) * axis], dim=-1)
    R = rot.quaternion_to_matrix(q)
    assert torch.allclose(R, rot.axis_angle_to_matrix(axis * angle), atol=1e-13)
    q2 = rot.matrix_to_quaternion(R)
    assert torch.allclose(q2.norm(dim=-1), torch.ones(16, dtype=D), atol=1e-14)
    assert torch.allclose(rot.quaternion_to_matrix(q2), R, atol=1e-13)
    if angle < math.pi - 1e-4:
        assert torch.allclose(q2, q, atol=1e-12)


def test_quaternion_sign_convention(gen):
    R = random_R(256, gen)
    q = rot.matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()
    assert torch.allclose(rot.quaternion_to_matrix(q), rot.quaternion_to_matrix(-q), atol=1e-15)
    # wxyz: a rotation of theta about z is (cos theta/2, 0, 0, sin theta/2).
    t = 0.7
    Rz = torch.tensor([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]], dtype=D)
    expect = torch.tensor([math.cos(t / 2), 0, 0, math.sin(t / 2)], dtype=D)
    assert torch.allclose(rot.matrix_to_quaternion(Rz), expect, atol=1e-15)
    assert torch.allclose(rot.matrix_to_quaternion(torch.eye(3, dtype=D)), torch.tensor([1.0, 0, 0, 0], dtype=D))


def test_quaternion_normalises_input(gen):
    q = torch.randn(8, 4, generator=gen, dtype=D)
    assert torch.allclose(rot.quaternion_to_matrix(3.7 * q), rot.quaternion_to_matrix(q), atol=1e-14)


# ------------------------------------------------------------------- 6D
def test_rot6d_round_trip(gen):
    R = random_R(64, gen)
    x = rot.matrix_to_rot6d(R)
    assert torch.equal(x[:, :3], R[:, :, 0]) and torch.equal(x[:, 3:], R[:, :, 1])  # columns
    assert torch.allclose(rot.rot6d_to_matrix(x), R, atol=1e-14)


def test_rot6d_of_non_orthonormal_input(gen):
    x = torch.randn(64, 6, generator=gen, dtype=D) * 2.0
    R = rot.rot6d_to_matrix(x)
    eye = torch.eye(3, dtype=D).expand_as(R)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=1e-13)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64, dtype=D), atol=1e-13)
    a1, a2 = x[:, :3], x[:, 3:]
    assert torch.allclose(R[:, :, 0], a1 / a1.norm(dim=-1, keepdim=True), atol=1e-14)
    # b2 lies in span(a1, a2), on a2's side; Gram-Schmidt ignores scale and the a1 part of a2.
    assert ((R[:, :, 1] * a2).sum(-1) > 0).all()
    assert (R[:, :, 2] * a2).sum(-1).abs().max() < 1e-12
    x2 = torch.cat([0.3 * a1, 5.0 * a2 - 2.0 * a1], dim=-1)
    assert torch.allclose(rot.rot6d_to_matrix(x2), R, atol=1e-12)


# ------------------------------------------------------------------- Jacobians
def _params(rep: str, gen: torch.Generator) -> list[torch.Tensor]:
    if rep == "axis_angle":
        return [unit(6, gen) * t for t in (1e-7, 1e-3, 0.3, 0.49, 0.51, 1.5, 3.0)]
    if rep == "quaternion":  # non-unit on purpose
        return [torch.randn(32, 4, generator=gen, dtype=D) * 1.7,
                torch.tensor([[1.0, 1e-6, -2e-6, 3e-6]], dtype=D)]
    return [torch.randn(32, 6, generator=gen, dtype=D) * 1.3]


@pytest.mark.parametrize("frame", ["space", "body"])
@pytest.mark.parametrize("rep", list(rot.REPS))
def test_omega_jacobian_matches_finite_differences(rep, frame, gen):
    for a in _params(rep, gen):
        J = rot.omega_jacobian(rep, a, frame)
        assert J.shape == (*a.shape[:-1], 3, rot.REPS[rep])
        assert rel_err(J, fd_omega(rep, a, frame)) < 1e-6


def test_omega_jacobian_frames_related_by_R(gen):
    for rep in rot.REPS:
        a = _params(rep, gen)[0]
        R = rot.to_matrix(rep, a)
        assert torch.allclose(rot.omega_jacobian(rep, a, "space"), R @ rot.omega_jacobian(rep, a, "body"), atol=1e-12)


def test_quaternion_jacobian_ignores_the_radial_direction(gen):
    q = torch.randn(16, 4, generator=gen, dtype=D) * 2.5
    for frame in ("space", "body"):
        J = rot.omega_jacobian("quaternion", q, frame)
        assert (J @ q[..., None]).abs().max() < 1e-14


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.2, 0.4999, 0.5001, 1.2, 3.0])
def test_left_right_jacobians_vs_finite_differences_of_exp(angle, gen):
    r = unit(8, gen) * angle
    h = 1e-6
    R = rot.axis_angle_to_matrix(r)
    Jl, Jr = rot.so3_left_jacobian(r), rot.so3_right_jacobian(r)
    dR = central_fd(rot.axis_angle_to_matrix, r, eps=h, batch_dims=1).movedim(-1, 1)  # [8, 3 (i), 3, 3]
    R = R[:, None]
    fl = vee(dR @ R.transpose(-1, -2)).transpose(-1, -2)  # Exp(r + d) = Exp(J_l d) Exp(r)
    fr = vee(R.transpose(-1, -2) @ dR).transpose(-1, -2)  # Exp(r + d) = Exp(r) Exp(J_r d)
    assert rel_err(Jl, fl) < 1e-6
    assert rel_err(Jr, fr) < 1e-6
    assert torch.allclose(Jr, Jl.transpose(-1, -2), atol=1e-15)
    assert torch.allclose((Jl @ r[..., None])[..., 0], r, atol=1e-14)  # J_l(r) r = r


# ------------------------------------------------------------------- rotation error
def test_rotation_error(gen):
    R, Rt = random_R(64, gen), random_R(64, gen)
    e = rot.rotation_error(Rt, R)
    assert torch.allclose(rot.axis_angle_to_matrix(e) @ R, Rt, atol=1e-12)  # space frame
    cos = ((Rt.transpose(-1, -2) @ R).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    assert torch.allclose(e.norm(dim=-1), torch.acos(cos.clamp(-1, 1)), atol=1e-7)
    assert rot.rotation_error(R, R).abs().max() < 1e-14
    flip = rot.axis_angle_to_matrix(unit(4, gen) * math.pi) @ R[:4]  # exactly pi apart
    assert torch.allclose(rot.rotation_error(flip, R[:4]).norm(dim=-1), torch.full((4,), math.pi, dtype=D), atol=1e-7)


# ------------------------------------------------------------------- dispatch, dtypes, errors
def test_dispatch_round_trip_and_unknown_rep(gen):
    R = random_R(8, gen)
    for rep, k in rot.REPS.items():
        a = rot.from_matrix(rep, R)
        assert a.shape == (8, k) and rot.rep_size(rep) == k
        assert torch.allclose(rot.to_matrix(rep, a), R, atol=1e-12)
    for fn in (lambda: rot.to_matrix("euler", R[:, 0]), lambda: rot.from_matrix("euler", R),
               lambda: rot.omega_jacobian("euler", R[:, 0])):
        with pytest.raises(ValueError, match="axis_angle.*quaternion.*rot6d"):
            fn()
    with pytest.raises(ValueError, match="space"):
        rot.omega_jacobian("axis_angle", R[:, 0], frame="world")


def test_bad_input_raises_naming_tensor():
    with pytest.raises(ValueError, match=r"r must have shape \[\.\.\., 3\]"):
        rot.axis_angle_to_matrix(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="R contains 1 NaN"):
        rot.matrix_to_quaternion(torch.tensor([[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]))
    with pytest.raises(ValueError, match=r"a must have shape \[\.\.\., 6\]"):
        rot.omega_jacobian("rot6d", torch.zeros(2, 4))
    with pytest.raises(ValueError, match="floating"):
        rot.quaternion_to_matrix(torch.zeros(4, dtype=torch.int64))


def test_float32_and_inference_mode(gen):
    R = random_R(32, gen).float()
    with torch.inference_mode():
        for rep in rot.REPS:
            a = rot.from_matrix(rep, R)
            assert a.dtype == torch.float32
            assert torch.allclose(rot.to_matrix(rep, a), R, atol=1e-5)
            J32 = rot.omega_jacobian(rep, a)
            assert J32.dtype == torch.float32
            # The float64 Jacobian of the same parameters (itself checked against finite
            # differences above) to float32 accuracy.
            torch.testing.assert_close(J32.double(), rot.omega_jacobian(rep, a.double()), atol=1e-5, rtol=1e-4)
        e = rot.rotation_error(R, R)
        assert e.abs().max() < 1e-3
