"""Depth images to world points: pinhole back-projection, invalid-pixel filtering,
segmentation masks, the robot self-filter, and the camera-ray sign used by the ESDF.

Camera convention (OpenCV): ``x`` right, ``y`` down, ``z`` forward (optical axis), in
metres; pixel ``(row v, column u)`` has its centre at integer ``(u, v)`` and its ray
through ``((u - cx) / fx, (v - cy) / fy, 1)``. Depth is the ``z`` coordinate (not the
ray length). ``T_world_camera [4, 4]`` maps camera-frame points to the world frame.

Invalid pixels (dropped, and saying nothing about free space): 0, NaN, negative,
``+inf``, below ``min_depth`` or beyond ``max_depth``, flying pixels (a jump of more
than ``flying_threshold * depth`` to a valid 4-neighbour, i.e. the smeared pixels at
depth edges), and pixels excluded by a mask or label. By default NaN and ``inf`` are
treated as "no return" (what RGB-D drivers emit for pixels without a measurement), not
as an error; ``DepthFilter(nonfinite="raise")`` makes any non-finite pixel a
``ValueError`` naming the depth image, for pipelines where NaN can only mean a bug
upstream. Depth in millimetres and implausible intrinsics are caught by range checks
(``ValueError``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from nudge._checks import check_data
from nudge._consts import build_constants

__all__ = [
    "DepthFilter",
    "DepthFrame",
    "PinholeIntrinsics",
    "carve_sign",
    "depth_to_points",
    "frames_to_points",
    "self_filter",
    "valid_depth_mask",
]


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole camera: focal lengths and principal point in pixels, image size.

    Range check: focal lengths finite and > 0, principal point inside the image, and a
    horizontal and vertical field of view between 5 and 170 degrees (catches focal
    lengths in metres or millimetres, or swapped width and height).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = dict(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals.values()):
            raise ValueError(f"bad intrinsics: fx, fy, cx, cy must be finite numbers, got {vals}")
        if int(self.width) != self.width or int(self.height) != self.height or self.width < 1 or self.height < 1:
            raise ValueError(f"bad intrinsics: width, height must be positive integers, got "
                             f"{self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"bad intrinsics: fx, fy must be > 0 pixels, got fx={self.fx}, fy={self.fy}")
        if not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            raise ValueError(f"bad intrinsics: principal point ({self.cx}, {self.cy}) lies outside the "
                             f"{self.width}x{self.height} image")
        for name, size, f in (("horizontal", self.width, self.fx), ("vertical", self.height, self.fy)):
            fov = math.degrees(2 * math.atan(size / (2 * f)))
            if not 5.0 <= fov <= 170.0:
                raise ValueError(f"bad intrinsics: {name} field of view {fov:.2f} deg (from f={f} px, "
                                 f"size {size} px) is outside [5, 170] deg; focal lengths must be in pixels")

    @classmethod
    def from_matrix(cls, K: Sequence[Sequence[float]], width: int, height: int) -> PinholeIntrinsics:
        """From a 3x3 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        K = torch.as_tensor(K, dtype=torch.float64)
        if K.shape != (3, 3):
            raise ValueError(f"bad intrinsics: K must be 3x3, got {tuple(K.shape)}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))


@dataclass(frozen=True)
class DepthFilter:
    """Which depth pixels are valid (module doc). Each field is a plain number."""

    min_depth: float = 0.1
    """Nearest valid depth (metres)."""
    max_depth: float = 3.0
    """Farthest valid depth (metres); beyond it pixels are dropped."""
    flying_threshold: float = 0.05
    """Relative depth jump to a 4-neighbour that marks a flying pixel (0 disables); with a
    pixel stride s the neighbours are s pixels apart and the threshold is s times this."""
    depth_scale: float = 1.0
    """Metres per depth unit (0.001 for millimetre uint16 images)."""
    max_plausible: float = 20.0
    """Range check: a median valid depth (after scaling) above this raises (millimetres?)."""
    nonfinite: str = "drop"
    """NaN / inf pixels: ``"drop"`` (no return, the drivers' convention) or ``"raise"``."""

    def __post_init__(self) -> None:
        if self.nonfinite not in ("drop", "raise"):
            raise ValueError(f"nonfinite must be 'drop' or 'raise', got {self.nonfinite!r}")
        if not (0 <= self.min_depth < self.max_depth and math.isfinite(self.max_depth)):
            raise ValueError(f"need 0 <= min_depth < max_depth < inf, got {self.min_depth}, {self.max_depth}")
        if not (self.flying_threshold >= 0 and self.depth_scale > 0 and self.max_plausible > 0):
            raise ValueError(f"flying_threshold >= 0, depth_scale > 0, max_plausible > 0 required, got "
                             f"{self.flying_threshold}, {self.depth_scale}, {self.max_plausible}")


@dataclass(frozen=True)
class DepthFrame:
    """One depth image with everything needed to place it in the world.

    ``depth [H, W]`` (depth units, see ``DepthFilter.depth_scale``), ``T_world_camera
    [4, 4]``, ``stamp`` capture time (seconds), ``exclude [H, W]`` bool (True = drop the
    pixel: robot, target, table masks), or ``labels [H, W]`` int with ``exclude_labels``.
    ``q [n_q]``: the robot's joints at capture time; with a robot given to the builder,
    this frame's points are self-filtered at these joints (frames without ``q`` use the
    builder's ``q``), so cameras captured at different times are each filtered right.
    """

    depth: torch.Tensor
    intrinsics: PinholeIntrinsics
    T_world_camera: torch.Tensor
    stamp: float | None = None
    exclude: torch.Tensor | None = None
    labels: torch.Tensor | None = None
    exclude_labels: tuple[int, ...] = ()
    camera_id: str = "cam0"
    q: Sequence[float] | torch.Tensor | None = None
    meta: dict = field(default_factory=dict)


def _as_tensor(x: object) -> torch.Tensor:
    """``torch.as_tensor`` that also takes numpy views with negative strides (flipped images)."""
    return torch.as_tensor(np.ascontiguousarray(x) if isinstance(x, np.ndarray) else x)


def _as_depth(depth: object, K: PinholeIntrinsics, scale: float) -> torch.Tensor:
    check_data(depth, "depth")
    d = _as_tensor(depth)
    if d.ndim != 2 or tuple(d.shape) != (K.height, K.width):
        raise ValueError(f"depth must have shape [H, W] = [{K.height}, {K.width}] (from the intrinsics), "
                         f"got {tuple(d.shape)}")
    if d.dtype == torch.bool or d.is_complex():
        raise ValueError(f"depth must be a real-valued image, got {d.dtype}")
    d = d.to(torch.float32) if not d.is_floating_point() else d
    return d * scale if scale != 1.0 else d


def _raise_nonfinite(finite: torch.Tensor) -> None:
    if not bool(finite.all()):
        raise ValueError(f"depth has {int((~finite).sum())} non-finite (NaN/inf) pixel(s) of {finite.numel()}; "
                         f"pass DepthFilter(nonfinite='drop') to treat them as no return")


def valid_depth_mask(depth: torch.Tensor, K: PinholeIntrinsics, flt: DepthFilter = DepthFilter()) -> torch.Tensor:
    """``depth [H, W]`` -> ``(z [H, W] metres, valid [H, W] bool)`` (module doc).

    Raises ``ValueError`` if the median valid depth exceeds ``flt.max_plausible``
    (likely millimetres: pass ``depth_scale=0.001``).
    """
    z = _as_depth(depth, K, flt.depth_scale)
    fin = torch.isfinite(z)
    if flt.nonfinite == "raise":
        _raise_nonfinite(fin)
    ok = fin & (z > 0)
    n_ok = int(ok.sum())
    if n_ok and int((ok & (z > flt.max_plausible)).sum()) * 2 > n_ok:  # median of the finite depths above it
        raise ValueError(f"depth: most valid depths exceed {flt.max_plausible} m (median above it); "
                         f"is it in millimetres? pass DepthFilter(depth_scale=0.001)")
    valid = ok & (z >= flt.min_depth) & (z <= flt.max_depth)
    if flt.flying_threshold > 0:  # each image axis with >= 2 pixels (a 1-row image still has columns)
        zv = torch.where(valid, z, torch.zeros_like(z))
        thr = flt.flying_threshold * zv
        fly = torch.zeros_like(valid)
        for dim in (0, 1):
            n = z.shape[dim]
            if n < 2:
                continue
            a, b = zv.narrow(dim, 1, n - 1), zv.narrow(dim, 0, n - 1)
            jump = ((a - b).abs() > torch.minimum(thr.narrow(dim, 1, n - 1), thr.narrow(dim, 0, n - 1))) \
                & valid.narrow(dim, 1, n - 1) & valid.narrow(dim, 0, n - 1)
            fly.narrow(dim, 1, n - 1).logical_or_(jump)
            fly.narrow(dim, 0, n - 1).logical_or_(jump)
        valid = valid & ~fly
    return z, valid


def _check_T(T: object, name: str = "T_world_camera") -> torch.Tensor:
    check_data(T, name)
    T = torch.as_tensor(T, dtype=torch.float64)
    if T.shape != (4, 4) or not bool(torch.isfinite(T).all()):
        raise ValueError(f"{name} must be a finite [4, 4] transform, got shape {tuple(T.shape)}")
    R = T[:3, :3]
    if float((R.T @ R - torch.eye(3, dtype=torch.float64)).abs().max()) > 1e-5 or float(torch.det(R)) <= 0:
        raise ValueError(f"{name}[:3, :3] must be a rotation matrix")
    return T


def _frame_mask(frame: DepthFrame, flt: DepthFilter, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Valid-and-not-excluded ``(z, keep)`` of a frame, subsampled by ``stride``."""
    K = frame.intrinsics
    z, valid = valid_depth_mask(frame.depth, K, flt) if stride == 1 else (None, None)
    if stride > 1:
        z = _as_depth(frame.depth, K, flt.depth_scale)
        if flt.nonfinite == "raise":  # every pixel, not only the strided ones
            _raise_nonfinite(torch.isfinite(z))
        sub = PinholeIntrinsics(K.fx / stride, K.fy / stride, K.cx / stride, K.cy / stride,
                                len(range(0, K.width, stride)), len(range(0, K.height, stride)))
        # Neighbours are ``stride`` pixels apart: the same per-pixel relative jump is ``stride`` times larger.
        z, valid = valid_depth_mask(z[::stride, ::stride], sub, dataclasses.replace(
            flt, flying_threshold=flt.flying_threshold * stride, depth_scale=1.0))
    if frame.exclude is not None:
        check_data(frame.exclude, "exclude")
        ex = _as_tensor(frame.exclude).to(valid.device, torch.bool)
        if tuple(ex.shape) != (K.height, K.width):
            raise ValueError(f"exclude must have shape [{K.height}, {K.width}], got {tuple(ex.shape)}")
        valid = valid & ~ex[::stride, ::stride]
    if frame.labels is not None and frame.exclude_labels:
        check_data(frame.labels, "labels")
        lab = _as_tensor(frame.labels).to(valid.device)
        if tuple(lab.shape) != (K.height, K.width):
            raise ValueError(f"labels must have shape [{K.height}, {K.width}], got {tuple(lab.shape)}")
        if lab.is_complex() or lab.is_floating_point() and not bool(torch.isfinite(lab).all()):
            raise ValueError(f"labels must be an integer (or finite float) image, got {lab.dtype}")
        lab = lab if lab.is_floating_point() else lab.to(torch.int64)  # uint16/uint32/bool: isin can't promote
        bad = torch.isin(lab[::stride, ::stride], torch.as_tensor(frame.exclude_labels, dtype=lab.dtype,
                                                                  device=lab.device))
        valid = valid & ~bad
    return z, valid


def depth_to_points(frame: DepthFrame, flt: DepthFilter = DepthFilter(), stride: int = 1) -> torch.Tensor:
    """World points ``[N, 3]`` (float32, metres) of a frame's valid, unmasked pixels.

    ``stride`` keeps every ``stride``-th row and column (the filter runs on that image).
    """
    z, valid = _frame_mask(frame, flt, stride)
    return dense_points(frame, z, valid, stride)[valid.reshape(-1)]


def dense_points(frame: DepthFrame, z: torch.Tensor, valid: torch.Tensor, stride: int) -> torch.Tensor:
    """World points ``[h * w, 3]`` of every strided pixel, NaN rows where not ``valid``
    (no compaction: the voxelizer drops NaN rows for free)."""
    K = frame.intrinsics
    T = _check_T(frame.T_world_camera).to(z.device, torch.float32)
    rays = _rays(K, stride, tuple(z.shape), z.device)  # [h, w, 3], z component 1
    zn = torch.where(valid, z.to(torch.float32), float("nan"))
    p_cam = (rays * zn.unsqueeze(-1)).view(-1, 3)
    return p_cam @ T[:3, :3].T + T[:3, 3]


@functools.lru_cache(maxsize=16)
def _rays(K: PinholeIntrinsics, stride: int, hw: tuple[int, int], device: torch.device) -> torch.Tensor:
    """Camera-frame rays ``[h, w, 3]`` with unit z of the strided pixels (cached per
    intrinsics, stride, size and device; built outside inference mode)."""
    def build() -> torch.Tensor:
        v = torch.arange(hw[0], dtype=torch.float32, device=device) * stride
        u = torch.arange(hw[1], dtype=torch.float32, device=device) * stride
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        return torch.stack(((uu - K.cx) / K.fx, (vv - K.cy) / K.fy, torch.ones_like(uu)), -1)

    return build_constants(build)


def self_filter(points: torch.Tensor, robot, q: torch.Tensor, T_world_base: torch.Tensor | None = None,
                margin: float = 0.02, drop: bool = True) -> torch.Tensor:
    """Drop points ``[N, 3]`` (world) inside any robot sphere grown by ``margin`` at joints ``q [n_q]``.

    Sphere centres come from ``robot.sphere_centers(q)`` (base frame) mapped by
    ``T_world_base [4, 4]`` (identity if None). Returns the kept points ``[M, 3]``, or
    with ``drop=False`` all ``N`` rows with the removed ones set to NaN.
    """
    q = robot.check_q(torch.as_tensor(q, dtype=torch.float64), "q")
    if q.ndim != 1:
        raise ValueError(f"q must have shape [{robot.n_q}] for the self-filter, got {tuple(q.shape)}")
    c = robot.sphere_centers(q)
    if T_world_base is not None:
        T = _check_T(T_world_base, "T_world_base")
        c = c @ T[:3, :3].T + T[:3, 3]
    c = c.to(points.device, torch.float32)
    r = robot.sphere_radii.to(points.device, torch.float32) + margin
    if c.shape[0] == 0 or points.shape[0] == 0:
        return points
    lo, hi = (c - r[:, None]).min(0).values, (c + r[:, None]).max(0).values
    near = ((points >= lo) & (points <= hi)).all(-1)
    idx = near.nonzero().squeeze(-1)
    keep = torch.ones(points.shape[0], dtype=torch.bool, device=points.device)
    for chunk in idx.split(65536):
        d2 = torch.cdist(points[chunk], c).square_()
        keep[chunk] = ~(d2 < r * r).any(-1)
    return points[keep] if drop else points.masked_fill(~keep[:, None], float("nan"))


def auto_stride(K: PinholeIntrinsics, voxel_size: float, max_depth: float) -> int:
    """Largest pixel stride whose footprint at ``max_depth`` (metres) stays below half a
    voxel: finer sampling adds no information to a map of that resolution."""
    return max(1, int(0.5 * voxel_size * min(K.fx, K.fy) / max_depth))


def far_depth(T_world_camera: torch.Tensor, lo: Sequence[float], hi: Sequence[float]) -> float:
    """Largest camera depth (z, metres) of the corners of the box ``[lo, hi]`` (world)."""
    T = _check_T(T_world_camera)
    c = torch.tensor([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                     dtype=torch.float64)
    return float(((c - T[:3, 3]) @ T[:3, :3])[:, 2].max())


def frames_to_points(
    frames: Iterable[DepthFrame], flt: DepthFilter, stride: int | str = 1, voxel_size: float = 0.02, robot=None,
    q=None, T_world_base=None, self_margin: float = 0.02, device=None,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor, int]]]:
    """All frames' world points ``[N, 3]`` with NaN rows for dropped pixels (invalid,
    masked, or inside the robot when ``robot`` and ``q`` are given), and per frame
    ``(z, valid, stride)`` for :func:`carve_sign`. ``stride="auto"`` picks per frame
    :func:`auto_stride` at the farthest depth of the grid ``box = (lo, hi)`` (world)."""
    pts, masks = [], []
    for f in frames:
        if not isinstance(f, DepthFrame):
            raise ValueError(f"frames must be DepthFrame objects, got {type(f).__name__}")
        if stride == "auto":  # footprint <= half a voxel at the farthest valid depth in the grid box
            zmax = flt.max_depth if box is None else min(flt.max_depth, max(far_depth(f.T_world_camera, *box),
                                                                                flt.min_depth))
            s = auto_stride(f.intrinsics, voxel_size, zmax)
        else:
            s = int(stride)
        if s < 1 or s > max(f.intrinsics.width, f.intrinsics.height):
            raise ValueError(f"stride must be 'auto' or an integer in [1, image size "
                             f"{max(f.intrinsics.width, f.intrinsics.height)}], got {stride!r}")
        z, valid = _frame_mask(f, flt, s)
        if device is not None:
            z, valid = z.to(device), valid.to(device)
        P = dense_points(f, z, valid, s)
        q_f = f.q if f.q is not None else q
        if robot is not None and q_f is not None:  # each frame at the joints it was captured with
            P = self_filter(P, robot, q_f, T_world_base, self_margin, drop=False)
        pts.append(P)
        masks.append((z, valid, s))
    return (torch.cat(pts) if pts else torch.zeros(0, 3, device=device)), masks


def voxel_centres(ijk: torch.Tensor, origin: torch.Tensor, voxel_size: float) -> torch.Tensor:
    """World centres ``[M, 3]`` float32 of the voxels ``ijk [M, 3]`` (grid corner ``origin``)."""
    return torch.addcmul(origin.to(ijk.device, torch.float32) + 0.5 * voxel_size, ijk.to(torch.float32),
                         torch.tensor(voxel_size, device=ijk.device))


def project_to_pixels(X: torch.Tensor, frame: DepthFrame, stride: int, hw: tuple[int, int]):
    """World points ``X [M, 3]`` -> ``(pix [M] int64, zc [M])``: the flat index of the strided
    pixel each projects to (rounded; ``h * w`` where behind the camera or outside the
    image) and its camera depth. The one projection the sign and the incremental update use."""
    K = frame.intrinsics
    T = _check_T(frame.T_world_camera)
    P = torch.tensor([[K.fx / stride, 0, K.cx / stride], [0, K.fy / stride, K.cy / stride], [0, 0, 1]],
                     dtype=torch.float64)
    M = P @ T[:3, :3].T  # world -> homogeneous strided pixel coordinates
    dev = X.device
    h = X @ M.T.to(dev, torch.float32) + (-M @ T[:3, 3]).to(dev, torch.float32)
    zc = h[:, 2]
    H, W = hw
    uv = (h[:, :2] / zc.clamp_min(1e-6).unsqueeze(-1)).round_()
    ok = (zc > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return torch.where(ok, uv[:, 1] * W + uv[:, 0], float(H * W)).long(), zc


def carve_sign(band: torch.Tensor, origin: torch.Tensor, voxel_size: float, frames: Sequence[DepthFrame],
               masks: Sequence[tuple[torch.Tensor, torch.Tensor, int]], box=None) -> torch.Tensor:
    """Indices ``[M, 3]`` of the voxels flagged in ``band [nx, ny, nz]`` that are inside
    (``box = (lo, hi)``: voxel bounds known to contain every flagged voxel).

    A voxel centre is inside when some camera sees it behind its observed surface
    (depth at its pixel < its own depth) and no camera sees it in front (depth >= its
    own depth). Pixels that are invalid or excluded say nothing.
    """
    if box is None:
        ijk = band.nonzero()  # [B, 3]
    else:
        (x0, y0, z0), (x1, y1, z1) = box
        ijk = band[x0:x1, y0:y1, z0:z1].nonzero() + torch.tensor([x0, y0, z0], device=band.device)
    if ijk.shape[0] == 0 or not frames:
        return ijk[:0]
    X = voxel_centres(ijk, origin, voxel_size)
    behind = torch.zeros(X.shape[0], dtype=torch.bool, device=X.device)
    front = torch.zeros_like(behind)
    for f, (z, valid, s) in zip(frames, masks):
        pix, zc = project_to_pixels(X, f, s, tuple(valid.shape))
        # Invalid pixels and points outside the image read NaN: every comparison is False.
        zo = torch.cat((torch.where(valid, z.to(torch.float32), float("nan")).view(-1),
                        torch.full((1,), float("nan"), device=X.device)))[pix]
        behind |= zo < zc
        front |= zo >= zc
    return ijk[behind & ~front]
