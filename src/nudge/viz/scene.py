"""3-D matplotlib drawings of a robot's collision spheres and an analytic world.

Spheres are coloured by clearance (red: penetrating, orange: inside ``d_safe``,
grey-blue: clear). Obstacles are drawn as translucent surfaces. matplotlib is an
optional dependency (extra ``benchmarks``), imported when a function is called.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from nudge.robot.model import Robot
from nudge.world.surface import patches_of, sphere_grid

__all__ = ["draw_robot", "draw_world", "plot_scene"]

_CLEAR, _NEAR, _HIT, _OBSTACLE = "#6a8caf", "#f0a030", "#d62728", "#7f7f7f"


def draw_robot(ax, robot: Robot, q: torch.Tensor, world=None, d_safe: float = 0.02, alpha: float = 0.35):
    """Draw ``robot``'s spheres at joints ``q [n_q]``, coloured by clearance to ``world``."""
    q = robot.check_q(q).reshape(-1, robot.n_q)[0].double()
    p = robot.sphere_centers(q)
    r = robot.sphere_radii.double()
    if world is not None and not world.is_empty:
        clear = (world.distance(p)[0] - r).numpy()
    else:
        clear = np.full(len(r), np.inf)
    for c, rad, cl in zip(p, r.tolist(), clear):
        color = _HIT if cl < 0 else _NEAR if cl < d_safe else _CLEAR
        X, Y, Z = np.moveaxis(sphere_grid(c, rad, 10).numpy(), -1, 0)
        ax.plot_surface(X, Y, Z, color=color, alpha=alpha, linewidth=0, shade=True)
    ee = robot.ee_pose(q).numpy()[:3, 3]
    ax.scatter(*ee, color="k", s=12)
    return clear


def draw_world(ax, world, T: np.ndarray | None = None, color: str = _OBSTACLE, alpha: float = 0.3) -> None:
    """Draw the surface of ``world`` (its ``patches()``, see :mod:`nudge.world.surface`:
    every analytic primitive, ``Union`` and ``Transform``), moved by ``T [4, 4]`` if given.

    Raises ``ValueError`` naming the class of a field that cannot describe its surface
    (a voxel ESDF, say)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    patches = patches_of(world)
    if T is not None:
        T_t = torch.as_tensor(np.asarray(T), dtype=torch.float64)
        patches = [patch.moved(T_t) for patch in patches]
    for patch in patches:
        a = alpha * patch.opacity
        if patch.kind == "faces":
            ax.add_collection3d(Poly3DCollection(list(patch.points.numpy()), facecolor=color, alpha=a,
                                                 edgecolor="k", linewidth=0.3))
        elif patch.kind == "grid":
            ax.plot_surface(*np.moveaxis(patch.points.numpy(), -1, 0), color=color, alpha=a, linewidth=0)
        else:
            raise ValueError(f"unknown patch kind {patch.kind!r} from {type(world).__name__}; "
                             f"expected 'faces' or 'grid'")


def plot_scene(robot: Robot, qs: Sequence[torch.Tensor], world, titles: Sequence[str], path: str,
               d_safe: float = 0.02, limits=((-0.3, 0.8), (-0.55, 0.55), (0.0, 1.1))) -> str:
    """Side-by-side 3-D panels, one robot configuration each, saved as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(5.2 * len(qs), 5.0))
    for i, (q, title) in enumerate(zip(qs, titles)):
        ax = fig.add_subplot(1, len(qs), i + 1, projection="3d")
        draw_world(ax, world)
        clear = draw_robot(ax, robot, q, world, d_safe)
        ax.set_xlim(*limits[0]); ax.set_ylim(*limits[1]); ax.set_zlim(*limits[2])
        ax.set_box_aspect([limits[k][1] - limits[k][0] for k in range(3)])
        ax.set_title(f"{title}\nmin clearance {1e3 * float(np.min(clear)):.0f} mm", fontsize=10)
        ax.view_init(elev=18, azim=-60)
        ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_zlabel("z (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
