"""Exact analytic signed distance fields: sphere, oriented box, capsule, cylinder, half-space.

Conventions (SPEC section 2): points are ``[..., 3]`` (float32 or float64) in metres in
the world frame; ``distance(points)`` returns ``(dist [...], grad [..., 3])`` in the dtype
and on the device of ``points``. ``dist > 0`` in free space, ``< 0`` inside the (solid)
shape, ``|dist|`` is the Euclidean distance to the surface; ``grad`` is the analytic
gradient of ``dist`` (no autograd), unit length, pointing away from the obstacle. Where
``dist`` is not differentiable (centres, axes, medial planes) each class documents the
deterministic unit vector it returns.

Far points: a float32 square overflows beyond about 1.8e19, so the vectors whose length
is taken are clamped per coordinate to ``+-1e18`` (``+-1e150`` in float64) first: the
identity for any point within ``1e18`` m of a shape (bit for bit), and for farther points
a large finite distance (at least ``1e18`` m minus the shape's size) with a finite unit
gradient along the clamped offset (the exact direction when the offset lies along an
axis). Parameters (positions, sizes, offsets) must be finite with magnitude at most
``1e15`` m and query points at most ``1e30`` m per coordinate, so nothing in between
overflows; both raise ``ValueError`` otherwise.

Round shapes normalise ``v + eps * e`` instead of ``v`` (``eps`` = 1e-18 in float32,
1e-150 in float64, ``e`` the documented fallback direction): exactly ``e`` where
``v = 0``, and equal to ``v / |v|`` to rounding wherever ``|v| > eps / machine-eps``
(1e-11 m in float32). It saves a compare and a ``where`` (bool ops are slow on CPU).
The one point where ``v = -eps * e`` exactly gets a zero gradient (never NaN).

Parameters are stored as float64 tensors and cast once per ``(dtype, device)`` (a tiny
cache), so the hot path does no conversions; no Python branching on tensor values, so
it runs under ``torch.inference_mode()`` and ``torch.compile``. Rotations are
``R_world_local`` (3x3) or a ``wxyz`` quaternion.

Each class's math is its ``evaluate`` staticmethod, written for one shape or K stacked
shapes of the class (:mod:`nudge.world.batched`): ``Union`` evaluates all its boxes
(spheres, ...) with the very same code in one pass, for every class that says so with
``batchable = True`` (see :class:`Primitive`, the base to subclass for a new
primitive). Each class also describes its surface for figures (``patches()``, see
:mod:`nudge.world.surface`).
"""

from __future__ import annotations

from typing import ClassVar, Sequence

import torch

from nudge._checks import FLOAT_DTYPES, MAX_LENGTH, check_finite, check_tensor, is_compiling
from nudge.rotations import quaternion_to_matrix
from nudge.world.base import distance_kernel
from nudge.world.batched import (
    _BIG,
    _EPS,
    IDENTITY,
    ParamCache,
    RigidPose,
    affine,
    box_core,
    length,
)
from nudge.world.surface import Patch, box_faces, segment_spheres, sphere_grid

__all__ = ["Primitive", "Sphere", "Box", "Capsule", "Cylinder", "HalfSpace"]

_F64 = torch.float64
_CPU = torch.device("cpu")


#: Largest |coordinate| of a query point, metres (module doc).
MAX_POINT = 1e30


def param_f64(value: object, name: str, shape: tuple[int, ...], bound: float = MAX_LENGTH) -> torch.Tensor:
    """Constructor parameter -> finite float64 CPU tensor of ``shape`` with every
    ``|entry| <= bound`` (default 1e15 m: beyond it float32 arithmetic on the shape
    overflows, see the module doc), else ValueError naming ``name``."""
    try:
        t = torch.as_tensor(value, dtype=_F64).detach().to(_CPU).clone()
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{name} must be numeric with shape {list(shape)}, got {value!r}") from exc
    if tuple(t.shape) != shape:
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    if t.numel() and float(t.abs().max()) > bound:
        raise ValueError(f"{name} must have |entries| <= {bound:g} (metres; larger ones overflow float32 "
                         f"arithmetic), got {t.tolist()}")
    return t


def _positive(value: object, name: str, shape: tuple[int, ...] = ()) -> torch.Tensor:
    t = param_f64(value, name, shape)
    if not bool((t > 0).all()):
        raise ValueError(f"{name} must be > 0, got {t.tolist()}")
    return t


def _unit(value: object, name: str) -> torch.Tensor:
    v = param_f64(value, name, (3,))
    n = float(torch.linalg.vector_norm(v))
    if n < 1e-12:
        raise ValueError(f"{name} must be a non-zero 3-vector, got {v.tolist()}")
    return v / n


def _perpendicular(u: torch.Tensor) -> torch.Tensor:
    """Deterministic unit vector orthogonal to unit ``u``: Gram-Schmidt of the world axis
    with the smallest ``|u_i|`` (first on ties). For ``u = +z`` this is ``+x``."""
    w = torch.zeros(3, dtype=_F64)
    w[int(torch.argmin(u.abs()))] = 1.0
    e = w - (w @ u) * u
    return e / torch.linalg.vector_norm(e)


def check_rotation(R: torch.Tensor, name: str, tol: float = 1e-6) -> None:
    """Raise ValueError unless float64 ``R [3, 3]`` is orthonormal with det +1."""
    err = float((R.T @ R - torch.eye(3, dtype=_F64)).abs().max())
    det = float(torch.linalg.det(R))
    if err > tol or det <= 0:
        raise ValueError(
            f"{name} must be a rotation (orthonormal, det +1); got |R^T R - I|max = "
            f"{err:.2e}, det = {det:.6f}"
        )


def rotation_from(rotation: object, name: str = "rotation") -> torch.Tensor:
    """``None`` | 3x3 matrix ``R_world_local`` | ``wxyz`` quaternion -> float64 ``[3, 3]``.

    Quaternions are normalised (a zero quaternion raises); matrices must be rotations.
    """
    if rotation is None:
        return torch.eye(3, dtype=_F64)
    if torch.as_tensor(rotation).numel() == 4:
        q = param_f64(rotation, name, (4,))
        if float(torch.linalg.vector_norm(q)) < 1e-12:
            raise ValueError(f"{name} quaternion (wxyz) must be non-zero, got {q.tolist()}")
        return quaternion_to_matrix(q)
    R = param_f64(rotation, name, (3, 3))
    check_rotation(R, name)
    return R


def check_points(points: object) -> torch.Tensor:
    """Validate ``points [..., 3]``: float32/float64, finite, ``|coordinates| <= 1e30`` m
    (ValueError naming "points"; larger ones overflow the fields' float32 arithmetic).

    One reduction, ``max |x|`` (NaN propagates through it), and one host sync; only an
    out-of-range maximum runs the element-wise check, which raises with the count.
    """
    x = check_tensor(points, "points", last_dims=(3,), finite=False, dtypes=FLOAT_DTYPES)
    if not is_compiling() and x.numel():
        m = x.abs().amax().item()
        if not m <= MAX_POINT:
            check_finite(x, "points")
            raise ValueError(f"points hold a coordinate of magnitude {m:.3e}: distance fields take "
                             f"|coordinates| <= {MAX_POINT:g} m (larger ones overflow float32 arithmetic)")
    return x


class AnalyticSDF:
    """Base of the analytic fields (SDF protocol): validate, go to columns, query.

    Subclasses implement ``_query(P [3, N], rows) -> (dist, G)``: ``P`` may be a
    transposed ``[N, 3]`` view; ``dist`` has ``N`` elements (``[N]`` or ``[1, N]``);
    ``G`` is the world gradient, ``[N, 3]`` if ``rows`` else ``[3, N]``. Composites use
    ``query_columns`` so points are validated once.
    """

    @property
    def is_empty(self) -> bool:
        return False

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``points [..., 3]`` (world) -> ``(dist [...], grad [..., 3])``, same dtype/device."""
        return self.distance_unchecked(check_points(points))

    def distance_unchecked(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The kernel of :meth:`distance` (``points [..., 3]`` trusted: finite, floating;
        nothing checked, no host synchronisation)."""
        shape = points.shape
        dist, grad = self._query(points.reshape(-1, 3).T, True)
        return dist.reshape(shape[:-1]), grad.reshape(shape)

    def _query(self, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


def query_columns(sdf: object, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Query a composite's child with columns ``P [3, N]``: analytic fields skip the
    re-validation, any other SDF gets ``P.T`` through its kernel (``distance_unchecked``,
    else its public ``distance``)."""
    if isinstance(sdf, AnalyticSDF):
        return sdf._query(P, rows)
    dist, grad = distance_kernel(sdf)(P.T)  # type: ignore[arg-type]
    return dist, grad if rows else grad.T


class Primitive(AnalyticSDF):
    """Base of the analytic primitives, and the one to subclass for a new one
    (``examples/custom_primitive.py`` is a worked torus).

    The contract. A subclass implements one staticmethod and sets two attributes:

    - ``evaluate(P, pose, params) -> (dist, G)``, the shape's math. ``P [3, N]`` are
      the query points as *columns* (world frame, float32 or float64, already
      validated: finite, ``|x| <= 1e30``; possibly a transposed view); ``pose`` is the
      instance's :attr:`pose`, ``params`` its :attr:`params`. ``pose.to_local(P)`` gives
      the points in the shape's frame, ``params.get(P.dtype, P.device)`` the parameter
      tensors already cast to ``P``'s dtype and device (never cast on the hot path).
      Returns ``dist [1, N]`` (signed distance: ``> 0`` outside, ``< 0`` inside,
      ``|dist|`` the Euclidean distance to the surface, or a lower bound of it) and
      ``G [3, N]``, the analytic gradient of ``dist`` w.r.t. the *local* point (the base
      rotates it to the world with ``pose``), unit length and pointing away from the
      obstacle; where ``dist`` is not differentiable return a fixed unit vector (never
      NaN). Both in ``P``'s dtype and on its device, no Python branching on tensor
      values, no autograd needed (it runs under ``torch.inference_mode()``).
    - ``pose``: a :class:`~nudge.world.RigidPose` ``(R_world_local, t)`` mapping world
      points into the shape's frame (default the identity, for shapes that do their own
      affine map).
    - ``params``: a :class:`~nudge.world.ParamCache` of the shape's float64 parameter
      tensors (``eps_scaled`` ones are multiplied by a tiny per-dtype ``eps``: add such
      a vector before normalising to get a fixed direction where the vector is zero).

    Batching in a :class:`~nudge.world.Union` (optional). A class whose own body says
    ``batchable = True`` has all its children of a Union evaluated in one K-stacked
    call of ``evaluate``: ``pose`` and ``params`` are then K stacked ones
    (``params.k == K``) and results must be ``dist [K, 1, N]``, ``G [K, 3, N]``. Write
    ``evaluate`` for both at once: per-point vectors along dim ``-2``, reductions over
    ``-2`` with ``keepdim``, parameters shaped ``[m, 1]`` (broadcast over ``N``). The
    class then sets ``stack_rows``, one flag per ``params`` tensor: True for ``addmm``
    operands (concatenated when stacked: ``[m, 3] -> [K m, 3]``), False for the rest
    (stacked on a new leading dim: ``[3, 1] -> [K, 3, 1]``). A batchable class also
    promises finite gradients and ``is_empty`` False. ``batchable`` is never inherited:
    a subclass of ``Box`` that changes the math is queried on its own until its body
    declares otherwise.

    ``patches() -> list[Patch]`` describes the surface for figures
    (:mod:`nudge.world.surface`); a primitive without it can still be queried, only
    :func:`nudge.viz.draw_world` cannot draw it. Adding a primitive needs nothing
    else: no registry in ``Union`` and none in the drawing code. The base supplies
    ``distance(points [..., 3]) -> (dist [...], grad [..., 3])`` (validated, the SDF
    protocol) and ``is_empty`` (False).
    """

    batchable: ClassVar[bool] = False
    pose: RigidPose = IDENTITY
    params: ParamCache
    stack_rows: ClassVar[tuple[bool, ...]] = ()

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "batchable" not in cls.__dict__:
            cls.batchable = False  # never inherited (class doc)

    def _query(self, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
        dist, G = self.evaluate(P, self.pose, self.params)
        return dist, self.pose.to_world(G, rows)

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class Sphere(Primitive):
    """Solid ball: ``phi(p) = |p - c| - r``, ``grad = (p - c) / |p - c|``.

    Undefined gradient: at the exact centre ``grad = +z`` (``p - c + eps e_z`` is
    normalised, see the module notes).
    """

    batchable = True
    stack_rows = (False, False)

    def __init__(self, center: Sequence[float] | torch.Tensor, radius: float) -> None:
        self.center = param_f64(center, "center", (3,))
        self.radius = float(_positive(radius, "radius"))
        self.pose = RigidPose(torch.eye(3, dtype=_F64), self.center)
        e_z = torch.tensor([[0.0], [0.0], [1.0]], dtype=_F64)
        self.params = ParamCache(e_z, torch.tensor([[self.radius]], dtype=_F64), eps_scaled=(0,))

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        eps_z, r = params.get(P.dtype, P.device)
        big = _BIG[P.dtype]
        D = pose.to_local(P).clamp(-big, big) + eps_z  # clamp: far points (module doc)
        n = length(D)
        return n - r, D / n.clamp_min(_EPS[P.dtype])

    def patches(self) -> list[Patch]:
        return [Patch("grid", sphere_grid(self.center, self.radius, 16))]

    def __repr__(self) -> str:
        return f"Sphere(center={self.center.tolist()}, radius={self.radius})"


class Box(Primitive):
    """Solid oriented box: centre ``t``, ``half_extents h``, ``rotation = R_world_box``.

    In the box frame ``q = |p| - h``. Outside: ``phi = |max(q, 0)|``, gradient
    ``sign(p) * max(q, 0) / |max(q, 0)|`` (the unit vector from the nearest surface point;
    ``d|p_i|/dp_i = sign(p_i)``). Inside / on the surface: ``phi = max_i q_i`` (minus the
    smallest slack), gradient ``sign(p_k) e_k`` with ``k = argmax_i q_i``. World gradient
    ``R grad_local``. Undefined gradient (medial planes inside incl. the centre; edges
    and corners on the surface): the normalised sum of the tied faces' outward normals
    ``sum_k sign(p_k) e_k / sqrt(#ties)`` with ``sign(0) = +``; e.g. the exact centre of
    a cube gets ``R (1, 1, 1) / sqrt(3)``, of a box with one shortest side ``R e_k``.
    """

    batchable = True
    stack_rows = (False,)

    def __init__(
        self,
        center: Sequence[float] | torch.Tensor,
        half_extents: Sequence[float] | torch.Tensor,
        rotation: object = None,
    ) -> None:
        self.center = param_f64(center, "center", (3,))
        self.half_extents = _positive(half_extents, "half_extents", (3,))
        self.rotation = rotation_from(rotation)
        self.pose = RigidPose(self.rotation, self.center)
        self.params = ParamCache(self.half_extents.reshape(3, 1))

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        (h,) = params.get(P.dtype, P.device)
        PL = pose.to_local(P)
        dist, G = box_core(PL.abs() - h)
        return dist, torch.copysign(G, PL)

    def patches(self) -> list[Patch]:
        return [Patch("faces", box_faces(self.center, self.half_extents, self.rotation))]

    def __repr__(self) -> str:
        return (
            f"Box(center={self.center.tolist()}, half_extents={self.half_extents.tolist()}, "
            f"rotation={self.rotation.tolist()})"
        )


class Capsule(Primitive):
    """Solid capsule: all points within ``radius`` of the segment ``a -> b``.

    With ``u = b - a``, ``s = clamp((p - a).u / |u|^2, 0, 1)`` and the closest segment
    point ``x = a + s u``: ``phi = |p - x| - r``, ``grad = (p - x) / |p - x|`` (the
    ``ds/dp`` term drops out: ``p - x`` is orthogonal to ``u`` wherever ``s`` is interior,
    and ``s`` is constant where clamped). ``a == b`` (within 1e-12 m) is a sphere.
    Undefined gradient: on the segment ``grad = e_perp``, the fixed unit vector
    orthogonal to ``u`` from the world axis least aligned with ``u`` (``+x`` for a
    z-aligned capsule; ``+z`` if ``a == b``).
    """

    batchable = True
    stack_rows = (True, True, False, False, False)

    def __init__(
        self,
        a: Sequence[float] | torch.Tensor,
        b: Sequence[float] | torch.Tensor,
        radius: float,
    ) -> None:
        self.a = param_f64(a, "a", (3,))
        self.b = param_f64(b, "b", (3,))
        self.radius = float(_positive(radius, "radius"))
        u = self.b - self.a
        L2 = float(u @ u)
        if L2 < 1e-24:  # |b - a| < 1e-12 m: a sphere (1 / L2 would overflow float32)
            L2 = 0.0
        w = u / L2 if L2 > 0 else torch.zeros(3, dtype=_F64)
        e = _perpendicular(u / L2**0.5) if L2 > 0 else torch.tensor([0.0, 0.0, 1.0], dtype=_F64)
        # One addmm gives rows 0-2 = p - a and row 3 = (p - a).w.
        M = torch.cat([torch.eye(3, dtype=_F64), w[None]])
        c = (-(M @ self.a) + 0.0).reshape(4, 1)
        r = torch.tensor([[self.radius]], dtype=_F64)
        self.params = ParamCache(M, c, u.reshape(3, 1), e.reshape(3, 1), r, eps_scaled=(3,))

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        M, c, u, eps_e, r = params.get(P.dtype, P.device)
        X = affine(c, M, P, params.k)
        big = _BIG[P.dtype]
        D = torch.addcmul(X[..., :3, :], u, X[..., 3:, :].clamp(0, 1), value=-1).clamp(-big, big) + eps_e
        n = length(D)
        return n - r, D / n.clamp_min(_EPS[P.dtype])

    def patches(self) -> list[Patch]:
        return segment_spheres(self.a, self.b, self.radius)

    def __repr__(self) -> str:
        return f"Capsule(a={self.a.tolist()}, b={self.b.tolist()}, radius={self.radius})"


class Cylinder(Primitive):
    """Solid finite capped cylinder around ``axis`` through ``center``.

    Local frame: ``z = axis``, ``x = e_perp`` (world axis least aligned with ``axis``,
    Gram-Schmidt; the identity for ``axis = +z``), ``y = z cross x``. With
    ``rho = |p_xy|`` and ``q = (rho - radius, |z| - half_height)`` it is the 2D box SDF
    in ``(rho, |z|)``, exact on the rims too: ``phi = |max(q, 0)| + min(max(q), 0)``;
    gradient ``g_rho * p_xy / rho + g_z * sign(z) e_z`` with ``(g_rho, g_z)`` the 2D box
    gradient (``max(q,0) / |max(q,0)|`` outside, one-hot of ``argmax q`` inside).
    Undefined gradient: where side and cap are equally near inside (or on the rim),
    ``(g_rho, g_z) = (1, 1) / sqrt(2)``; on the axis the radial direction is local ``+x``
    (``p_xy + eps e_x`` is normalised); ``sign(0) = +``.
    """

    batchable = True
    stack_rows = (False, False)

    def __init__(
        self,
        center: Sequence[float] | torch.Tensor,
        radius: float,
        half_height: float,
        axis: Sequence[float] | torch.Tensor = (0.0, 0.0, 1.0),
    ) -> None:
        self.center = param_f64(center, "center", (3,))
        self.radius = float(_positive(radius, "radius"))
        self.half_height = float(_positive(half_height, "half_height"))
        self.axis = _unit(axis, "axis")
        ex = _perpendicular(self.axis)
        R = torch.stack([ex, torch.linalg.cross(self.axis, ex), self.axis], dim=1)
        self.pose = RigidPose(R, self.center)
        rh = torch.tensor([[self.radius], [self.half_height]], dtype=_F64)
        self.params = ParamCache(rh, torch.tensor([[1.0], [0.0]], dtype=_F64), eps_scaled=(1,))

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        rh, eps_x = params.get(P.dtype, P.device)
        PL = pose.to_local(P)
        big = _BIG[P.dtype]
        XY, z = PL[..., :2, :].clamp(-big, big) + eps_x, PL[..., 2:, :]  # clamp: far points
        rho = length(XY)
        dist, G2 = box_core(torch.cat([rho, z.abs()], -2) - rh)
        g_xy = XY * (G2[..., :1, :] / rho.clamp_min(_EPS[P.dtype]))
        return dist, torch.cat([g_xy, torch.copysign(G2[..., 1:, :], z)], -2)

    def patches(self) -> list[Patch]:
        h = self.half_height * self.axis
        return segment_spheres(self.center - h, self.center + h, self.radius)

    def __repr__(self) -> str:
        return (
            f"Cylinder(center={self.center.tolist()}, radius={self.radius}, "
            f"half_height={self.half_height}, axis={self.axis.tolist()})"
        )


class HalfSpace(Primitive):
    """Solid half-space ``{p : n.p < offset}``; free where ``n`` points.

    ``phi = n.p - offset`` with ``n`` normalised first (``offset`` is the plane's signed
    distance from the origin along the unit normal); ``grad = n`` everywhere.
    """

    batchable = True
    stack_rows = (True, True, False)

    def __init__(self, normal: Sequence[float] | torch.Tensor, offset: float) -> None:
        self.normal = _unit(normal, "normal")
        self.offset = float(param_f64(offset, "offset", ()))
        c = torch.tensor([[-self.offset]], dtype=_F64)
        self.params = ParamCache(self.normal[None], c, self.normal.reshape(3, 1))

    @staticmethod
    def evaluate(
        P: torch.Tensor, pose: RigidPose, params: ParamCache
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n, c, n_col = params.get(P.dtype, P.device)
        return affine(c, n, P, params.k), n_col.expand(*n_col.shape[:-1], P.shape[1])

    def _query(self, P: torch.Tensor, rows: bool) -> tuple[torch.Tensor, torch.Tensor]:
        dist, G = self.evaluate(P, self.pose, self.params)
        if rows:  # a contiguous copy of the normal beats an mm
            G = self.params.get(P.dtype, P.device)[0].expand(P.shape[1], 3).contiguous()
        return dist, G

    def patches(self) -> list[Patch]:
        return []  # unbounded: a figure's floor shows it well enough

    def __repr__(self) -> str:
        return f"HalfSpace(normal={self.normal.tolist()}, offset={self.offset})"
