"""The paper's denoising figure on LIBERO: one chunk across the denoising steps over the voxel map.

:func:`denoising_figure` runs the unguided policy on one episode (one obstacle) and, at
every replan, samples the chunk unguided and with NUDGE from the same state and noise (the
episode's own noise, :func:`~.rollout.noise_seed`). At the replan whose unguided chunk
comes closest to the obstacle (the simulator's sphere) it draws:

* the replan's one-view ESDF (world frame) as its occupied voxels and those near its surface,
  grey, in a top and a side view;
* the true obstacle sphere;
* the grip site's path of every denoising step's clean estimate with NUDGE, coloured by
  step, and the final guided and unguided chunks;
* the smallest clearance of the robot's spheres per denoising step, unguided and guided,
  on the map the guide reads and on the true obstacle.

NUDGE runs as in ``nudge bench libero`` (the fitted decoder scale, ``d_safe`` = 0.02 m,
the task's robot with its payload sphere). Made by ``nudge bench libero-check --figures DIR``
(:func:`~.check.figures`) as ``libero_denoising.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["denoising_figure", "closest_replan"]

NEAR_SURFACE = 0.01  # voxels drawn: ESDF below this (m)


def _tcp(task, q: torch.Tensor) -> np.ndarray:
    """``q [H, 7]`` -> the grip site's positions ``[H, 3]`` in the world frame."""
    from .robot import grip_pose

    return grip_pose(task.robot, q.double(), task.T_world_base)[:, :3, 3].numpy()


def closest_replan(task, policy, kappa: float, init: int = 0, condition: str = "one", seed: int = 0,
                   noise_seed: int = 0, rho: float = 0.85, max_steps: int = 160) -> dict:
    """Run the unguided episode; return the denoising data of the replan whose unguided chunk
    comes closest to the obstacles (module doc).

    Returns ``{"replan", "closest", "q_t" [7], "unguided", "guided", "esdf_world", "obstacles"}``:
    the replan's index, the unguided chunk's smallest sphere clearance to the true obstacles
    there (m), the joints; per sampler a dict (``paths [K, H, 3]`` the estimates' grip-site
    paths, world frame; ``final [H, 3]``; ``esdf``, ``truth``: ``[K + 1]`` the smallest sphere
    clearance of each estimate and of the final chunk, on the replan's map and on the true
    obstacles); the map (world frame) and the simulator's spheres ``[(centre [3], radius)]``.
    Raises ``RuntimeError`` if the chunk resampled at a replan is not the one the episode
    executes (the figure would show another chunk than the run's).
    """
    import nudge

    from .config import RunConfig
    from .methods import make_planner
    from .planners import D_SAFE, finish_chunk, obstacle_world
    from .policy import FITTED_SCALE, HORIZON
    from .rollout import noise_seed as episode_noise_seed
    from .rollout import run_episode

    cfg = RunConfig(action_scale=FITTED_SCALE, d_safe=D_SAFE, kappa=kappa, rho=rho, rho_cal=rho,
                    verifier_margin=0.02, exec_steps=5)
    unguided = make_planner("unguided", cfg, policy, task.robot)
    guided = make_planner("nudge", cfg, policy, task.robot)
    best = {"closest": np.inf}
    gen, replan = [None], [0]

    def sample(state, noise, q_t, guide, costs):
        A, trace = policy.sample(state, noise=noise, guide=guide, q_t=q_t, return_trace=True)
        qs = [guided.decoder(A_i, q_t)[0][0] for A_i in trace.A0_tilde] + [guided.decoder(A, q_t)[0][0]]
        out = {"paths": np.stack([_tcp(task, q) for q in qs[:-1]]), "final": _tcp(task, qs[-1])}
        for key, cost in costs.items():
            out[key] = [float(cost.diagnostics(q[None]).min_clearance.min()) for q in qs]
        return out

    def on_replan(task_, state, chunk):
        if gen[0] is None:
            gen[0] = torch.Generator().manual_seed(episode_noise_seed(noise_seed, task_.index, init))
            guided.begin(task_)
        noise = torch.randn(1, HORIZON, 7, generator=gen[0])  # the noise run_episode drew for this replan
        q_t = torch.as_tensor(task_.q, dtype=torch.float32)[None]
        truth = nudge.CollisionCost(task_.robot, obstacle_world(task_), d_safe=D_SAFE)
        with torch.no_grad():
            A = policy.sample(state, noise=noise)
            if not np.array_equal(finish_chunk(policy, A), chunk):
                raise RuntimeError(f"replan {replan[0]}: the resampled unguided chunk is not the one the episode "
                                   f"executes (the replan noise is out of step with run_episode's)")
            c = float(truth.diagnostics(guided.decoder(A, q_t)[0]).min_clearance.min())
            if c < best["closest"]:
                view = task_.render()
                guide = guided.make_guide(task_.esdf(view), task_.robot)
                costs = {"esdf": guide.cost, "truth": truth}
                best.update(closest=c, replan=replan[0], q_t=q_t[0].numpy(), esdf_world=task_.esdf(view, frame="world"),
                            obstacles=[(np.asarray(o.center, float), float(o.radius)) for o in task_.obstacles],
                            unguided=sample(state, noise, q_t, None, costs), guided=sample(state, noise, q_t, guide, costs))
        replan[0] += 1

    run_episode(task, unguided, policy, init, condition, seed=seed, noise_seed_=noise_seed, max_steps=max_steps,
                on_replan=on_replan)
    if "replan" not in best:
        raise ValueError(f"task {task.index}, init {init}: no replan in {max_steps} steps")
    return best


def _surface_voxels(esdf, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Centres ``[N, 3]`` of the voxels with ``distance < NEAR_SURFACE`` (the surface's shell and
    what the map holds occupied, the shadow carved behind a seen surface included) inside ``lo..hi``."""
    v = esdf.values.double()
    c = esdf.centers().reshape(-1, 3).numpy()
    keep = (v < NEAR_SURFACE).reshape(-1).numpy() & np.all((c >= lo) & (c <= hi), axis=1)
    return c[keep]


def denoising_figure(task, policy, kappa: float, png: str | Path, init: int = 0, seed: int = 0, noise_seed: int = 0,
                     rho: float = 0.85, max_steps: int = 160, dpi: int = 80) -> Path:
    """The figure (module doc) for task ``task`` (a :class:`~.env.LiberoTask`), init state
    ``init``, one obstacle, the replan chosen among the first ``max_steps`` control steps
    (:func:`closest_replan`), written to ``png``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm

    d = closest_replan(task, policy, kappa, init, "one", seed, noise_seed, rho, max_steps)
    g, u = d["guided"], d["unguided"]
    K = len(g["paths"])
    pts = np.concatenate([g["paths"].reshape(-1, 3), u["final"], g["final"]]
                         + [np.array([c - r, c + r]) for c, r in d["obstacles"]])
    lo, hi = pts.min(0) - 0.08, pts.max(0) + 0.08
    vox = _surface_voxels(d["esdf_world"], lo, hi)
    fig = plt.figure(figsize=(15, 5.0))
    gs = fig.add_gridspec(1, 3, width_ratios=(1, 1, 0.9))
    for col, (a, b) in enumerate(((0, 1), (0, 2))):
        ax = fig.add_subplot(gs[0, col])
        ax.scatter(vox[:, a], vox[:, b], s=14, marker="s", color="#8c8c8c", alpha=0.18, linewidths=0,
                   label="ESDF: occupied voxels (one view)")
        for c, r in d["obstacles"]:
            ax.add_patch(plt.Circle((c[a], c[b]), r, fill=False, color="#2ca02c", lw=1.5))
        for i, p in enumerate(g["paths"]):
            ax.plot(p[:, a], p[:, b], color=cm.plasma(i / max(1, K - 1)), lw=1.0)
        ax.plot(u["final"][:, a], u["final"][:, b], color="k", lw=2.0, ls="--", label="final chunk, unguided")
        ax.plot(g["final"][:, a], g["final"][:, b], color="#1f77b4", lw=2.5, label="final chunk, NUDGE")
        ax.plot(g["final"][:1, a], g["final"][:1, b], color="k", marker="o", ms=4, ls="none")
        ax.set_xlim(lo[a], hi[a]); ax.set_ylim(lo[b], hi[b])
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[a] + " (m, world)", fontsize=8); ax.set_ylabel("xyz"[b] + " (m, world)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(("top view" if b == 1 else "side view") + f" ({'xyz'[a]}, {'xyz'[b]})", fontsize=9)
    fig.axes[0].legend(fontsize=7, loc="lower left")
    ax = fig.add_subplot(gs[0, 2])
    steps = np.arange(1, K + 1)
    for run, color, label in ((u, "#555555", "unguided"), (g, "#1f77b4", f"NUDGE rho={rho:g}")):
        ax.plot(steps, 1e3 * np.array(run["esdf"][:-1]), "o-", color=color, ms=4, label=f"{label}, on the map")
        ax.plot(steps, 1e3 * np.array(run["truth"][:-1]), "s--", color=color, ms=3, label=f"{label}, true obstacle")
    ax.axhline(0, color="#d62728", lw=1)
    ax.axhline(20, color="#f0a030", lw=1, ls=":", label="d_safe = 20 mm")
    ax.set_xticks(steps)
    ax.set_xlabel("denoising step (1 = first, 10 = last)", fontsize=8)
    ax.set_ylabel("min robot-sphere clearance (mm)", fontsize=8)
    ax.set_title("smallest clearance of the robot's spheres\nover the estimate's 10 steps", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    sm = plt.cm.ScalarMappable(cmap=cm.plasma, norm=plt.Normalize(1, K))
    cb = fig.colorbar(sm, ax=fig.axes[:2], shrink=0.7, pad=0.01)
    cb.set_label("denoising step of the NUDGE estimate", fontsize=8)
    fig.suptitle(f"LIBERO-Object task {task.index}, init {init}, one obstacle (green: the true sphere), replan "
                 f"{d['replan']}, where the unguided chunk comes closest to it:\nthe grip-site path of each denoising "
                 f"step's clean estimate with NUDGE over the one-view ESDF (grey: voxels at most "
                 f"{1e3 * NEAR_SURFACE:.0f} mm from its surface or inside it)", fontsize=9, y=1.06)
    png = Path(png)
    fig.savefig(png, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return png
