"""A voxel ESDF: signed distance on a regular grid, exact within a truncation band.

Grid convention (metres, world frame): ``origin`` is the grid's minimum *corner*; voxel
``(i, j, k)`` spans ``origin + [i, i+1) * voxel_size`` (likewise j, k) and its value is
the signed distance at its *centre* ``origin + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``.
``values`` is ``[nx, ny, nz]`` (x slowest), float32 by default, on any device.

Construction (:meth:`VoxelESDF.from_points`, :meth:`VoxelESDF.from_depth`):

1. *Occupancy.* Every input point inside the grid marks its voxel occupied (points
   outside the grid, NaN rows and dropped pixels are ignored).
2. *Unsigned distance to the sensed surface, within the band*
   (:mod:`nudge.world.distance_transform`). Each occupied voxel keeps one *site*: the
   input point nearest to its centre, a real sample of the surface. The distance at a
   voxel centre is measured to the nearest site, so it is unbiased to within the spacing
   of the samples (not to the voxel centres as a plain EDT of the occupancy would be, which
   reads obstacles up to a voxel too near). ``method="edt"`` (CPU default): a feature
   transform by separable passes (the nearest occupied centre, then its site and its
   face neighbours' sites); ``method="splat"`` (CUDA default): the exact distance to the
   sites by min-scatter. Voxels farther than ``band`` hold ``band``.
3. *Sign.* ``from_depth``: a band voxel is *inside* (negative) when at least one camera
   sees it behind its observed surface and no camera sees it in front of its surface
   (space carving along camera rays; pixels that are invalid or masked say nothing);
   inside, ``phi`` is minus the distance to the nearest site. ``from_points`` (no
   viewpoint): the sign is unknown and the points are taken as the surface of thin
   obstacles: ``phi = d >= 0``, zero on the samples (a closed surface's interior reads
   its positive distance to the surface: give depth frames where that matters).
4. *Margin* (``margin``, metres, default 0): subtracted from every value in the band (then
   clamped to ``-band``), an explicit conservative map (obstacles read ``margin`` nearer). The default map has no
   hidden bias; ``benchmarks/bench_esdf.py`` measures its error against analytic shapes.

Truncation: ``|phi|`` is the distance to the nearest site (``splat``; ``edt`` never
shorter, see :mod:`nudge.world.distance_transform`) where below ``band``;
beyond it the field is ``+band`` with zero gradient -- including the deep interior of obstacles more
than ``band`` from any observed surface (only band voxels are classified). Choose
``band >= d_safe + max sphere radius`` (the default 0.10 m covers the Panda's 7.8 cm
spheres with ``d_safe = 0.02``): then the collision cost is computed exactly.

Query: trilinear interpolation of the centre values, and its analytic gradient (the
derivative of the same trilinear interpolant, see :meth:`VoxelESDF.distance`).
Out of bounds (``oob="free"``, the default): the grid is treated as padded by two
layers of voxels, the inner one repeating the nearest face voxel and the outer one
``+band`` (free). Inside the grid, up to its faces, the field interpolates grid values
only (conservative: an obstacle at the outermost voxel keeps its distance on the face);
it blends to ``+band`` between half a voxel and 1.5 voxels outside the faces and is
exactly ``+band`` with zero gradient beyond; the index
is clamped before every read, so no query reads out of bounds, and the field stays
continuous. ``oob="raise"`` raises ``ValueError`` for any point outside the grid box.
"""

from __future__ import annotations

import functools
import math
import numbers
import zipfile
from collections.abc import Sequence
from pathlib import Path

import torch

from nudge._checks import check_tensor, is_compiling
from nudge._consts import ConstCache
from nudge.world.distance_transform import edt_band, splat_band
from nudge.world.primitives import check_points

__all__ = ["DEFAULT_MAX_VOXELS", "MIN_VOXEL_SIZE", "VoxelESDF", "grid_shape"]

DEFAULT_MAX_VOXELS = 64 * 1024 * 1024
"""Memory budget: at most this many voxels per grid (256 MiB of float32)."""


_FILE_FORMAT = "nudge.VoxelESDF/1"

_F32_MAX = float(torch.finfo(torch.float32).max)

MAX_LENGTH = 1e6
"""Largest voxel size, band and origin coordinate accepted (metres, 1000 km): beyond it
the grid's geometry overflows or loses all precision in float32."""

MIN_VOXEL_SIZE = 1e-5
"""Smallest voxel edge accepted (metres): 10 µm, far below any depth sensor's resolution,
and large enough that ``1 / voxel_size`` and the voxel indices stay exact in float32."""


def _check_voxel_size(voxel_size: float) -> float:
    v = float(voxel_size)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"voxel_size must be a finite number > 0 (metres), got {voxel_size!r}")
    if v > MAX_LENGTH:
        raise ValueError(f"voxel_size {v!r} m is above {MAX_LENGTH:g} m; voxel sizes are in metres")
    if v < MIN_VOXEL_SIZE:
        raise ValueError(f"voxel_size {v!r} m is below {MIN_VOXEL_SIZE} m (10 µm); voxel sizes are in metres")
    return v


def _check_origin(origin: object) -> tuple[float, float, float]:
    """``origin`` as 3 finite floats, or ``ValueError`` (a NaN corner would put every
    point outside the grid: an empty map, every obstacle silently gone)."""
    try:
        o = tuple(float(x) for x in origin)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        o = ()
    if len(o) != 3 or not all(math.isfinite(x) and abs(x) <= MAX_LENGTH for x in o):
        raise ValueError(f"origin must be 3 finite numbers (metres, |x| <= {MAX_LENGTH:g}), got {origin!r}")
    return o  # type: ignore[return-value]


def _check_stamp(stamp: object, name: str = "stamp") -> float | None:
    if stamp is None:
        return None
    if isinstance(stamp, bool) or not isinstance(stamp, numbers.Real) or not math.isfinite(float(stamp)):
        raise ValueError(f"{name} must be a finite number of seconds or None, got {stamp!r}")
    return float(stamp)


def _apply_margin(dist: torch.Tensor, in_band: torch.Tensor, margin: float, band: float) -> torch.Tensor:
    """``dist - margin`` in the band, ``band`` beyond it, clamped to ``[-band, band]`` (the
    constructor's range, so a map sent over the wire reads the same)."""
    if margin:
        dist.sub_(margin).masked_fill_(~in_band, band).clamp_min_(-band)
    return dist


def _check_margin(margin: object, band: float) -> float:
    """``margin`` (metres) as a float in ``[0, band)``, or ``ValueError``."""
    if isinstance(margin, bool) or not isinstance(margin, numbers.Real) or not (
            math.isfinite(float(margin)) and 0 <= float(margin) < float(band)):
        raise ValueError(f"margin must be a finite number of metres in [0, band={band}), got {margin!r}")
    return float(margin)


def grid_shape(
    shape: Sequence[int] | None,
    extent: Sequence[float] | None,
    voxel_size: float,
    max_voxels: int = DEFAULT_MAX_VOXELS,
) -> tuple[int, int, int]:
    """Grid shape ``(nx, ny, nz)`` from ``shape`` or from ``extent`` (metres, rounded UP).

    Raises ``ValueError`` for voxel size <= 0, fewer than 2 voxels along an axis, or
    more than ``max_voxels`` voxels (naming the size and the memory it would take).
    """
    vs = _check_voxel_size(voxel_size)
    if (shape is None) == (extent is None):
        raise ValueError("give exactly one of shape=(nx, ny, nz) or extent=(ex, ey, ez)")
    if extent is not None:
        try:
            ext = [float(e) for e in extent]
        except (TypeError, ValueError):
            ext = []
        if len(ext) != 3 or not all(math.isfinite(e) and e > 0 for e in ext):
            raise ValueError(f"extent must be 3 finite lengths > 0 (metres), got {extent!r}")
        shp = tuple(int(math.ceil(e / vs - 1e-9)) for e in ext)
    else:
        shp = tuple(int(n) for n in shape)  # type: ignore[union-attr]
        if len(shp) != 3 or any(int(n) != n for n in shape):  # type: ignore[union-attr]
            raise ValueError(f"shape must be 3 integers (nx, ny, nz), got {shape!r}")
    if any(n < 2 for n in shp):
        raise ValueError(f"grid shape must have at least 2 voxels per axis, got {shp}")
    total = shp[0] * shp[1] * shp[2]
    if total > max_voxels:
        raise ValueError(
            f"grid of shape {shp} has {total:,} voxels ({4 * total / 2**20:.0f} MiB float32), "
            f"over the memory budget max_voxels={max_voxels:,}"
        )
    return shp  # type: ignore[return-value]


def _distance(method: str, points, origin, shape, voxel_size, band, region=None):
    if not (math.isfinite(float(band)) and 0 < band <= MAX_LENGTH):
        raise ValueError(f"band must be a finite number in (0, {MAX_LENGTH:g}] (metres), got {band!r}")
    if method == "auto":
        method = "splat" if points.device.type == "cuda" else "edt"
    if method not in ("edt", "splat"):
        raise ValueError(f"method must be 'auto', 'edt' or 'splat', got {method!r}")
    return (edt_band if method == "edt" else splat_band)(points, origin, shape, voxel_size, band, region)


def signed_from_frames(frames, pts, masks, origin: torch.Tensor, shape, voxel_size: float, band: float,
                       method: str, margin: float, region=None) -> torch.Tensor:
    """Steps 2-4 of the module doc for the points ``pts [N, 3]`` of ``frames`` (their
    ``masks`` from :func:`~nudge.perception.depth.frames_to_points`): the signed grid
    ``[nx, ny, nz]`` float32, computed within ``region`` only (``band`` elsewhere; see
    :mod:`nudge.world.distance_transform` for what stays exact)."""
    from nudge.perception.depth import carve_sign

    dist, in_band, box = _distance(method, pts, origin, shape, voxel_size, band, region)
    ins = carve_sign(in_band, origin, voxel_size, frames, masks, box).T  # [3, M] inside voxels
    dist.index_put_(tuple(ins), -dist[tuple(ins)])
    return _apply_margin(dist, in_band, margin, band)


_PAD = 3
"""Padding layers on each side of each axis (module doc, "Out of bounds")."""


def _padded(shape: Sequence[int], dtype: torch.dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """An empty padded table ``[nx + 6, ny + 6, nz + 6]`` and its interior (a view)."""
    pad = torch.empty(tuple(n + 2 * _PAD for n in shape), dtype=dtype, device=device)
    return pad, pad[3:-3, 3:-3, 3:-3]


def _fill_padding(pad: torch.Tensor, band: float) -> None:
    """Fill the padding of ``pad`` around its interior ``pad[3:-3, 3:-3, 3:-3]``: the layer
    next to each face repeats the face voxel (so the field inside the grid, up to its
    faces, interpolates grid values only: an obstacle at the outermost voxel keeps its
    distance on the face), the two layers beyond are ``+band`` (a query clamped to the
    table's ends reads two ``+band`` corners: exactly ``+band``, zero gradient)."""
    pad[2, 3:-3, 3:-3], pad[-3, 3:-3, 3:-3] = pad[3, 3:-3, 3:-3], pad[-4, 3:-3, 3:-3]
    pad[2:-2, 2, 3:-3], pad[2:-2, -3, 3:-3] = pad[2:-2, 3, 3:-3], pad[2:-2, -4, 3:-3]
    pad[2:-2, 2:-2, 2], pad[2:-2, 2:-2, -3] = pad[2:-2, 2:-2, 3], pad[2:-2, 2:-2, -4]
    for shell in (pad[:2], pad[-2:], pad[:, :2], pad[:, -2:], pad[:, :, :2], pad[:, :, -2:]):
        shell.fill_(band)


def _build_tables(values: torch.Tensor, origin: tuple[float, float, float], voxel_size: float, band: float,
                  padded: torch.Tensor | None, dtype: torch.dtype, device: torch.device):
    """The query tables of :meth:`VoxelESDF.prepare` (built by ``ConstCache``, outside inference mode).
    ``padded``: the grid already padded (``values`` is its interior), reused for its dtype and device."""
    nx, ny, nz = values.shape
    if padded is not None and padded.dtype == dtype and padded.device == device:
        pad = padded
    else:
        pad, inner = _padded(values.shape, dtype, device)
        inner.copy_(values)
        _fill_padding(pad, band)
    flat = pad.reshape(-1)
    py, pz = ny + 2 * _PAD, nz + 2 * _PAD
    inv = 1.0 / voxel_size
    # Padded index: u = (p - origin) / voxel - 0.5 + 3 = A p + off.
    A = torch.eye(3, dtype=dtype, device=device) * inv
    off = (torch.tensor(origin, dtype=dtype, device=device) * -inv + (_PAD - 0.5)).view(3, 1)
    # Largest index below the last padded centre, in the query dtype: floor() <= n + 4.
    top = torch.tensor([nx + 5, ny + 5, nz + 5], dtype=dtype, device=device)
    hi = torch.nextafter(top, torch.zeros_like(top)).view(3, 1)
    idx_dt = torch.float64 if flat.numel() >= 2**24 else dtype  # exact integer arithmetic
    # Corner row 4 cx + 2 cy + cz: the strides, plus the corner's flat offset.
    strides = torch.tensor([py * pz, pz, 1], dtype=idx_dt, device=device).expand(8, 3).contiguous()
    corners = torch.tensor([a * py * pz + b * pz + c for a in (0, 1) for b in (0, 1) for c in (0, 1)],
                           device=device, dtype=idx_dt).view(8, 1)
    idx_int = torch.int32 if flat.numel() < 2**31 else torch.int64
    return (flat, torch.tensor(inv, dtype=dtype, device=device), A, off, hi, strides, corners, idx_int)


class VoxelESDF:
    """Signed distance on a voxel grid (module doc): the SDF protocol over a snapshot.

    Instances are immutable snapshots: nothing mutates ``values`` after construction,
    so a reference swap is an atomic map update for concurrent readers.

    Args:
        values: ``[nx, ny, nz]`` signed distance at voxel centres (metres).
        origin: grid minimum corner ``(x, y, z)`` in the world frame (metres).
        voxel_size: edge length (metres, > 0).
        band: truncation band (metres): values are clamped to ``[-band, band]``.
        stamp: capture time (seconds, sender's clock) of the newest data, or None.
        oob: ``"free"`` (default) or ``"raise"`` for queries outside the grid box.
        oldest_stamp: capture time of the *oldest* data in the map (several cameras:
            the oldest fused frame), ``<= stamp``; None means ``stamp``. A map is as
            old as its oldest part: the live client judges freshness by it.
    """

    def __init__(self, values: torch.Tensor, origin: Sequence[float], voxel_size: float,
                 band: float = 0.10, stamp: float | None = None, oob: str = "free",
                 max_voxels: int = DEFAULT_MAX_VOXELS, oldest_stamp: float | None = None) -> None:
        vs = _check_voxel_size(voxel_size)
        values = check_tensor(values, "values", min_ndim=3, expected="[nx, ny, nz]")
        if values.ndim != 3:
            raise ValueError(f"values must have shape [nx, ny, nz], got {tuple(values.shape)}")
        grid_shape(tuple(values.shape), None, vs, max_voxels)
        o = _check_origin(origin)
        if isinstance(band, bool) or not isinstance(band, numbers.Real) or not (math.isfinite(band) and 0 < band <= _F32_MAX):
            raise ValueError(f"band must be a finite number > 0 (metres, finite in float32), got {band!r}")
        if oob not in ("free", "raise"):
            raise ValueError(f"oob must be 'free' or 'raise', got {oob!r}")
        stamp, oldest_stamp = _check_stamp(stamp), _check_stamp(oldest_stamp, "oldest_stamp")
        if oldest_stamp is not None and (stamp is None or oldest_stamp > stamp):
            raise ValueError(f"oldest_stamp {oldest_stamp!r} must be <= stamp {stamp!r} (and needs a stamp)")
        self._set(values.clamp(-band, band), o, vs, float(band), stamp, oob, oldest_stamp)

    def _set(self, values, origin, voxel_size, band, stamp, oob, oldest_stamp=None, padded=None) -> None:
        self.values, self.origin, self.voxel_size, self.band = values, origin, voxel_size, band
        self.stamp, self.oob = stamp, oob
        self.oldest_stamp = stamp if oldest_stamp is None else oldest_stamp
        self._empty: bool | None = None
        # Per (dtype, device), on demand. The builder holds the values, not self: no
        # reference cycle, so a dropped snapshot is freed at once.
        self._tables = ConstCache(functools.partial(_build_tables, values, origin, voxel_size, band, padded),
                                  eager=False)

    @classmethod
    def _trusted(cls, values, origin, voxel_size, band, stamp, oldest_stamp=None) -> VoxelESDF:
        """Builders' constructor: values already checked, finite and clamped to the band."""
        self = cls.__new__(cls)
        self._set(values, tuple(float(x) for x in origin), float(voxel_size), float(band), stamp, "free",
                  oldest_stamp)
        return self

    @classmethod
    def _from_buffer(cls, values: torch.Tensor, origin: Sequence[float], voxel_size: float, band: float,
                     stamp: float, oldest_stamp: float | None = None,
                     max_voxels: int = DEFAULT_MAX_VOXELS) -> VoxelESDF:
        """The constructor for a received grid (``values`` float32, e.g. a view of a
        message): the same checks and the same numbers as :class:`VoxelESDF`'s, in three
        passes that do not hold the GIL -- one ``aminmax`` (finiteness and emptiness),
        the clamped values written into the interior of the padded table, and its
        padding filled (:func:`_fill_padding`) (``values`` is then a view of the padded
        float32 table)."""
        vs = _check_voxel_size(voxel_size)
        if values.ndim != 3 or values.dtype != torch.float32:
            raise ValueError(f"values must be a float32 [nx, ny, nz] tensor, got {values.dtype} "
                             f"{tuple(values.shape)}")
        grid_shape(tuple(values.shape), None, vs, max_voxels)
        o = _check_origin(origin)
        if isinstance(band, bool) or not isinstance(band, numbers.Real) or not (math.isfinite(band) and 0 < band <= _F32_MAX):
            raise ValueError(f"band must be a finite number > 0 (metres, finite in float32), got {band!r}")
        stamp, oldest_stamp = _check_stamp(stamp), _check_stamp(oldest_stamp, "oldest_stamp")
        if oldest_stamp is not None and (stamp is None or oldest_stamp > stamp):
            raise ValueError(f"oldest_stamp {oldest_stamp!r} must be <= stamp {stamp!r} (and needs a stamp)")
        with torch.inference_mode(False):
            lo, hi = torch.aminmax(values)  # NaN propagates
            if not (math.isfinite(float(lo)) and math.isfinite(float(hi))):
                raise ValueError(f"values contain NaN/Inf (shape {tuple(values.shape)})")
            nx, ny, nz = values.shape
            pad, interior = _padded(values.shape, torch.float32, values.device)
            torch.clamp(values, -float(band), float(band), out=interior)  # touches the memory once
            _fill_padding(pad, float(band))  # the two padding layers only
        self = cls.__new__(cls)
        self._set(interior, o, vs, float(band), stamp, "free", oldest_stamp, padded=pad)
        self._empty = bool(lo >= band)
        return self

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_points(cls, points: torch.Tensor, origin: Sequence[float], shape: Sequence[int] | None = None,
                    voxel_size: float = 0.02, *, extent: Sequence[float] | None = None, band: float = 0.10,
                    stamp: float | None = None, max_voxels: int = DEFAULT_MAX_VOXELS, method: str = "auto",
                    device: torch.device | str | None = None, margin: float = 0.0) -> VoxelESDF:
        """ESDF of a point cloud ``points [N, 3]`` (world, metres; N may be 0).

        Sign: none, ``phi = d - margin`` within the band (module doc, steps 3 and 4). Give
        ``shape`` or ``extent`` (metres, rounded up to whole voxels).
        """
        shp = grid_shape(shape, extent, voxel_size, max_voxels)
        origin = _check_origin(origin)
        pts = check_tensor(points, "points", last_dims=(3,), min_ndim=2, expected="[N, 3]").reshape(-1, 3)
        if pts.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"points must be float32 or float64, got {pts.dtype}")
        if device is not None:
            pts = pts.to(device)
        org = torch.tensor([float(x) for x in origin], dtype=torch.float64)
        dist, in_band, _ = _distance(method, pts, org, shp, voxel_size, band)
        phi = _apply_margin(dist, in_band, _check_margin(margin, band), band)
        return cls._trusted(phi, origin, voxel_size, band, stamp)

    @classmethod
    def from_depth(cls, frames, origin: Sequence[float], shape: Sequence[int] | None = None,
                   voxel_size: float = 0.02, *, extent: Sequence[float] | None = None, band: float = 0.10,
                   depth_filter=None, robot=None, q=None, T_world_base=None, self_margin: float = 0.02,
                   stride: int | str = "auto", max_voxels: int = DEFAULT_MAX_VOXELS, method: str = "auto",
                   device: torch.device | str | None = None, margin: float = 0.0) -> VoxelESDF:
        """ESDF of one or several :class:`~nudge.perception.depth.DepthFrame` (module doc).

        Depth is filtered (``depth_filter``, a :class:`~nudge.perception.depth.DepthFilter`),
        masked pixels dropped, and with ``robot`` and ``q`` points inside the robot's
        spheres (+``self_margin``) removed. ``stamp`` is the newest frame's capture time.
        ``margin`` (metres): subtracted within the band (module doc, step 4).
        """
        from nudge.perception.depth import DepthFilter, DepthFrame, frames_to_points

        if isinstance(frames, DepthFrame):
            frames = [frames]
        frames = list(frames)
        shp = grid_shape(shape, extent, voxel_size, max_voxels)
        origin = _check_origin(origin)
        flt = depth_filter or DepthFilter()
        m = _check_margin(margin, band)
        lo = [float(x) for x in origin]
        pts, valid = frames_to_points(frames, flt, stride=stride, voxel_size=voxel_size, robot=robot, q=q,
                                      T_world_base=T_world_base, self_margin=self_margin, device=device,
                                      box=(lo, [o + n * voxel_size for o, n in zip(lo, shp)]))
        org = torch.tensor([float(x) for x in origin], dtype=torch.float64)
        dist = signed_from_frames(frames, pts, valid, org, shp, voxel_size, band, method, m)
        stamps = [f.stamp for f in frames if f.stamp is not None]
        return cls._trusted(dist, origin, voxel_size, band, max(stamps) if stamps else None,
                            min(stamps) if stamps else None)

    # ------------------------------------------------------------------ protocol
    @property
    def is_empty(self) -> bool:
        """True when no voxel is closer than ``band`` to an obstacle (computed once)."""
        if self._empty is None:
            self._empty = bool((self.values >= self.band).all())
        return self._empty

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)  # type: ignore[return-value]

    def centers(self) -> torch.Tensor:
        """Voxel centres ``[nx, ny, nz, 3]`` (world, float64, on the values' device)."""
        ax = [self.origin[a] + (torch.arange(n, dtype=torch.float64, device=self.values.device) + 0.5)
              * self.voxel_size for a, n in enumerate(self.shape)]
        return torch.stack(torch.meshgrid(*ax, indexing="ij"), -1)

    def prepare(self, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> None:
        """Build the query tables for points of ``dtype`` on ``device`` (default: the
        values' device) now, so the first :meth:`distance` in that dtype and on that
        device costs no more than any other.

        The tables (built once per ``(dtype, device)`` and kept with the snapshot) are
        the grid padded (the face voxels repeated once, then ``+band``) and flattened, the affine map from
        points to padded centre indices, the upper clamp bound, the strides and the
        corner offsets. Call it off the control loop, e.g. where a new map arrives.
        """
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype must be a floating torch dtype, got {dtype!r}")
        dev = self.values.device if device is None else torch.device(device)
        if dev.type == "cuda" and dev.index is None:  # queries come with the index ("cuda:0")
            dev = torch.device("cuda", torch.cuda.current_device())
        self._tables(dtype, dev)

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``points [..., 3]`` (world, metres) -> ``(dist [...], grad [..., 3])``, same dtype/device.

        With ``u = (p - origin) / voxel_size - 1/2`` (continuous centre index), cell
        ``i0 = floor(u)`` and fraction ``f = u - i0``, the interpolant is
        ``phi = sum_c V_c prod_a (f_a if c_a else 1 - f_a)``; its derivative along ``x``
        is ``(1 / voxel_size) * bilinear_{y,z}(V[1, :, :] - V[0, :, :])`` (same for y, z),
        computed from the same eight corner values (no finite differences). On cell
        faces the gradient takes the upper cell's one-sided value. Out of bounds: the
        grid is padded by two layers of ``+band`` and the index clamped to the padding
        (module doc), so no read leaves the grid and the field is continuous.

        ``grad`` may be a non-contiguous view (it is computed component-major).
        """
        return self.distance_unchecked(check_points(points))

    def distance_unchecked(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The kernel of :meth:`distance` (``points [..., 3]`` trusted: finite, floating).
        No host synchronisation, except the bounds test of ``oob="raise"``."""
        shape = points.shape
        P = points.reshape(-1, 3)
        consts = self._tables(P.dtype, P.device)
        if self.oob == "raise":
            u = (P - torch.tensor(self.origin, dtype=P.dtype, device=P.device)) * consts[1]
            bad = ((u < 0) | (u > torch.tensor(self.shape, dtype=P.dtype, device=P.device))).any(-1)
            if bool(bad.any()):
                raise ValueError(f"{int(bad.sum())} point(s) lie outside the ESDF grid box "
                                 f"(origin {self.origin}, shape {self.shape}, voxel {self.voxel_size} m)")
        if P.requires_grad and torch.is_grad_enabled():
            dist, grad = _Query.apply(P, consts)
        elif is_compiling():
            dist, grad = self._interpolate_traced(P, *consts)
        else:
            dist, grad = self._interpolate(P, *consts)
        return dist.reshape(shape[:-1]), grad.reshape(shape)

    @staticmethod
    def _interpolate(P, flat, inv, A, off, hi, strides, corners, idx_int):
        """Trilinear value and gradient of ``P [N, 3]`` -> ``(dist [N], grad [N, 3])``.

        Pure tensor code, component-major (``[k, N]`` rows, contiguous along ``N``) so
        every kernel runs on its fast path; each pass writes straight into the buffer
        the next one reads, and ``grad`` is returned as a view of the last buffer.
        """
        uc = torch.addmm(off, A, P.T).clamp_min_(0.0)  # [3, N] padded centre index
        torch.minimum(uc, hi, out=uc)
        i0 = uc.floor()
        fx, fy, fz = uc.sub_(i0).unbind(0)
        idx = torch.addmm(corners, strides, i0.to(strides.dtype)).to(idx_int)  # [8, N] flat index
        N = idx.shape[1]
        C = flat.index_select(0, idx.view(-1)).view(2, 2, 2, N)  # [cx, cy, cz, N]
        c0, c1 = C.unbind(2)
        # Along z: S[x, y] = (dV/dz, V).
        S = C.new_empty(2, 2, 2, N)
        sd, sv = S.unbind(2)
        torch.sub(c1, c0, out=sd)
        torch.addcmul(c0, fz, sd, out=sv)
        s0, s1 = S.unbind(1)
        # Along y: T[x] = (y-differences (d2V/dydz: unused, dV/dy), interpolants (dV/dz, V)).
        T = C.new_empty(2, 2, 2, N)
        td, ti = T.unbind(1)
        torch.sub(s1, s0, out=td)
        torch.addcmul(s0, fy, td, out=ti)
        t0, t1 = T.view(2, 4, N)[:, 1:].unbind(0)  # (dV/dy, dV/dz, V) at x0, x1
        # Along x: Z = (x-differences: unused, unused, dphi/dx | dphi/dy, dphi/dz, phi).
        Z = C.new_empty(2, 3, N)
        zd, zi = Z.unbind(0)
        torch.sub(t1, t0, out=zd)
        torch.addcmul(t0, fx, zd, out=zi)
        Z = Z.view(6, N)
        return Z[5], Z[2:5].mul_(inv).T  # index units -> metres

    @staticmethod
    def _interpolate_traced(P, flat, inv, A, off, hi, strides, corners, idx_int):
        """The same interpolant for ``torch.compile`` traces: functional code (no ``out=``
        buffers or views), which inductor fuses into a few loops around one gather; eager,
        :meth:`_interpolate` is faster. Equal to it up to float rounding."""
        uc = torch.minimum(torch.addmm(off, A, P.T).clamp_min(0.0), hi)  # [3, N]
        i0 = uc.floor()
        fx, fy, fz = uc - i0
        idx = (strides[:1] @ i0.to(strides.dtype) + corners).to(idx_int)  # [8, N]
        c = flat[idx.reshape(-1)].view(2, 2, 2, -1)  # [cx, cy, cz, N]
        dz = c[:, :, 1] - c[:, :, 0]  # [x, y, N]
        vz = c[:, :, 0] + fz * dz
        dy = vz[:, 1] - vz[:, 0]  # [x, N]
        vy = vz[:, 0] + fy * dy
        dzy = dz[:, 0] + fy * (dz[:, 1] - dz[:, 0])
        gx = vy[1] - vy[0]
        grad = torch.stack((gx, dy[0] + fx * (dy[1] - dy[0]), dzy[0] + fx * (dzy[1] - dzy[0])), -1) * inv
        return vy[0] + fx * gx, grad

    # ------------------------------------------------------------------ utilities
    def to(self, device: torch.device | str) -> VoxelESDF:
        """The same snapshot with its values on ``device``."""
        return VoxelESDF(self.values.to(device), self.origin, self.voxel_size, self.band, self.stamp, self.oob,
                         oldest_stamp=self.oldest_stamp)

    def save(self, path: str | Path) -> None:
        """Write the snapshot (values, origin, voxel size, band, stamps) with ``torch.save``:
        a zip holding one dict of plain numbers, strings and one tensor (see :meth:`load`)."""
        torch.save(dict(format=_FILE_FORMAT, values=self.values.detach().cpu().contiguous(),
                        origin=list(self.origin), voxel_size=self.voxel_size, band=self.band, stamp=self.stamp,
                        oob=self.oob, oldest_stamp=self.oldest_stamp), str(path))

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str = "cpu",
             max_voxels: int = DEFAULT_MAX_VOXELS) -> VoxelESDF:
        """Read a file written by :meth:`save`; safe on untrusted files.

        Nothing in the file is executed: ``torch.load(weights_only=True)`` unpickles only
        tensors and plain containers/numbers/strings (no classes, no code), the file's
        size is checked against the memory budget before it is read, and every field is
        validated like the constructor's arguments. Anything else -- random bytes, a
        truncated file, another pickle, a missing or ill-typed field, NaN values --
        raises ``ValueError`` naming the file and what was expected (a missing file
        stays ``FileNotFoundError``).
        """
        path = Path(path)
        expected = (f"expected a nudge VoxelESDF file written by VoxelESDF.save (a torch.save zip of a dict with "
                    f"format={_FILE_FORMAT!r}, values [nx, ny, nz] float tensor, origin, voxel_size, band, "
                    f"stamp, oob)")
        size = path.stat().st_size  # FileNotFoundError / PermissionError as they are
        budget = 8 * max_voxels + (1 << 20)
        if size > budget:
            raise ValueError(f"{path}: {size:,} bytes, larger than any grid within max_voxels={max_voxels:,}; "
                             f"{expected}")
        if zipfile.is_zipfile(path):  # the sizes its entries inflate to, from the zip's directory, before reading
            try:
                with zipfile.ZipFile(path) as z:
                    infos = z.infolist()
            except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError) as exc:
                raise ValueError(f"{path}: not a readable VoxelESDF file ({exc}); {expected}") from None
            inflated = sum(i.file_size for i in infos)
            if len(infos) > 64 or inflated > budget:
                raise ValueError(f"{path}: {len(infos)} zip entries inflating to {inflated:,} bytes, more than any "
                                 f"grid within max_voxels={max_voxels:,} needs ({budget:,}); {expected}")
        try:
            d = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - UnpicklingError, RuntimeError (bad zip), EOFError, ...
            raise ValueError(f"{path}: not a readable VoxelESDF file ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200] if str(exc) else ''}); {expected}") from None
        if not isinstance(d, dict) or d.get("format") != _FILE_FORMAT:
            raise ValueError(f"{path} is not a nudge VoxelESDF file; {expected}")
        missing = [k for k in ("values", "origin", "voxel_size", "band", "stamp", "oob") if k not in d]
        if missing:
            raise ValueError(f"{path}: missing field(s) {missing}; {expected}")
        v = d["values"]
        if not isinstance(v, torch.Tensor) or v.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"{path}: 'values' must be a float32/float64 tensor, got "
                             f"{v.dtype if isinstance(v, torch.Tensor) else type(v).__name__}; {expected}")
        vs = d["voxel_size"]
        if isinstance(vs, bool) or not isinstance(vs, numbers.Real):
            raise ValueError(f"{path}: 'voxel_size' must be a number, got {vs!r}; {expected}")
        try:
            return cls(v.to(device), d["origin"], vs, d["band"], d["stamp"], d["oob"], max_voxels=max_voxels,
                       oldest_stamp=d.get("oldest_stamp"))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: bad VoxelESDF field: {exc}") from None

    def __repr__(self) -> str:
        return (f"VoxelESDF(shape={self.shape}, origin={self.origin}, voxel_size={self.voxel_size}, "
                f"band={self.band}, stamp={self.stamp}, empty={self.is_empty})")


class _Query(torch.autograd.Function):
    """``distance`` for points that require grad: ``d dist / d p`` is the analytic
    gradient; the returned ``grad`` is not differentiated further (the trilinear
    field's second derivatives are not provided)."""

    @staticmethod
    def forward(ctx, P, consts):
        dist, grad = VoxelESDF._interpolate(P.detach(), *consts)
        ctx.save_for_backward(grad)
        ctx.mark_non_differentiable(grad)
        return dist, grad

    @staticmethod
    def backward(ctx, g_dist, _g_grad):
        (grad,) = ctx.saved_tensors
        return g_dist.unsqueeze(-1) * grad, None
