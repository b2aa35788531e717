"""Rotation representations, SO(3) exp/log, their Jacobians, and the rotation error.

Conventions (SPEC section 2):

- Rotation matrices are ``R_base_x [..., 3, 3]`` (columns: the x, y, z axes of frame x
  in the base frame).
- Quaternions are ``wxyz`` ``[..., 4]``; :func:`matrix_to_quaternion` returns ``w >= 0``.
- Axis-angle ``r [..., 3]`` is ``theta * axis`` with ``theta = |r|``; ``Exp(r)`` is
  :func:`axis_angle_to_matrix`, ``Log(R)`` is :func:`matrix_to_axis_angle` (``|r| <= pi``).
- 6D (Zhou et al. 2019, "On the continuity of rotation representations") holds the first
  two COLUMNS of ``R``: ``x = [a1, a2]`` with ``a1 = x[..., :3]``, ``a2 = x[..., 3:]``,
  orthonormalised by Gram-Schmidt.
- A perturbation ``dw [..., 3]`` is in the SPACE frame when ``R' = Exp(dw) R``
  (``dw = vee(dR R^T)``) and in the BODY frame when ``R' = R Exp(dw)``
  (``dw = vee(R^T dR)``); ``dw_space = R dw_body``.
- ``[v]x`` is the skew matrix with ``[v]x u = v x u``; ``vee`` is its inverse.

Everything is plain tensor algebra without Python branching on tensor values, so it
runs on CPU and CUDA, in float32 and float64, inside ``torch.inference_mode()`` and
under ``torch.compile``, and it is differentiable with autograd (no NaN gradients at
``r = 0``: norms are taken as ``sqrt(x.x + 1e-30)``).
"""

from __future__ import annotations

import math

import torch

from ._checks import check_tensor

__all__ = [
    "REPS",
    "skew",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "so3_left_jacobian",
    "so3_right_jacobian",
    "omega_jacobian",
    "omega_jacobian_unchecked",
    "rotation_error",
    "to_matrix",
    "to_matrix_unchecked",
    "from_matrix",
    "rep_size",
]

#: Valid representation names and their parameter counts ``k``.
REPS: dict[str, int] = {"axis_angle": 3, "quaternion": 4, "rot6d": 6}
_FRAMES = ("space", "body")
_TINY = 1e-30  # added under square roots so that |0| has a finite (zero) gradient


def _check_rep(rep: str) -> int:
    if rep not in REPS:
        raise ValueError(f"unknown rotation representation {rep!r}; valid: {list(REPS)}")
    return REPS[rep]


def rep_size(rep: str) -> int:
    """Number of parameters ``k`` of representation ``rep`` (3, 4 or 6)."""
    return _check_rep(rep)


def _check_frame(frame: str) -> None:
    if frame not in _FRAMES:
        raise ValueError(f"unknown perturbation frame {frame!r}; valid: {list(_FRAMES)}")


def _norm(x: torch.Tensor) -> torch.Tensor:
    """``|x|`` over the last dim, ``[...]``; finite gradient at 0."""
    return ((x * x).sum(-1) + _TINY).sqrt()


def _check_R(R: object, name: str) -> torch.Tensor:
    return check_tensor(R, name, last_dims=(3, 3), expected="[..., 3, 3]")


# --------------------------------------------------------------------------- skew
def skew(v: torch.Tensor) -> torch.Tensor:
    """``v [..., 3]`` -> ``[v]x [..., 3, 3]`` with ``[v]x u = v x u``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


# --------------------------------------------------------------------------- axis-angle
def _exp(r: torch.Tensor) -> torch.Tensor:
    """Unchecked :func:`axis_angle_to_matrix`."""
    theta = _norm(r)[..., None, None]
    a = torch.sinc(theta / math.pi)  # sin(t)/t, exact at 0
    b = 0.5 * torch.sinc(theta / (2 * math.pi)) ** 2  # (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    rrT = r[..., :, None] * r[..., None, :]
    return torch.cos(theta) * eye + a * skew(r) + b * rrT


def axis_angle_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """Rodrigues: ``r [..., 3]`` -> ``R = Exp(r) [..., 3, 3]``.

    ``R = cos(t) I + (sin t / t) [r]x + ((1 - cos t) / t^2) r r^T`` with ``t = |r|``.
    Both coefficients are evaluated without cancellation (``sin t / t`` as ``sinc``,
    ``(1 - cos t)/t^2 = sinc(t/2)^2 / 2``), so the map is accurate to rounding for every
    ``t`` including ``t -> 0`` (where it tends to ``I + [r]x``).
    """
    r = check_tensor(r, "r", last_dims=(3,), expected="[..., 3] (axis * angle)")
    return _exp(r)


def _quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Unit ``q [..., 4]`` with ``w >= 0`` -> ``r [..., 3]``, ``|r| <= pi``.

    ``r = 2 atan2(|v|, w) v / |v|``; ``atan2(s, w) / s`` has no cancellation for any
    ``s > 0`` and tends to ``1 / w`` at 0 (``s`` carries the ``1e-30`` floor).
    """
    w, v = q[..., :1], q[..., 1:]
    s = _norm(v)[..., None]
    return (2.0 * torch.atan2(s, w) / s) * v


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``Log``: ``R [..., 3, 3]`` -> ``r [..., 3]`` with ``|r| in [0, pi]``.

    Goes through :func:`matrix_to_quaternion` (largest-pivot branch, so it is accurate
    near ``0`` and near ``pi``) and ``r = 2 atan2(|v|, w) v / |v|``. At exactly
    ``theta = pi`` both ``r`` and ``-r`` are valid; one of them is returned.
    """
    R = _check_R(R, "R")
    return _quat_to_axis_angle(_matrix_to_quat(R))


# --------------------------------------------------------------------------- quaternion
def _quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    q = q / _norm(q)[..., None]
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = torch.stack([
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ], dim=-1)
    return m.reshape(*q.shape[:-1], 3, 3)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``q [..., 4]`` (wxyz, any non-zero norm; normalised here) -> ``R [..., 3, 3]``.

    ``q`` and ``-q`` give the same ``R``.
    """
    q = check_tensor(q, "q", last_dims=(4,), expected="[..., 4] (wxyz)")
    return _quat_to_matrix(q)


def _matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Largest-pivot (Shepperd) conversion; unit output with ``w >= 0``."""
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2
    d = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)
    # Row k is 4 q_k * q, e.g. row 0 = 4 w (w, x, y, z).
    rows = torch.stack([
        d[..., 0], m21 - m12, m02 - m20, m10 - m01,
        m21 - m12, d[..., 1], m10 + m01, m02 + m20,
        m02 - m20, m10 + m01, d[..., 2], m12 + m21,
        m10 - m01, m20 + m02, m21 + m12, d[..., 3],
    ], dim=-1).reshape(*R.shape[:-2], 4, 4)
    k = d.argmax(-1, keepdim=True)  # the best-conditioned row: |q_k| >= 1/2
    row = torch.gather(rows, -2, k[..., None].expand(*k.shape, 4)).squeeze(-2)
    q = row / _norm(row)[..., None]  # also absorbs a slightly non-orthonormal R
    sign = torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """``R [..., 3, 3]`` -> unit ``q [..., 4]`` (wxyz) with ``w >= 0``.

    Uses the row of the 4x4 outer-product table with the largest diagonal (Shepperd's
    method), accurate for every rotation angle. At ``w = 0`` (angle pi) the sign is
    whatever that row gives.
    """
    return _matrix_to_quat(_check_R(R, "R"))


# --------------------------------------------------------------------------- 6D
def _rot6d_frame(x: torch.Tensor):
    a1, a2 = x[..., :3], x[..., 3:]
    n1 = _norm(a1)[..., None]
    b1 = a1 / n1
    c = (b1 * a2).sum(-1, keepdim=True)
    u = a2 - c * b1
    n2 = _norm(u)[..., None]
    b2 = u / n2
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return b1, b2, b3, n1, n2, c


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """6D ``x [..., 6]`` -> ``R [..., 3, 3]`` by Gram-Schmidt on its two columns.

    ``b1 = a1/|a1|``, ``b2 = normalise(a2 - (b1.a2) b1)``, ``b3 = b1 x b2``,
    ``R = [b1 b2 b3]`` (columns). Any ``x`` with non-parallel, non-zero halves is
    valid; it need not be orthonormal.
    """
    x = check_tensor(x, "x", last_dims=(6,), expected="[..., 6] (first two columns of R)")
    b1, b2, b3, *_ = _rot6d_frame(x)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """``R [..., 3, 3]`` -> ``[R[:, 0], R[:, 1]] [..., 6]`` (the first two columns)."""
    R = _check_R(R, "R")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


# --------------------------------------------------------------------------- Jacobians
def _c_coeff(theta: torch.Tensor) -> torch.Tensor:
    """``(t - sin t) / t^3``: series below 0.5 (error < 1e-12), closed form above."""
    t2 = theta * theta
    series = 1 / 6 - t2 / 120 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110)))
    safe = torch.where(theta < 0.5, torch.ones_like(theta), theta)
    closed = (safe - torch.sin(safe)) / (safe * safe * safe)
    return torch.where(theta < 0.5, series, closed)


def _left_jacobian(r: torch.Tensor, sign: float) -> torch.Tensor:
    theta = _norm(r)[..., None, None]
    a = torch.sinc(theta / math.pi)
    b = 0.5 * torch.sinc(theta / (2 * math.pi)) ** 2
    c = _c_coeff(theta)
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return a * eye + (sign * b) * skew(r) + c * (r[..., :, None] * r[..., None, :])


def so3_left_jacobian(r: torch.Tensor) -> torch.Tensor:
    """Left Jacobian ``J_l(r) [..., 3, 3]``: ``Exp(r + d) = Exp(J_l(r) d) Exp(r) + O(d^2)``.

    ``J_l = I + ((1 - cos t)/t^2) [r]x + ((t - sin t)/t^3) [r]x^2``
    ``    = (sin t / t) I + ((1 - cos t)/t^2) [r]x + ((t - sin t)/t^3) r r^T``
    (using ``[r]x^2 = r r^T - t^2 I``). The last coefficient uses its Taylor series for
    ``t < 0.5``. ``J_l(r)`` maps a change of the axis-angle vector to the SPACE-frame
    angular perturbation.
    """
    r = check_tensor(r, "r", last_dims=(3,), expected="[..., 3] (axis * angle)")
    return _left_jacobian(r, 1.0)


def so3_right_jacobian(r: torch.Tensor) -> torch.Tensor:
    """Right Jacobian ``J_r(r) = J_l(-r) = J_l(r)^T [..., 3, 3]``:
    ``Exp(r + d) = Exp(r) Exp(J_r(r) d) + O(d^2)`` (the BODY-frame perturbation)."""
    r = check_tensor(r, "r", last_dims=(3,), expected="[..., 3] (axis * angle)")
    return _left_jacobian(r, -1.0)


def omega_jacobian(rep: str, a: torch.Tensor, frame: str = "space") -> torch.Tensor:
    """``d(omega)/d(a) [..., 3, k]``: parameter change ``da`` -> angular perturbation.

    ``omega = vee(dR R^T)`` for ``frame="space"`` (``R' = Exp(omega) R``) and
    ``omega = vee(R^T dR)`` for ``frame="body"`` (``R' = R Exp(omega)``), with
    ``R = to_matrix(rep, a)``. Use it to chain a gradient with respect to a SPACE-frame
    rotation perturbation (e.g. :func:`nudge.ik.ik_pullback`) back to the parameters:
    ``dC/da = omega_jacobian(rep, a)^T dC/domega``.

    Derivations (``omega_s = R omega_b`` throughout):

    * ``"axis_angle"`` (``k = 3``): by definition of the SO(3) Jacobians,
      ``Exp(r + dr) = Exp(J_l(r) dr) Exp(r) = Exp(r) Exp(J_r(r) dr)``, so the space map is
      :func:`so3_left_jacobian` and the body map :func:`so3_right_jacobian`.
    * ``"quaternion"`` (``k = 4``, ``q`` of any norm, ``u = q/|q| = (w, v)``): the rotation
      of ``u`` evolves as ``du = 1/2 (omega_s, 0) * u`` (quaternion product), so
      ``(0, omega_s) = 2 du * conj(u)``; expanding the product,
      ``omega_s = 2 [-v | w I + [v]x] du`` and likewise
      ``omega_b = vec(2 conj(u) * du) = 2 [-v | w I - [v]x] du``. Call that ``3 x 4``
      matrix ``G(u)``; ``G(u) u = 0``. Normalisation gives
      ``du = (I - u u^T) dq / |q|``, and since ``G u = 0`` the map is ``G(u) / |q|``:
      the radial direction ``dq ~ q`` maps to 0.
    * ``"rot6d"`` (``k = 6``, ``x = [a1, a2]``, see :func:`rot6d_to_matrix`, with
      ``n1 = |a1|``, ``c = b1.a2``, ``u = a2 - c b1``, ``n2 = |u|``): the body rates are
      ``omega_b = (b3.db2, b1.db3, b2.db1)`` (the entries of ``R^T dR``). With
      ``db1 = (I - b1 b1^T) da1 / n1``, ``db2 = (I - b2 b2^T) du / n2``,
      ``du = da2 - (db1.a2) b1 - (b1.da2) b1 - c db1`` and ``b1.db3 = -b3.db1``
      (from ``b1.b3 = 0``), and using ``b1, b2, b3`` orthonormal::

          b2.db1 =  b2.da1 / n1
          b1.db3 = -b3.da1 / n1
          b3.db2 = (b3.da2 - (c / n1) b3.da1) / n2

      so ``omega_b = [[-(c/(n1 n2)) b3^T, b3^T/n2], [-b3^T/n1, 0], [b2^T/n1, 0]] dx`` and
      ``omega_s = R omega_b``. Only the component of ``da1`` orthogonal to ``b1`` and of
      ``da2`` along ``b3`` rotate the frame, as Gram-Schmidt implies.

    Args:
        rep: ``"axis_angle"``, ``"quaternion"`` (wxyz) or ``"rot6d"``.
        a: parameters ``[..., k]``.
        frame: ``"space"`` or ``"body"``.

    Returns:
        ``[..., 3, k]``.
    """
    k = _check_rep(rep)
    _check_frame(frame)
    a = check_tensor(a, "a", last_dims=(k,), expected=f"[..., {k}] ({rep})")
    return omega_jacobian_unchecked(rep, a, frame)


def omega_jacobian_unchecked(rep: str, a: torch.Tensor, frame: str = "space") -> torch.Tensor:
    """The kernel of :func:`omega_jacobian` (``rep``, ``frame`` valid, ``a [..., k]`` finite;
    nothing checked, no host synchronisation)."""
    if rep == "axis_angle":
        return _left_jacobian(a, 1.0 if frame == "space" else -1.0)
    if rep == "quaternion":
        n = _norm(a)[..., None]
        u = a / n
        w, v = u[..., :1, None], u[..., 1:]
        eye = torch.eye(3, dtype=a.dtype, device=a.device)
        sv = skew(v) if frame == "space" else -skew(v)
        G = torch.cat([-v[..., :, None], w * eye + sv], dim=-1)  # [..., 3, 4]
        return (2.0 / n[..., None]) * G
    b1, b2, b3, n1, n2, c = _rot6d_frame(a)
    z = torch.zeros_like(b3)
    row0 = torch.cat([-(c / (n1 * n2)) * b3, b3 / n2], dim=-1)
    row1 = torch.cat([-b3 / n1, z], dim=-1)
    row2 = torch.cat([b2 / n1, z], dim=-1)
    J_body = torch.stack([row0, row1, row2], dim=-2)  # [..., 3, 6]
    if frame == "body":
        return J_body
    R = torch.stack([b1, b2, b3], dim=-1)
    return R @ J_body


# --------------------------------------------------------------------------- errors
def rotation_error(R_target: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """``Log(R_target R^T) [..., 3]``: the SPACE-frame rotation taking ``R`` to ``R_target``.

    ``Exp(rotation_error(R_target, R)) @ R == R_target``; its norm is the geodesic angle
    in ``[0, pi]``. Shapes broadcast.
    """
    R_target = _check_R(R_target, "R_target")
    R = _check_R(R, "R")
    return _quat_to_axis_angle(_matrix_to_quat(R_target @ R.transpose(-1, -2)))


# --------------------------------------------------------------------------- dispatch
def to_matrix(rep: str, a: torch.Tensor) -> torch.Tensor:
    """Parameters ``a [..., k]`` of representation ``rep`` -> ``R [..., 3, 3]``."""
    k = _check_rep(rep)
    a = check_tensor(a, "a", last_dims=(k,), expected=f"[..., {k}] ({rep})")
    return to_matrix_unchecked(rep, a)


def to_matrix_unchecked(rep: str, a: torch.Tensor) -> torch.Tensor:
    """The kernel of :func:`to_matrix` (``rep`` valid, ``a [..., k]`` finite; nothing
    checked, no host synchronisation)."""
    if rep == "axis_angle":
        return _exp(a)
    if rep == "quaternion":
        return _quat_to_matrix(a)
    b1, b2, b3, *_ = _rot6d_frame(a)
    return torch.stack([b1, b2, b3], dim=-1)


def from_matrix(rep: str, R: torch.Tensor) -> torch.Tensor:
    """``R [..., 3, 3]`` -> parameters ``[..., k]`` of representation ``rep``."""
    _check_rep(rep)
    R = _check_R(R, "R")
    if rep == "axis_angle":
        return _quat_to_axis_angle(_matrix_to_quat(R))
    if rep == "quaternion":
        return _matrix_to_quat(R)
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)
