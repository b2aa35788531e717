"""Figures of the sphere benchmark (matplotlib, extra ``benchmarks``).

* :func:`paths_figure`: TCP paths of a few episodes per method, with the box and the sphere.
* :func:`metrics_figure`: every metric as bars, ours beside the paper's.
* :func:`denoising_figure`: one chunk's clean estimates across the 10 DDIM steps,
  coloured by step, unguided beside guided (the paper's Fig. "real_exp", top).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

import nudge

from .task import Episodes

__all__ = ["paths_figure", "metrics_figure", "denoising_figure", "sweep_figure"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _box_edges(ax, center, half, color="#555555"):
    c, h = np.asarray(center, float), np.asarray(half, float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-9) == 1:
                ax.plot(*corners[[i, j]].T, color=color, lw=1.2)


def _sphere_wire(ax, task, color="#9ab"):
    c, r = np.asarray(task.center), task.radius
    u = np.linspace(0, 2 * np.pi, 40)
    for lat in np.linspace(-np.pi / 2, np.pi / 2, 7)[1:-1]:
        ax.plot(c[0] + r * np.cos(lat) * np.cos(u), c[1] + r * np.cos(lat) * np.sin(u), c[2] + r * np.sin(lat) + 0 * u,
                color=color, lw=0.4)
    for lon in np.linspace(0, np.pi, 6)[:-1]:
        ax.plot(c[0] + r * np.cos(u) * np.cos(lon), c[1] + r * np.cos(u) * np.sin(lon), c[2] + r * np.sin(u),
                color=color, lw=0.4)


def _style(ax, task):
    c, r = np.asarray(task.center), task.radius
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=12, azim=-60)
    ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])


def _pick(record: dict, k: int) -> list[int]:
    """Episodes where the unguided policy collides (the interesting ones), then the rest."""
    hit = record["methods"]["Vanilla"]["per_episode"]["collided"]
    order = [i for i, h in enumerate(hit) if h] + [i for i, h in enumerate(hit) if not h]
    return order[:k]


def paths_figure(record: dict, tcp: dict, contact: dict, episodes: Episodes, task, png: str | Path, k: int = 3) -> None:
    """Rows: ``k`` episodes; columns: methods. TCP path, red where the robot is in contact."""
    plt = _plt()
    names = list(record["methods"])
    eps = _pick(record, k)
    fig = plt.figure(figsize=(2.3 * len(names), 2.4 * len(eps)))
    for row, e in enumerate(eps):
        for col, name in enumerate(names):
            ax = fig.add_subplot(len(eps), len(names), row * len(names) + col + 1, projection="3d")
            _sphere_wire(ax, task)
            _box_edges(ax, episodes.box_center[e], episodes.box_half[e])
            p, hit = tcp[name][e].numpy(), contact[name][e].numpy()
            ax.plot(*p.T, color="#1f77b4", lw=1.5)
            if hit.any():
                ax.scatter(*p[hit].T, color="#d62728", s=6)
            ax.scatter(*p[0], color="k", s=12, marker="o")
            ax.scatter(*episodes.p_goal[e].numpy(), color="#2ca02c", s=30, marker="*")
            _style(ax, task)
            if row == 0:
                ax.set_title(name.replace(" (chosen on calibration)", "*"), fontsize=9)
    star = " (* rho chosen on the calibration episodes)" if any("(chosen" in n for n in names) else ""
    fig.suptitle(f"TCP paths (red: robot touching the box; dot: start; star: goal){star}", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def metrics_figure(record: dict, paper: dict, png: str | Path) -> None:
    """One panel per metric: our bar per method, the paper's beside it (hatched)."""
    from .rollout import METRICS

    plt = _plt()
    labels = {"success": "Success %", "reach": "Reach %", "coll_ep": "Coll. Ep. %", "coll_rate": "Coll. Rate %",
              "on_sphere": "On-Sphere %", "sphere_err_cm": "Sphere Err. (cm)"}
    names = list(record["methods"])
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    x = np.arange(len(names))
    for i, (ax, key) in enumerate(zip(axes.flat, METRICS)):
        ours = [record["methods"][n]["summary"][key] for n in names]
        theirs = [paper[n][i] if n in paper else np.nan for n in names]
        ax.bar(x - 0.2, ours, 0.4, label="ours", color="#1f77b4")
        ax.bar(x + 0.2, theirs, 0.4, label="paper", color="#bbbbbb", hatch="//", edgecolor="#777777")
        ax.set_xticks(x, [n.replace("NUDGE ", "NUDGE\n").replace(" (chosen on calibration)", "*") for n in names],
                      fontsize=7, rotation=30)
        ax.set_title(labels[key], fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"Sphere-manifold benchmark, {record['n_episodes']} episodes: ours vs the paper's table "
                 "(* rho chosen on the calibration episodes)", fontsize=11)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def sweep_figure(record: dict, png: str | Path) -> None:
    """NUDGE over rho (the paper's step, the Gauss-Newton step, and that step with the verifier), the others as lines."""
    plt = _plt()
    curves = [("sweep", "NUDGE (paper's step)", "o-", "k"),
              ("sweep_gauss_newton", "NUDGE, Gauss-Newton step (rho = its cap)", "s-", "#d62728"),
              ("sweep_gauss_newton_verifier", "NUDGE, Gauss-Newton step + verifier", "^-", "#2ca02c")]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    others = {k: v for k, v in record["methods"].items() if not k.startswith("NUDGE")}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = (("success", "Success %"), ("reach", "Reach %"), ("coll_ep", "Coll. Ep. %"), ("sphere_err_cm", "Sphere Err. (cm)"))
    for ax, (key, label) in zip(axes, panels):
        for field, name, style, color in curves:
            sweep = record.get(field) or {}
            if sweep:
                rhos = sorted(float(r) for r in sweep)
                ax.plot(rhos, [sweep[str(r)][key] for r in rhos], style, color=color, ms=4, label=name)
        for i, (name, m) in enumerate(others.items()):
            ax.axhline(m["summary"][key], color=colors[i % len(colors)], ls="--", lw=1, label=name)
        ax.set_xscale("log")
        ax.set_xlabel("rho (normalized guidance scale)")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.suptitle(f"NUDGE over rho, {record['n_episodes']} episodes, joint velocity limits "
                 f"(dashed: the other methods)", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def denoising_figure(policy, episodes: Episodes, record: dict, png: str | Path, rho: float = 0.07,
                     q_vanilla: torch.Tensor | None = None) -> None:
    """One chunk's clean TCP estimates at each of the 10 DDIM steps, unguided vs NUDGE.

    The chunk is planned from the unguided rollout's state at the replan that led into its
    first contact, in the first episode where the unguided policy collides and NUDGE at
    ``rho`` succeeds (when ``record`` has that NUDGE run), with the rollout's own noise.
    """
    plt = _plt()
    from matplotlib import cm

    from .methods import episode_world
    from .rollout import replan_noise

    task, robot = policy.task, policy.robot
    hit = record["methods"]["Vanilla"]["per_episode"]["collided"]
    guided = next((m for n, m in record["methods"].items() if n.split(" (")[0] == f"NUDGE rho={rho:g}"), None)
    ok = guided["per_episode"]["success"] if guided else [True] * len(hit)
    # the first episode the unguided policy collides in and NUDGE at this rho completes
    e = next((i for i in range(len(hit)) if hit[i] and ok[i]), _pick(record, 1)[0])
    ep = Episodes(*(t[e:e + 1] for t in (episodes.q_start, episodes.q_goal, episodes.p_goal, episodes.box_center,
                                         episodes.box_half)), episodes.seed)
    r = 0
    if q_vanilla is not None:
        first = record["methods"]["Vanilla"]["per_episode"]["first_contact"][e]   # 1-based control step
        r = (first - 1) // task.exec_steps if first is not None else 0           # the replan that led into it
        q0 = q_vanilla[e, r * task.exec_steps].float()[None]
    else:
        q0 = ep.q_start.float()
    goal = ep.p_goal.float()
    # the very noise the rollout drew for this episode at replan r (rollout's generator, seed 0)
    noise = replan_noise(len(episodes), task, robot.n_q, seed=0, r=r)[e:e + 1]
    cost = nudge.CollisionCost(robot.with_spheres("arm_hand"), episode_world(ep), d_safe=record["d_safe"])
    guide = nudge.Guide(cost, policy.decoder(), rho=rho, kappa=record["kappa"])
    dec = policy.decoder()
    fig = plt.figure(figsize=(10, 4.8))
    for col, (title, g) in enumerate((("unguided", None), (f"NUDGE rho={rho:g}", guide))):
        _, trace = policy.sample(q0, goal, guide=g, noise=noise, return_trace=True)
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        _sphere_wire(ax, task)
        _box_edges(ax, ep.box_center[0], ep.box_half[0])
        K = len(trace.steps)
        for i, A in enumerate(trace.A0_tilde):
            q = dec(A, q0)[0]
            p = robot.ee_pose(q)[0, :, :3, 3].numpy()
            pen = cost.diagnostics(q).colliding.flatten(1).any(1) if i == K - 1 else None
            ax.plot(*p.T, color=cm.viridis(i / max(1, K - 1)), lw=1.2 + (1.3 if i == K - 1 else 0))
        ax.scatter(*robot.ee_pose(q0)[0, :3, 3].numpy(), color="k", s=15)
        _style(ax, task)
        final = "final chunk: spheres penetrate the box" if pen is not None and bool(pen.any()) \
            else "final chunk: spheres clear the box"
        ax.set_title(f"{title}: TCP of the clean estimate per step\n({final})", fontsize=9)
    sm = plt.cm.ScalarMappable(cmap=cm.viridis, norm=plt.Normalize(1, 10))
    cb = fig.colorbar(sm, ax=fig.axes, shrink=0.6, pad=0.02)
    cb.set_label("denoising step (1 = first, 10 = last)")
    fig.savefig(png, dpi=100, bbox_inches="tight")
    plt.close(fig)
