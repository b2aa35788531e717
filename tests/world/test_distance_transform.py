"""The ESDF's distance transforms against brute force: each voxel's site is the sample
nearest its centre, ``splat_band`` is the exact distance to the sites, ``edt_band`` (the
feature transform) is never shorter than it and equal for most voxels, and both measure
to the sampled surface without the half-voxel bias of distances to voxel centres."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from nudge.world import Box, Union, VoxelESDF
from nudge.world.distance_transform import edt_band, splat_band, voxel_sites, voxelize

SHAPE, VS, BAND = (40, 30, 25), 0.02, 0.10
ORIGIN = torch.zeros(3, dtype=torch.float64)


def surface_points(n: int = 20000, seed: int = 0) -> torch.Tensor:
    """Samples of a 12 cm sphere and of a thin slab's top (world, metres, float32)."""
    g = torch.Generator().manual_seed(seed)
    th = torch.rand(n, generator=g) * 2 * torch.pi
    ph = torch.acos(2 * torch.rand(n, generator=g) - 1)
    s = torch.stack((0.4 + 0.12 * ph.sin() * th.cos(), 0.3 + 0.12 * ph.sin() * th.sin(), 0.25 + 0.12 * ph.cos()), -1)
    q = torch.rand(n, 3, generator=g) * torch.tensor([0.8, 0.6, 0.05]) + torch.tensor([0.0, 0.0, 0.02])
    return torch.cat((s, q)).float()


def brute_force_sites(P: torch.Tensor) -> np.ndarray:
    """Per occupied voxel, the point nearest its centre (metres), by an explicit loop over voxels."""
    u = (P.double() - ORIGIN) / VS
    ijk = u.floor().long()
    inside = ((ijk >= 0) & (ijk < torch.tensor(SHAPE))).all(-1)
    best: dict[tuple, tuple[float, int]] = {}
    r2 = ((u - ijk - 0.5) ** 2).sum(-1)
    for i in inside.nonzero().squeeze(-1).tolist():
        key = tuple(ijk[i].tolist())
        if key not in best or r2[i] < best[key][0]:
            best[key] = (float(r2[i]), i)
    return P[[i for _, i in best.values()]].double().numpy()


def centres() -> np.ndarray:
    ax = [(np.arange(n) + 0.5) * VS for n in SHAPE]
    return np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)


@pytest.fixture(scope="module")
def case():
    P = surface_points()
    sites = brute_force_sites(P)
    d, _ = cKDTree(sites).query(centres())
    return P, sites, torch.tensor(np.minimum(d, BAND).reshape(SHAPE))


def test_each_voxel_keeps_the_sample_nearest_its_centre(case):
    P, sites, _ = case
    flat, u, ijk, _ = voxelize(P, ORIGIN, SHAPE, VS)
    n = int(np.prod(SHAPE))
    site_of = voxel_sites(flat, u, ijk, n)
    got = P[site_of[:n][site_of[:n] < P.shape[0]]].double().numpy()
    assert got.shape == sites.shape
    assert np.allclose(np.sort(got, 0), np.sort(sites, 0))
    assert int(site_of[n]) == P.shape[0]  # the spare slot has no site


def test_splat_is_the_exact_distance_to_the_sites(case):
    P, _, exact = case
    d, in_band, _ = splat_band(P, ORIGIN, SHAPE, VS, BAND)
    assert float((d.double() - exact).abs().max()) < 1e-6
    assert torch.equal(in_band, exact < BAND - 1e-7) or float((in_band != (exact < BAND)).double().mean()) < 1e-4


def test_feature_transform_is_never_shorter_and_mostly_exact(case):
    P, _, exact = case
    d, in_band, (lo, hi) = edt_band(P, ORIGIN, SHAPE, VS, BAND)
    err = d.double() - exact
    assert float(err.min()) > -1e-6  # every value is a distance to a real site
    band = exact < BAND
    e = err[band]
    assert int(band.sum()) > 10000
    assert float((e < 1e-4).double().mean()) >= 0.8  # equal to the exact transform for most voxels
    assert float(e.mean()) < 0.3e-3 and float(e.max()) < 0.6 * VS
    assert bool(in_band[band].double().mean() > 0.99) and not bool(in_band[exact >= BAND].any())
    assert all(0 <= a <= b <= n for a, b, n in zip(lo, hi, SHAPE))


@pytest.mark.parametrize("method", ["edt", "splat"])
def test_unbiased_against_analytic_boxes(method):
    # Three boxes, their surfaces sampled every 4 mm; free-space voxel centres 1-8 cm away.
    boxes = [((0.4, 0.0, 0.3), (0.05, 0.08, 0.06)), ((0.6, 0.25, 0.25), (0.1, 0.04, 0.1)),
             ((0.3, -0.3, 0.4), (0.07, 0.07, 0.03))]
    pts = []
    for c, h in boxes:
        for ax in range(3):
            o = [a for a in range(3) if a != ax]
            g = [torch.arange(-h[i], h[i] + 1e-9, 0.004) for i in o]
            U, V = torch.meshgrid(*g, indexing="ij")
            for s in (-1.0, 1.0):
                p = torch.zeros(U.numel(), 3, dtype=torch.float64)
                p[:, ax], p[:, o[0]], p[:, o[1]] = s * h[ax], U.reshape(-1), V.reshape(-1)
                pts.append(p + torch.tensor(c))
    origin = (0.1, -0.5, 0.0)
    e = VoxelESDF.from_points(torch.cat(pts).float(), origin, (40, 50, 35), voxel_size=VS, band=0.1, method=method)
    truth = Union([Box(center=c, half_extents=h) for c, h in boxes])
    X = e.centers().reshape(-1, 3)
    true = truth.distance(X)[0]
    sel = (true > 0.01) & (true < 0.08)
    err = e.values.reshape(-1).double()[sel] - true[sel]
    old = VoxelESDF.from_points(torch.cat(pts).float(), origin, (40, 50, 35), voxel_size=VS, band=0.1, margin=0.01)
    assert abs(float(err.mean())) < 0.002  # the old half-voxel rule was 1 cm short on average
    assert float((err.abs() < VS).double().mean()) >= 0.995
    assert float((old.values.reshape(-1).double()[sel] - true[sel]).mean()) < -0.008


@pytest.mark.parametrize("fn", [edt_band, splat_band])
@pytest.mark.parametrize("vs, band", [(0.02, 0.10), (0.03, 0.10), (0.02, 0.06)])
def test_beyond_the_band_is_exactly_band(fn, vs, band):
    # splat once filled them with float32(sqrt(b2) * vs), one ulp below band: a rebuild and a
    # kept region then differed, and every far voxel looked like a band voxel.
    d, in_band, _ = fn(torch.tensor([[0.21, 0.19, 0.2]]), ORIGIN, (20, 20, 20), vs, band)
    far = d[~in_band]
    assert far.numel() > 0 and bool((far == torch.tensor(band, dtype=torch.float32)).all())
    assert bool((d[in_band] < band).all())


def test_float64_points_far_from_the_world_origin_keep_their_position():
    origin = torch.tensor([1e5, 0.0, 0.0], dtype=torch.float64)
    p = origin + torch.tensor([[0.2113, 0.1871, 0.2049]], dtype=torch.float64)
    d, _, _ = splat_band(p, origin, (20, 20, 20), VS, BAND)
    c = origin + (torch.tensor([10, 10, 10], dtype=torch.float64) + 0.5) * VS
    assert abs(float(d[10, 10, 10]) - float((c - p).norm())) < 1e-5
