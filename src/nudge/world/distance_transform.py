"""Band-limited Euclidean distance transforms on voxel grids (the ESDF's unsigned part).

Both functions take points ``[N, 3]`` (world, metres), the grid's minimum corner
``origin [3]``, ``shape (nx, ny, nz)``, ``voxel_size`` and ``band`` (metres), and return
``(dist [nx, ny, nz] float32 metres, in_band [nx, ny, nz] bool, box)``: ``dist`` is
exact where below ``band`` (``in_band``), else ``band``; ``box = (lo, hi)`` voxel index
bounds that contain every ``in_band`` voxel. Points outside the grid are ignored.

- :func:`edt_band` (CPU default): exact distance from each voxel centre to the nearest
  *occupied voxel centre* (what ``scipy.ndimage.distance_transform_edt`` computes),
  by three separable 1-D passes of a windowed min-plus with ``s^2`` (Felzenszwalb's
  decomposition, truncated at ``R = floor(band / voxel)`` per axis, which is exact for
  every squared distance ``<= R^2``), on small integers (uint8 while ``R <= 11``).
  Versus the sensed surface the error is below ``sqrt(3)/2`` voxel (each occupied centre
  lies within that of a surface point in its voxel, and vice versa).
- :func:`splat_band` (CUDA default): exact distance to *sub-voxel sites* (the mean of
  the points in each occupied voxel): every site min-scatters its distance to the voxel
  centres in a ball of radius ``band / voxel + sqrt(3)/2``. ``O(sites * band^3)``
  work, which a GPU does in parallel; on one CPU core it is slower than ``edt_band``.
"""

from __future__ import annotations

import functools
import math

import torch

from nudge._consts import build_constants

__all__ = ["edt_band", "splat_band", "voxelize"]


def voxelize(points: torch.Tensor, origin: torch.Tensor, shape: tuple[int, int, int], voxel_size: float):
    """Points -> ``(flat index [N] int64, u [N, 3] float32 voxel coordinates, ijk [N, 3]
    int64 voxel indices (clamped >= 0), keep [N] bool in-grid mask)``.

    Rows outside the grid (or NaN) get the index ``nx * ny * nz`` (one past the end), so
    callers scatter them into a spare slot instead of compacting.
    """
    dev = points.device
    u = (points.to(torch.float32) - origin.to(dev, torch.float32)) * (1.0 / voxel_size)
    n = torch.tensor(shape, device=dev, dtype=torch.float32)
    keep = ((u >= 0) & (u < n)).all(-1)
    ijk = u.nan_to_num(0.0).clamp_(min=0).to(torch.int64)  # u >= 0 where kept: truncation is floor
    nx, ny, nz = shape
    flat = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
    return torch.where(keep, flat, nx * ny * nz), u, ijk, keep


def _window_min(g: torch.Tensor, dim: int, R: int, tmp: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """``out = min_{|s| <= R} g[.. + s ..] + s^2`` along ``dim`` (``g`` padded by R there)."""
    n = g.shape[dim] - 2 * R
    out.copy_(g.narrow(dim, R, n))
    for s in range(1, R + 1):
        torch.minimum(g.narrow(dim, R - s, n), g.narrow(dim, R + s, n), out=tmp)
        tmp += s * s
        torch.minimum(out, tmp, out=out)
    return out


def edt_band(points: torch.Tensor, origin: torch.Tensor, shape: tuple[int, int, int], voxel_size: float,
             band: float) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """Band-limited exact EDT to occupied voxel centres (module doc)."""
    dev = points.device
    Rb = band / voxel_size
    R = int(math.floor(Rb + 1e-9))
    cap = int(math.floor(Rb * Rb + 1e-9)) + 1  # squared distances >= cap are beyond the band
    if R < 1:
        raise ValueError(f"band {band} m must be at least one voxel ({voxel_size} m)")
    if 2 * cap > 32767:
        raise ValueError(f"band {band} m is {Rb:.0f} voxels; at most 127 voxels are supported")
    dt = torch.uint8 if 2 * cap <= 255 else torch.int16
    _, _, ijk, keep = voxelize(points, origin, shape, voxel_size)
    dist = torch.full(shape, band, dtype=torch.float32, device=dev)
    in_band = torch.zeros(shape, dtype=torch.bool, device=dev)
    if not bool(keep.any()):
        return dist, in_band, ((0, 0, 0), (0, 0, 0))
    # Work only on the sites' bounding box grown by R (the band cannot reach further).
    n = torch.tensor(shape, device=dev)
    lo = (torch.where(keep[:, None], ijk, n).amin(0) - R).clamp_(min=0)
    hi = torch.minimum(torch.where(keep[:, None], ijk, -1).amax(0) + R + 1, n)
    (x0, y0, z0), (x1, y1, z1) = lo.tolist(), hi.tolist()
    local = ijk - lo
    bx, by, bz = x1 - x0, y1 - y0, z1 - z0
    lflat = torch.where(keep, (local[:, 0] * by + local[:, 1]) * bz + local[:, 2], -1)
    d2 = _edt_box(lflat, (bx, by, bz), R, cap, dt)
    in_band[x0:x1, y0:y1, z0:z1] = d2 < cap
    dist[x0:x1, y0:y1, z0:z1] = d2.to(torch.float32).sqrt_().mul_(voxel_size).clamp_max_(band)
    return dist, in_band, ((x0, y0, z0), (x1, y1, z1))


def _edt_box(flat: torch.Tensor, shape: tuple[int, int, int], R: int, cap: int, dt: torch.dtype) -> torch.Tensor:
    """Windowed squared EDT ``[nx, ny, nz]`` of the sites at ``flat`` (-1 = none), capped at ``cap``."""
    dev = flat.device
    nx, ny, nz = shape
    # Pass 1 along x on the occupancy (0 at occupied centres, cap elsewhere), padded in x.
    gf = torch.full(((nx + 2 * R) * ny * nz + 1,), cap, dtype=dt, device=dev)  # + spare slot
    gf.index_fill_(0, torch.where(flat >= 0, flat + R * ny * nz, gf.numel() - 1), 0)
    g = gf[:-1].view(nx + 2 * R, ny, nz)
    a = torch.empty((nx, ny, nz), dtype=dt, device=dev)
    tmp = torch.empty_like(a)
    _window_min(g, 0, R, tmp, a)
    # Pass 2 along y.
    g = torch.full((nx, ny + 2 * R, nz), cap, dtype=dt, device=dev)
    g[:, R:R + ny] = a
    _window_min(g, 1, R, tmp, a)
    # Pass 3 along z: on a [nz, nx, ny] layout (the innermost axis is the slow one).
    gt = torch.full((nz + 2 * R, nx, ny), cap, dtype=dt, device=dev)
    gt[R:R + nz] = a.permute(2, 0, 1)
    at = torch.empty((nz, nx, ny), dtype=dt, device=dev)
    _window_min(gt, 0, R, torch.empty_like(at), at)
    return at.permute(1, 2, 0)


@functools.lru_cache(maxsize=16)
def _stencil(radius: float, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer offsets ``[K, 3]`` with ``|o| <= radius`` (voxels) and their float32 copy
    (cached per radius and device; built outside inference mode)."""
    def build() -> tuple[torch.Tensor, torch.Tensor]:
        R = int(math.ceil(radius))
        r = torch.arange(-R, R + 1)
        o = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        o = o[(o * o).sum(-1) <= radius * radius]
        return o.to(device), o.to(device, torch.float32)

    return build_constants(build)


def splat_band(points: torch.Tensor, origin: torch.Tensor, shape: tuple[int, int, int], voxel_size: float,
               band: float) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """Exact distance to sub-voxel sites within the band, by min-scatter (module doc)."""
    dev = points.device
    nx, ny, nz = shape
    vs = float(voxel_size)
    R = band / vs + math.sqrt(3.0) / 2
    Ri = int(math.ceil(R))
    px, py, pz = nx + 2 * Ri, ny + 2 * Ri, nz + 2 * Ri  # padded: stencil targets never wrap
    _, u, ijk, keep = voxelize(points, origin, shape, vs)
    pflat = ((ijk[:, 0] + Ri) * py + (ijk[:, 1] + Ri)) * pz + (ijk[:, 2] + Ri)
    pflat = torch.where(keep, pflat, px * py * pz)  # spare row
    acc = torch.zeros(px * py * pz + 1, 4, device=dev)
    acc.index_add_(0, pflat, torch.cat((u.nan_to_num(0.0), torch.ones_like(u[:, :1])), 1))
    occ = acc[:-1, 3].nonzero().squeeze(-1)
    if occ.numel() == 0:
        return (torch.full(shape, band, dtype=torch.float32, device=dev),
                torch.zeros(shape, dtype=torch.bool, device=dev), ((0, 0, 0), (0, 0, 0)))
    a = acc[occ]
    site = a[:, :3] / a[:, 3:]  # mean position of the voxel's points, voxel units
    cell = site.floor().clamp_(torch.zeros(3, device=dev), torch.tensor(shape, device=dev) - 1.0)
    delta = (cell + 0.5) - site  # voxel centre - site, [M, 3]
    off_i, off_f = _stencil(R, dev)
    off_flat = (off_i[:, 0] * py + off_i[:, 1]) * pz + off_i[:, 2]
    # |o + delta|^2 = |o|^2 + 2 o.delta + |delta|^2   ([M, K], voxel units squared)
    d2 = torch.addmm((off_f * off_f).sum(-1), delta, off_f.T, alpha=2.0)
    d2 += (delta * delta).sum(-1, keepdim=True)
    b2 = (band / vs) ** 2
    out = torch.full((px * py * pz,), b2, device=dev)
    out.scatter_reduce_(0, (occ[:, None] + off_flat).reshape(-1), d2.reshape(-1), "amin", include_self=True)
    d2g = out.view(px, py, pz)[Ri:Ri + nx, Ri:Ri + ny, Ri:Ri + nz]
    in_band = d2g < b2
    dist = d2g.clamp_min(0).sqrt().mul_(vs).clamp_max_(band)
    return dist.contiguous(), in_band.contiguous(), ((0, 0, 0), shape)
