"""Band-limited Euclidean distance transforms on voxel grids, measured to the sensed surface.

Both functions take points ``[N, 3]`` (world, metres: samples of the obstacle surfaces),
the grid's minimum corner ``origin [3]``, ``shape (nx, ny, nz)``, ``voxel_size`` and
``band`` (metres), and return ``(dist [nx, ny, nz] float32 metres, in_band [nx, ny, nz]
bool, box)``: ``dist`` is the distance from each voxel centre to the nearest *site* where
below ``band`` (``in_band``), else ``band``; ``box = (lo, hi)`` voxel index bounds that
contain every ``in_band`` voxel. Points outside the grid (and NaN rows) are ignored.

``region = (lo, hi)`` (voxel index bounds, optional) restricts the work to that box: only
the points inside it count and only its voxels are computed (``band`` elsewhere). A voxel
whose value depends only on sites within ``reach(band / voxel_size)`` voxels along each axis
then holds exactly the value of the whole-grid transform wherever it lies at least
:func:`reach` voxels inside the region (same inputs, same arithmetic): the incremental
update (:mod:`nudge.world.incremental`) rests on it.

Sites: each occupied voxel keeps one surface sample, the input point nearest to its
centre (:func:`voxel_sites`; ties go to the earlier point). The sites are real samples
of the surface, so the distance is measured to the surface, not to voxel centres: with
samples denser than a voxel it is within a few millimetres of the true distance to a
sampled surface (``benchmarks/bench_esdf.py`` measures it), slightly long (never short)
by the gap between the nearest site and the true foot point.

- :func:`edt_band` (CPU default): a *feature transform*. Three separable 1-D passes of a
  windowed min-plus (Felzenszwalb's decomposition, truncated at the band) find for each
  voxel the nearest occupied voxel *centre*, carrying that voxel's offset packed into the
  low bits of the same integer (``key = d^2 * 2^(2b) + offset codes``: one ``minimum``
  updates distance and feature together; ties resolve to the smallest key). The distance
  is then measured to that voxel's site and to the sites of the 6 face neighbours'
  features (one propagation step, as in jump flooding), the smallest kept. Versus the
  exact distance to the sites (:func:`splat_band`) this is never shorter; typically most
  band voxels are equal to it (within 0.1 mm) and the mean excess is a fraction of a
  millimetre, but where two sites compete it can be up to about one voxel longer (tests).
- :func:`splat_band` (CUDA default): the exact distance to the sites: every site
  min-scatters its distance to the voxel centres in a ball of radius
  ``band / voxel + sqrt(3)/2``. ``O(sites * band^3)`` work, which a GPU does in parallel;
  on one CPU core it is slower than ``edt_band``.
"""

from __future__ import annotations

import functools
import math

import torch

from nudge._consts import build_constants

__all__ = ["edt_band", "reach", "splat_band", "voxel_sites", "voxelize"]


def reach(band_voxels: float) -> int:
    """How many voxels along an axis a site's influence reaches (both transforms): the
    window ``floor(band + sqrt(3)/2)`` (a site lies within ``sqrt(3)/2`` of its voxel's
    centre) plus one for the face-neighbour step of :func:`edt_band`."""
    return int(math.floor(band_voxels + math.sqrt(3.0) / 2 + 1e-9)) + 1


def _restrict(keep: torch.Tensor, ijk: torch.Tensor, region) -> torch.Tensor:
    """``keep`` and'ed with "voxel index inside ``region = (lo, hi)``" (None: unchanged)."""
    if region is None:
        return keep
    lo = torch.tensor(region[0], device=ijk.device)
    hi = torch.tensor(region[1], device=ijk.device)
    return keep & ((ijk >= lo) & (ijk < hi)).all(-1)

_NO_SITE = 2**62  # key of a voxel without a site


def voxelize(points: torch.Tensor, origin: torch.Tensor, shape: tuple[int, int, int], voxel_size: float):
    """Points -> ``(flat index [N] int64, u [N, 3] float32 voxel coordinates, ijk [N, 3]
    int64 voxel indices (clamped >= 0), keep [N] bool in-grid mask)``.

    Rows outside the grid (or NaN) get the index ``nx * ny * nz`` (one past the end), so
    callers scatter them into a spare slot instead of compacting.
    """
    dev = points.device
    # In the points' own precision, then float32 (float64 points far from the world origin
    # keep their sub-millimetre position within the grid).
    u = ((points - origin.to(dev, points.dtype)) * (1.0 / voxel_size)).to(torch.float32)
    n = torch.tensor(shape, device=dev, dtype=torch.float32)
    keep = ((u >= 0) & (u < n)).all(-1)
    ijk = u.nan_to_num(0.0).clamp_(min=0).to(torch.int64)  # u >= 0 where kept: truncation is floor
    nx, ny, nz = shape
    flat = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
    return torch.where(keep, flat, nx * ny * nz), u, ijk, keep


def voxel_sites(flat: torch.Tensor, u: torch.Tensor, ijk: torch.Tensor, n: int) -> torch.Tensor:
    """Each voxel's site: ``[n + 1]`` int64, the index of the point (rows of ``u``) nearest
    to the voxel's centre, or ``N`` (one past the last point) for a voxel without points
    (row ``n``: the spare slot of out-of-grid rows, always ``N``).

    ``flat [N]`` voxel of each point (``n`` = none), ``u [N, 3]`` voxel coordinates,
    ``ijk [N, 3]`` voxel indices. Ties in distance go to the earlier point.
    """
    N = flat.shape[0]
    r = u.nan_to_num(0.0) - ijk.to(u.dtype) - 0.5
    d2 = (r * r).sum(-1)  # <= 3/4 (voxel units) inside a voxel
    key = (d2 * 2**20).to(torch.int64).mul_(2**33).add_(torch.arange(N, device=flat.device))
    best = torch.full((n + 1,), _NO_SITE, dtype=torch.int64, device=flat.device)
    best.scatter_reduce_(0, flat, key, "amin")
    best[n] = _NO_SITE
    return torch.where(best < _NO_SITE, best & (2**33 - 1), N)


def _window_min_key(g: torch.Tensor, dim: int, R: int, d_step: int, c_step: int, tmp: torch.Tensor,
                    out: torch.Tensor) -> torch.Tensor:
    """``out[i] = min_{|s| <= R} g[i + s] + s^2 * d_step + s * c_step`` along ``dim`` (``g``
    padded by R there; modified): the squared distance and the offset code move in one key.

    The code term is made symmetric by biasing: with ``h[j] = g[j] + j * c_step``,
    ``g[i + s] + s * c_step = h[i + s] - i * c_step``, and ``- i * c_step`` is common to every
    candidate of ``i``; so the two shifts ``+-s`` share one ``minimum`` and one add, and
    the bias is taken off at the end (the caller picks a dtype that holds the biased keys)."""
    n = g.shape[dim] - 2 * R
    if c_step:
        shape = [1] * g.ndim
        shape[dim] = -1
        ramp = torch.arange(g.shape[dim], device=g.device, dtype=g.dtype).view(shape) * c_step
        g += ramp
    out.copy_(g.narrow(dim, R, n))
    for s in range(1, R + 1):
        torch.minimum(g.narrow(dim, R - s, n), g.narrow(dim, R + s, n), out=tmp)
        tmp += s * s * d_step
        torch.minimum(out, tmp, out=out)
    if c_step:
        out -= ramp.narrow(dim, R, n)
    return out


def _nearest_centres(occ: torch.Tensor, R: int, cap: int) -> tuple[tuple, torch.Tensor, torch.Tensor]:
    """The voxels of ``occ [bx, by, bz]`` (bool) with an occupied centre at squared distance
    ``< cap`` (voxel units), and the offset to their nearest one: ``((cx, cy, cz) [V]
    int32 each, cand [V] their flat indices in the box, off [V, 3] int32)``.

    Keys ``d^2 << 2b | (ox + R) << b | (oy + R)``: pass 1 (x) and 2 (y) move the code of
    their axis with the distance, pass 3 (z) only the distance; ``oz`` is recovered from
    ``oz^2 = d^2 - ox^2 - oy^2`` and the occupancy (``+|oz|`` where occupied, else ``-|oz|``).
    Ties between equally near centres go to the smaller key (fixed, so equal inputs give
    equal outputs).
    """
    bx, by, bz = occ.shape
    dev = occ.device
    b = max(1, (2 * R).bit_length())
    d_step = 1 << (2 * b)
    # Largest biased key: a candidate (cap + R^2) d_step + codes, plus the ramp of pass 1.
    top = (cap + R * R + 1) * d_step + (max(bx, by) + 2 * R + 1) * (1 << b)
    dt = torch.int16 if top < 2**15 else torch.int32
    base = (R << b) | R  # offset (0, 0)
    empty = cap * d_step + base
    g = torch.full((bx + 2 * R, by, bz), empty, dtype=dt, device=dev)
    g[R:R + bx].masked_fill_(occ, base)
    a = torch.empty((bx, by, bz), dtype=dt, device=dev)
    tmp = torch.empty_like(a)
    _window_min_key(g, 0, R, d_step, 1 << b, tmp, a)
    g = torch.full((bx, by + 2 * R, bz), empty, dtype=dt, device=dev)
    g[:, R:R + by] = a
    _window_min_key(g, 1, R, d_step, 1, tmp, a)
    gt = torch.full((bz + 2 * R, bx, by), empty, dtype=dt, device=dev)  # z on the slow axis
    gt[R:R + bz] = a.permute(2, 0, 1)
    at = torch.empty((bz, bx, by), dtype=dt, device=dev)
    _window_min_key(gt, 0, R, d_step, 0, torch.empty_like(at), at)
    key = at.permute(1, 2, 0)
    ijk = (key < cap * d_step).nonzero()  # [V, 3] voxels with an occupied centre in the band
    k = key[ijk[:, 0], ijk[:, 1], ijk[:, 2]].to(torch.int32)
    m = (1 << b) - 1
    ox, oy = ((k >> b) & m) - R, (k & m) - R
    oz = ((k >> (2 * b)) - ox * ox - oy * oy).to(torch.float32).sqrt_().round_().to(torch.int32)
    cx, cy, cz = ijk.to(torch.int32).unbind(1)
    cand = (cx * by + cy) * bz + cz
    hi = cz + oz < bz
    up = hi & occ.reshape(-1)[torch.where(hi, cand + ox * (by * bz) + oy * bz + oz, 0)]
    return (cx, cy, cz), cand, torch.stack((ox, oy, torch.where(up, oz, -oz)), -1)


def edt_band(points: torch.Tensor, origin: torch.Tensor, shape: tuple[int, int, int], voxel_size: float,
             band: float, region=None) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """Band-limited distance to the sites by a feature transform (module doc)."""
    dev = points.device
    Rb = band / voxel_size
    if Rb < 1 - 1e-9:
        raise ValueError(f"band {band} m must be at least one voxel ({voxel_size} m)")
    # A site lies within sqrt(3)/2 voxel of its voxel's centre: every voxel whose nearest
    # site is in the band has an occupied centre within Rb + sqrt(3)/2.
    Rc = Rb + math.sqrt(3.0) / 2
    R = int(math.floor(Rc + 1e-9))
    if R > 127:
        raise ValueError(f"band {band} m is {Rb:.0f} voxels; at most 126 voxels are supported")
    cap = int(math.floor(Rc * Rc + 1e-9)) + 1
    flat, u, ijk, keep = voxelize(points, origin, shape, voxel_size)
    keep = _restrict(keep, ijk, region)
    dist = torch.full(shape, band, dtype=torch.float32, device=dev)
    in_band = torch.zeros(shape, dtype=torch.bool, device=dev)
    if not bool(keep.any()):
        return dist, in_band, ((0, 0, 0), (0, 0, 0))
    # Work only on the sites' bounding box grown by R (the band cannot reach further).
    floor = torch.tensor((0, 0, 0) if region is None else region[0], device=dev)
    ceil = torch.tensor(shape if region is None else region[1], device=dev)
    lo = torch.maximum(torch.where(keep[:, None], ijk, ceil).amin(0) - R, floor)
    hi = torch.minimum(torch.where(keep[:, None], ijk, -1).amax(0) + R + 1, ceil)
    (x0, y0, z0), (x1, y1, z1) = lo.tolist(), hi.tolist()
    bx, by, bz = x1 - x0, y1 - y0, z1 - z0
    nb = bx * by * bz
    local = ijk - lo
    lflat = torch.where(keep, (local[:, 0] * by + local[:, 1]) * bz + local[:, 2], nb)
    site_of = voxel_sites(lflat, u, ijk, nb)  # [nb + 1] point index, N = none
    (cx, cy, cz), cand, off = _nearest_centres((site_of[:nb] < u.shape[0]).view(bx, by, bz), R, cap)
    # Site coordinates (voxel units, global) on the box padded by one voxel of "no site"
    # (+inf), component-major: the feature's neighbours need no bounds test.
    sxyz = torch.cat((u.T, torch.full((3, 1), float("inf"), device=dev)), 1)  # column N: none
    pad = torch.full((3, bx + 2, by + 2, bz + 2), float("inf"), device=dev)
    pad[:, 1:-1, 1:-1, 1:-1] = sxyz.index_select(1, site_of[:nb]).view(3, bx, by, bz)
    sx, sy, sz = pad.view(3, -1).unbind(0)
    qy, qz = by + 2, bz + 2
    fp = ((cx + off[:, 0] + 1) * qy + (cy + off[:, 1] + 1)) * qz + (cz + off[:, 2] + 1)  # feature, padded flat
    px, py, pz = ((c + o).to(torch.float32).add_(0.5) for c, o in ((cx, x0), (cy, y0), (cz, z0)))

    def d2_to(f: torch.Tensor) -> torch.Tensor:
        d = (px - sx.index_select(0, f)).square_()
        d += (py - sy.index_select(0, f)).square_()
        return d.add_((pz - sz.index_select(0, f)).square_())

    d2 = d2_to(fp)
    # One propagation step: the features of the 6 face neighbours (padding: "no site").
    # Neighbouring voxels then agree on their sites more often than with the neighbours of
    # each one's own feature, which keeps the interpolated gradient smooth.
    cp = ((cx + 1) * qy + (cy + 1)) * qz + (cz + 1)
    feat = torch.full((sx.shape[0],), sx.shape[0] - 1, dtype=fp.dtype, device=dev)  # last: a padding cell
    feat[cp] = fp
    for step in (qy * qz, qz, 1):
        torch.minimum(d2, d2_to(feat.index_select(0, cp + step)), out=d2)
        torch.minimum(d2, d2_to(feat.index_select(0, cp - step)), out=d2)
    bflat = torch.full((nb,), band, dtype=torch.float32, device=dev)
    bflat[cand] = d2.sqrt_().mul_(voxel_size).clamp_max_(band)
    dist[x0:x1, y0:y1, z0:z1] = bflat.view(bx, by, bz)
    in_band[x0:x1, y0:y1, z0:z1] = (bflat < band).view(bx, by, bz)
    return dist, in_band, ((x0, y0, z0), (x1, y1, z1))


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
               band: float, region=None) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """Exact distance to the sites within the band, by min-scatter (module doc)."""
    dev = points.device
    nx, ny, nz = shape
    vs = float(voxel_size)
    R = band / vs + math.sqrt(3.0) / 2
    Ri = int(math.ceil(R))
    px, py, pz = nx + 2 * Ri, ny + 2 * Ri, nz + 2 * Ri  # padded: stencil targets never wrap
    flat, u, ijk, keep = voxelize(points, origin, shape, vs)
    if region is not None:
        flat = torch.where(_restrict(keep, ijk, region), flat, nx * ny * nz)
    site_of = voxel_sites(flat, u, ijk, nx * ny * nz)
    occ = (site_of[:-1] < u.shape[0]).nonzero().squeeze(-1)
    if occ.numel() == 0:
        return (torch.full(shape, band, dtype=torch.float32, device=dev),
                torch.zeros(shape, dtype=torch.bool, device=dev), ((0, 0, 0), (0, 0, 0)))
    site = u[site_of[occ]]  # voxel units
    cell = torch.stack((occ // (ny * nz), (occ // nz) % ny, occ % nz), -1)
    delta = (cell.to(torch.float32) + 0.5) - site  # voxel centre - site, [M, 3]
    pocc = ((cell[:, 0] + Ri) * py + (cell[:, 1] + Ri)) * pz + (cell[:, 2] + Ri)
    off_i, off_f = _stencil(R, dev)
    off_flat = (off_i[:, 0] * py + off_i[:, 1]) * pz + off_i[:, 2]
    # |o + delta|^2 = |o|^2 + 2 o.delta + |delta|^2   ([M, K], voxel units squared)
    d2 = torch.addmm((off_f * off_f).sum(-1), delta, off_f.T, alpha=2.0)
    d2 += (delta * delta).sum(-1, keepdim=True)
    b2 = (band / vs) ** 2
    out = torch.full((px * py * pz,), b2, device=dev)
    out.scatter_reduce_(0, (pocc[:, None] + off_flat).reshape(-1), d2.reshape(-1), "amin", include_self=True)
    d2g = out.view(px, py, pz)[Ri:Ri + nx, Ri:Ri + ny, Ri:Ri + nz]
    dist = d2g.clamp_min(0).sqrt().mul_(vs)
    in_band = (d2g < b2) & (dist < band)  # agrees with the returned value, as edt_band's does
    dist.masked_fill_(~in_band, band)  # exactly band beyond it (not its float rounding)
    if region is not None:  # only the region's voxels are computed
        (x0, y0, z0), (x1, y1, z1) = region
        out_d = torch.full(shape, band, dtype=torch.float32, device=dev)
        out_b = torch.zeros(shape, dtype=torch.bool, device=dev)
        out_d[x0:x1, y0:y1, z0:z1] = dist[x0:x1, y0:y1, z0:z1]
        out_b[x0:x1, y0:y1, z0:z1] = in_band[x0:x1, y0:y1, z0:z1]
        return out_d, out_b, tuple(region)
    return dist.contiguous(), in_band.contiguous(), ((0, 0, 0), shape)
