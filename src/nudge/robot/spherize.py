"""Fit collision spheres to a mesh and score any sphere set against a mesh.

Units are metres. A mesh is given in its own file frame; an optional 4x4
``T_link_mesh`` (the URDF ``<collision><origin>`` of the link) maps it into the link
frame, and every sphere centre and report is expressed in that link frame.

Algorithm of :func:`fit_spheres` (deterministic for a given ``seed``):

1. *Solid.* Inside tests and distances use the mesh itself when it is watertight,
   otherwise its convex hull (stated in the report as ``solid``).
2. *Samples.* ``n_surface`` area-weighted surface samples of the mesh (the set to cover).
3. *Candidates.* Medial-axis points by the shrinking-ball method (Ma et al. 2012) from
   samples of the solid's surface, plus points part-way between each such surface point
   and its medial point (smaller spheres for edges and corners). A candidate centre
   ``c`` at depth ``d(c)`` (distance to the solid's surface) gets radius
   ``d(c) + inflation``; by the triangle inequality no point of that sphere lies more
   than ``inflation`` outside the solid, so ``max_protrusion <= inflation`` holds by
   construction (up to sampling error in the report).
4. *Greedy set cover* of the surface samples (a sample is covered when it lies within
   ``coverage_tol`` of a sphere) until the ``coverage`` target or ``max_spheres``.
5. *Refinement.* Alternating 1-swap local search (replace a sphere by the candidate that
   covers more) and pruning (drop spheres not needed to meet the target), until stable;
   then ``refine_rounds`` times: new candidates jittered around the chosen centres
   (Gaussian, sigma = 0.3 r, radius again depth + inflation) and the same search.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import trimesh

from .fit_config import FitConfig
from .spheres import CollisionSphere

__all__ = [
    "FitConfig", "SphereFitReport", "SphereFit", "load_mesh", "fit_spheres",
    "evaluate_spheres", "summarize_reports", "prepare_mesh", "spheres_by_link",
]


@dataclass(frozen=True)
class SphereFitReport:
    """How well a sphere set approximates one mesh (all lengths in metres, link frame).

    Attributes:
        link: link (or label) the spheres belong to.
        n_spheres: number of spheres scored.
        coverage: fraction of area-weighted surface samples within ``coverage_tol`` of a sphere.
        coverage_tol: the tolerance used for ``coverage``.
        max_gap: largest distance from a surface sample to the union of spheres (0 if all inside).
        over_inflation: Monte Carlo fraction of the union-of-spheres volume outside the solid.
        max_protrusion: largest distance any sphere surface point lies outside the solid.
        volume_coverage: Monte Carlo fraction of the solid's volume inside the union.
        solid: ``"mesh"`` or ``"convex hull (mesh not watertight)"``: what inside tests used.
        surface_area, solid_volume, union_volume: m^2, m^3, m^3 (weights for totals).
        n_surface, n_volume: sample counts used.
    """

    link: str
    n_spheres: int
    coverage: float
    coverage_tol: float
    max_gap: float
    over_inflation: float
    max_protrusion: float
    volume_coverage: float
    solid: str
    surface_area: float
    solid_volume: float
    union_volume: float
    n_surface: int
    n_volume: int

    def as_dict(self) -> dict:
        """Plain ``dict`` of the fields."""
        return asdict(self)


@dataclass(frozen=True)
class SphereFit:
    """Result of :func:`fit_spheres`: spheres in the link frame and their report."""

    spheres: tuple[CollisionSphere, ...]
    report: SphereFitReport


# ----------------------------------------------------------------------------- meshes

def load_mesh(path: str | Path, transform: np.ndarray | None = None) -> trimesh.Trimesh:
    """Load any file trimesh reads as one triangle mesh, in the link frame.

    Vertices that coincide are merged even when their normals or texture coordinates
    differ (OBJ exports such as pybullet's duplicate them, which would otherwise make a
    closed mesh look open). ``transform`` is ``T_link_mesh`` [4, 4].
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    mesh = trimesh.load(path, force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles found")
    return prepare_mesh(mesh, transform)


def prepare_mesh(mesh: trimesh.Trimesh, transform: np.ndarray | None = None) -> trimesh.Trimesh:
    """A cleaned copy of ``mesh`` (merged vertices), moved by ``transform`` [4, 4] if given."""
    mesh = mesh.copy()
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    if transform is not None:
        T = np.asarray(transform, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"transform must be a finite 4x4 matrix, got shape {T.shape}")
        mesh.apply_transform(T)
    if not mesh.area > 0 or not np.isfinite(mesh.vertices).all():
        raise ValueError(f"mesh must have finite vertices and positive area, got area {mesh.area!r}")
    return mesh


def _solid(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, str]:
    if mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0:
        return mesh, "mesh"
    return mesh.convex_hull, "convex hull (mesh not watertight)"


def _sample_surface(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator):
    """``n`` area-weighted surface points [n, 3] and their outward face normals [n, 3]."""
    area = mesh.area_faces
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = mesh.triangles[face]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return pts, mesh.face_normals[face]


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _gap(points: np.ndarray, centers: np.ndarray, radii: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """min_j(|p - c_j| - r_j) for each point [N] (<= 0 inside the union)."""
    if len(centers) == 0:
        return np.full(len(points), np.inf)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        d = np.linalg.norm(points[s:s + chunk, None, :] - centers[None], axis=-1) - radii[None]
        out[s:s + chunk] = d.min(axis=1)
    return out


# ----------------------------------------------------------------------------- scoring

def evaluate_spheres(
    mesh: trimesh.Trimesh | str | Path,
    spheres: Sequence[CollisionSphere] | tuple[np.ndarray, np.ndarray],
    *,
    link: str = "",
    transform: np.ndarray | None = None,
    coverage_tol: float = 0.002,
    n_surface: int = 4000,
    n_volume: int = 40000,
    n_directions: int = 256,
    seed: int = 0,
) -> SphereFitReport:
    """Score any sphere set against a mesh (both in the link frame, metres).

    Args:
        mesh: a ``trimesh.Trimesh`` (used as given) or a path for :func:`load_mesh`.
        spheres: ``CollisionSphere`` objects (all are used, whatever their ``link``) or a pair
            ``(centers [K, 3], radii [K])``.
        link: label for the report.
        transform: ``T_link_mesh`` [4, 4] applied when ``mesh`` is a path.
        coverage_tol: distance (m) within which a surface sample counts as covered.
        n_surface, n_volume: surface and Monte Carlo volume samples.
        n_directions: points per sphere surface for ``max_protrusion``.
        seed: seed of the samples.
    """
    if isinstance(mesh, (str, Path)):
        mesh = load_mesh(mesh, transform)
    if isinstance(spheres, tuple) and len(spheres) == 2 and isinstance(spheres[0], np.ndarray):
        centers, radii = (np.asarray(a, dtype=float) for a in spheres)
    else:
        spheres = list(spheres)
        centers = np.array([s.center for s in spheres], dtype=float).reshape(-1, 3)
        radii = np.array([s.radius for s in spheres], dtype=float)
    if centers.shape != (len(radii), 3):
        raise ValueError(f"centers must have shape [K, 3] matching radii [K], got {centers.shape}, {radii.shape}")
    rng = np.random.default_rng(seed)
    solid, kind = _solid(mesh)
    pts, _ = _sample_surface(mesh, n_surface, rng)
    gap = _gap(pts, centers, radii)
    coverage = float(np.mean(gap <= coverage_tol))
    max_gap = float(max(0.0, gap.max())) if len(radii) else float("inf")

    lo, hi = solid.bounds[0].copy(), solid.bounds[1].copy()
    if len(radii):
        lo = np.minimum(lo, (centers - radii[:, None]).min(0))
        hi = np.maximum(hi, (centers + radii[:, None]).max(0))
    box = rng.uniform(lo, hi, size=(n_volume, 3))
    box_volume = float(np.prod(hi - lo))
    inside = solid.contains(box)
    in_union = _gap(box, centers, radii) <= 0.0
    n_union = int(in_union.sum())
    over = float((in_union & ~inside).sum() / n_union) if n_union else 0.0
    vol_cov = float((in_union & inside).sum() / max(int(inside.sum()), 1))

    protrusion = 0.0
    if len(radii):
        dirs = _fibonacci_sphere(n_directions)
        surf = (centers[:, None, :] + radii[:, None, None] * dirs[None]).reshape(-1, 3)
        sd = trimesh.proximity.signed_distance(solid, surf)  # > 0 inside (trimesh convention)
        protrusion = float(max(0.0, -sd.min()))
    return SphereFitReport(
        link=link, n_spheres=len(radii), coverage=coverage, coverage_tol=coverage_tol,
        max_gap=max_gap, over_inflation=over, max_protrusion=protrusion,
        volume_coverage=vol_cov, solid=kind, surface_area=float(mesh.area),
        solid_volume=float(solid.volume), union_volume=box_volume * n_union / n_volume,
        n_surface=n_surface, n_volume=n_volume,
    )


def summarize_reports(reports: Iterable[SphereFitReport], link: str = "total") -> SphereFitReport:
    """One report for several links: counts summed, coverage weighted by surface area,
    over-inflation by union volume, volume coverage by solid volume; maxima of maxima."""
    reps = list(reports)
    if not reps:
        raise ValueError("summarize_reports needs at least one report")
    area = np.array([r.surface_area for r in reps])
    uvol = np.array([r.union_volume for r in reps])
    svol = np.array([r.solid_volume for r in reps])

    def wmean(attr: str, w: np.ndarray) -> float:
        return float(np.dot([getattr(r, attr) for r in reps], w) / max(w.sum(), 1e-300))

    kinds = {r.solid for r in reps}
    return SphereFitReport(
        link=link, n_spheres=sum(r.n_spheres for r in reps), coverage=wmean("coverage", area),
        coverage_tol=max(r.coverage_tol for r in reps), max_gap=max(r.max_gap for r in reps),
        over_inflation=wmean("over_inflation", uvol),
        max_protrusion=max(r.max_protrusion for r in reps),
        volume_coverage=wmean("volume_coverage", svol),
        solid=kinds.pop() if len(kinds) == 1 else "mixed", surface_area=float(area.sum()),
        solid_volume=float(svol.sum()), union_volume=float(uvol.sum()),
        n_surface=sum(r.n_surface for r in reps), n_volume=sum(r.n_volume for r in reps),
    )


# ----------------------------------------------------------------------------- fitting

def _medial_points(solid: trimesh.Trimesh, p: np.ndarray, n: np.ndarray, iters: int = 12) -> np.ndarray:
    """Shrinking-ball medial radius [N] for surface points ``p`` with outward normals ``n``.

    The ball tangent at ``p`` with centre ``p - r n`` is shrunk to pass through the
    nearest other surface point ``q``: ``r' = |p - q|^2 / (2 (p - q) . n)``.
    """
    # Start from half the thickness along the inward normal (an upper bound of the medial
    # radius, and it keeps the closest-point queries local, hence fast).
    r = np.full(len(p), 0.5 * float(np.linalg.norm(solid.extents)))
    eps = 1e-7 * float(solid.scale)
    loc, ray, _ = solid.ray.intersects_location(p - eps * n, -n, multiple_hits=False)
    if len(ray):
        r[ray] = np.minimum(r[ray], 0.5 * (np.linalg.norm(loc - p[ray], axis=1) + eps))
    done = np.zeros(len(p), dtype=bool)
    for _ in range(iters):
        todo = ~done
        if not todo.any():
            break
        c = p[todo] - r[todo, None] * n[todo]
        q, dist, _ = trimesh.proximity.closest_point(solid, c)
        d = p[todo] - q
        denom = 2.0 * np.einsum("ij,ij->i", d, n[todo])
        r_new = np.where(denom > 1e-12, np.einsum("ij,ij->i", d, d) / np.maximum(denom, 1e-12), 0.0)
        converged = dist >= r[todo] * (1.0 - 1e-4) - 1e-7
        idx = np.flatnonzero(todo)
        r[idx[~converged]] = np.clip(r_new[~converged], 0.0, r[idx[~converged]])
        done[idx[converged]] = True
    return r


def _candidates(solid: trimesh.Trimesh, cfg: FitConfig, rng: np.random.Generator):
    """Candidate centres [M, 3] inside the solid and radii [M] = depth + inflation."""
    n_med = max(cfg.n_candidates // 2, 1)
    p, n = _sample_surface(solid, n_med, rng)
    r_med = _medial_points(solid, p, n)
    frac = rng.uniform(0.25, 1.0, size=cfg.n_candidates - n_med)
    pick = rng.integers(0, n_med, size=len(frac))
    depth = np.concatenate([r_med, frac * r_med[pick]])
    centers = np.concatenate([p, p[pick]]) - depth[:, None] * np.concatenate([n, n[pick]])
    sd = trimesh.proximity.signed_distance(solid, centers)  # > 0 inside
    radii = sd + cfg.inflation
    keep = (sd > 0.0) & (radii >= cfg.min_radius)
    if not keep.any():
        raise ValueError(f"no candidate sphere of radius >= min_radius={cfg.min_radius} fits the mesh")
    return centers[keep], radii[keep]


def _cover_matrix(pts: np.ndarray, centers: np.ndarray, radii: np.ndarray, tol: float) -> np.ndarray:
    out = np.empty((len(centers), len(pts)), dtype=bool)
    step = max(1, 4_000_000 // max(len(pts), 1))
    for s in range(0, len(centers), step):
        d = np.linalg.norm(centers[s:s + step, None, :] - pts[None], axis=-1)
        out[s:s + step] = d <= (radii[s:s + step, None] + tol)
    return out


def _select(cover: np.ndarray, cfg: FitConfig, start: list[int]) -> list[int]:
    """Greedy cover from ``start``, then alternate 1-swap improvement and pruning.

    ``cover[m, n]``: candidate ``m`` covers surface sample ``n``. Returns row indices.
    """
    n_pts = cover.shape[1]
    target = int(np.ceil(cfg.coverage * n_pts))
    cover_i = cover.astype(np.int32)
    chosen = list(start)
    count = cover_i[chosen].sum(axis=0) if chosen else np.zeros(n_pts, dtype=np.int32)
    while len(chosen) < cfg.max_spheres and int((count > 0).sum()) < target:
        gain = cover_i @ (count == 0).astype(np.int32)
        best = int(np.argmax(gain))
        if gain[best] == 0:
            break
        chosen.append(best)
        count += cover_i[best]
    for _ in range(10):
        changed = False
        for k in range(len(chosen)):  # 1-swap: remove chosen[k], add the best candidate
            without = count - cover_i[chosen[k]]
            gain = cover_i @ (without == 0).astype(np.int32)
            best = int(np.argmax(gain))
            if gain[best] > gain[chosen[k]]:
                count, chosen[k], changed = without + cover_i[best], best, True
        while len(chosen) > 1:  # prune spheres the target does not need
            unique = np.array([int(((count == 1) & cover[c]).sum()) for c in chosen])
            k = int(np.argmin(unique))
            if int((count > 0).sum()) - unique[k] < target:
                break
            count -= cover_i[chosen.pop(k)]
            changed = True
        if not changed:
            break
    return chosen


def fit_spheres(
    mesh: trimesh.Trimesh | str | Path,
    link: str = "link",
    config: FitConfig = FitConfig(),
    transform: np.ndarray | None = None,
) -> SphereFit:
    """Fit spheres to ``mesh`` (see module doc for the algorithm).

    Args:
        mesh: a ``trimesh.Trimesh`` already in the link frame (``transform`` is then
            applied to a copy if given) or a path for :func:`load_mesh`.
        link: link name written on every sphere.
        config: fitting settings.
        transform: ``T_link_mesh`` [4, 4], metres.

    Returns:
        :class:`SphereFit` with spheres (centres in the link frame, metres) and the
        report, scored on samples independent of those used for fitting.
    """
    if isinstance(mesh, (str, Path)):
        mesh = load_mesh(mesh, transform)
    else:
        mesh = prepare_mesh(mesh, transform)
    rng = np.random.default_rng(config.seed)
    solid, _ = _solid(mesh)
    pts, _ = _sample_surface(mesh, config.n_surface, rng)
    centers, radii = _candidates(solid, config, rng)
    cover = _cover_matrix(pts, centers, radii, config.coverage_tol)
    chosen = _select(cover, config, [])
    if not chosen:
        raise ValueError("no candidate sphere covers a surface sample; raise inflation or coverage_tol")
    for _ in range(config.refine_rounds):  # re-sample candidates around the chosen spheres
        pick = rng.integers(0, len(chosen), size=max(config.n_candidates // 4, 1))
        base_c, base_r = centers[chosen][pick], radii[chosen][pick]
        jit = base_c + rng.normal(size=base_c.shape) * (0.3 * base_r[:, None])
        sd = trimesh.proximity.signed_distance(solid, jit)
        keep = (sd > 0.0) & (sd + config.inflation >= config.min_radius)
        new_c, new_r = jit[keep], sd[keep] + config.inflation
        if len(new_r) == 0:
            break
        centers, radii = np.concatenate([centers, new_c]), np.concatenate([radii, new_r])
        cover = np.concatenate([cover, _cover_matrix(pts, new_c, new_r, config.coverage_tol)])
        chosen = _select(cover, config, chosen)
    order = sorted(chosen, key=lambda i: (-radii[i], tuple(centers[i])))
    spheres = tuple(CollisionSphere(link, tuple(float(v) for v in centers[i]), float(radii[i])) for i in order)
    report = evaluate_spheres(
        mesh, spheres, link=link, coverage_tol=config.coverage_tol, n_surface=config.n_surface,
        n_volume=config.n_volume, seed=config.seed + 1,
    )
    return SphereFit(spheres=spheres, report=report)


def spheres_by_link(spheres: Iterable[CollisionSphere]) -> Mapping[str, list[CollisionSphere]]:
    """Group spheres by link name (first-seen order)."""
    out: dict[str, list[CollisionSphere]] = {}
    for s in spheres:
        out.setdefault(s.link, []).append(s)
    return out
