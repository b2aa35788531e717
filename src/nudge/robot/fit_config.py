"""The sphere fitter's settings (:class:`FitConfig`), torch-free: ``nudge spherize --help``
reads its defaults without importing torch. The fitter itself is :mod:`nudge.robot.spherize`."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FitConfig"]


@dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit_spheres` (lengths in metres)."""

    max_spheres: int = 16
    """Upper bound on the number of spheres for this mesh."""
    coverage: float = 0.98
    """Target fraction of surface samples within ``coverage_tol`` of some sphere."""
    inflation: float = 0.005
    """How far (m) a sphere may reach beyond the solid: radius = depth of centre + this."""
    coverage_tol: float = 0.002
    """A surface sample counts as covered within this distance (m) of a sphere."""
    min_radius: float = 0.005
    """Candidates with a smaller radius (m) are discarded."""
    n_surface: int = 4000
    """Surface samples to cover (and to score coverage on)."""
    n_candidates: int = 3000
    """Candidate sphere centres."""
    n_volume: int = 40000
    """Monte Carlo samples for the over-inflation estimate in the report."""
    refine_rounds: int = 2
    """Rounds of re-sampling candidates around the chosen spheres, each followed by search."""
    seed: int = 0
    """Seed of every random draw; equal seeds give identical fits."""

    def __post_init__(self) -> None:
        if self.max_spheres < 1:
            raise ValueError(f"max_spheres must be >= 1, got {self.max_spheres!r}")
        if not 0.0 < self.coverage <= 1.0:
            raise ValueError(f"coverage must be in (0, 1], got {self.coverage!r}")
        for name in ("inflation", "coverage_tol", "min_radius"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.refine_rounds < 0:
            raise ValueError(f"refine_rounds must be >= 0, got {self.refine_rounds!r}")
        for name in ("n_surface", "n_candidates", "n_volume"):
            if getattr(self, name) < 10:
                raise ValueError(f"{name} must be >= 10, got {getattr(self, name)!r}")
