"""Figures of the sphere benchmark (matplotlib, extra ``benchmarks``).

* :func:`paths_figure`: TCP paths of a few episodes per method, with the box and the sphere,
  and the arm's spheres at a few contact steps, the links that touch the box in red.
* :func:`metrics_figure`: every metric as bars, ours beside the paper's.
* :func:`denoising_figure`: one chunk's clean estimates across the 10 DDIM steps,
  coloured by step, unguided beside guided (the paper's Fig. "real_exp", top), and the
  smallest sphere clearance of each estimate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

import nudge

from .task import Episodes

__all__ = ["CONTACT", "contact_poses", "draw_arm", "paths_figure", "metrics_figure", "denoising_figure", "sweep_figure"]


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


CONTACT = "#d62728"  # the contact colour: TCP steps in contact and the spheres of the links that touch the box
_ARM = "#8a9bb0"      # the rest of the arm's spheres at a contact step


def contact_poses(checker, q_all: torch.Tensor, contact: torch.Tensor, center, half, n: int = 2) -> list[tuple[int, list[str]]]:
    """Up to ``n`` contact steps of one episode (its middle contact step for ``n = 1``, else
    spread from the first to the last), and the links
    Bullet reports touching the box on the motion into each.

    Args:
        checker: a :class:`~.contact.BoxContactChecker`.
        q_all: ``[T + 1, 7]`` the episode's joints (row 0 the start).
        contact: ``[T]`` bool, the steps in contact (:func:`~.rollout.evaluate`'s ``contact``).
        center, half: ``[3]`` the episode's box.

    Returns:
        ``[(t, links)]``: ``t`` the 0-based step (its joints are ``q_all[t + 1]``) and the
        touching links (:meth:`~.contact.BoxContactChecker.touching_links` over the step's
        :func:`~.rollout.motion_substeps`).
    """
    from .rollout import motion_substeps

    steps = torch.nonzero(torch.as_tensor(contact)).flatten()
    if not len(steps) or n < 1:
        return []
    # n = 1: the middle contact step; more: spread from the first to the last
    at = [(len(steps) - 1) / 2] if n == 1 else np.linspace(0, len(steps) - 1, min(n, len(steps)))
    steps = sorted({int(steps[int(round(float(i)))]) for i in at})
    q_sub = motion_substeps(torch.as_tensor(q_all, dtype=torch.float64))[steps]          # [n, 3, 7]
    c, h = (torch.as_tensor(x, dtype=torch.float64).reshape(1, 3).repeat(len(steps), 1) for x in (center, half))
    links = checker.touching_links(q_sub, c, h, torch.ones(q_sub.shape[:2], dtype=torch.bool))
    return list(zip(steps, links))


def _points_per_metre(ax, span: float) -> float:
    """Roughly how many points one metre spans in a 3-D panel whose cube side is ``span`` metres."""
    fig = ax.get_figure()
    return 0.7 * ax.get_position().width * fig.get_figwidth() * 72 / span


def _box_clearance(c: np.ndarray, r: np.ndarray, center, half) -> np.ndarray:
    """``[S]`` clearance of spheres (centres ``c [S, 3]``, radii ``r [S]``) to an axis-aligned box."""
    d = np.abs(c - np.asarray(center, float)) - np.asarray(half, float)
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0) - r


def draw_arm(ax, robot, q: torch.Tensor, touching, lo, hi, span: float, center, half, near: float = 0.01) -> None:
    """The arm's spheres at joints ``q [7]`` whose centres lie in the cube ``lo..hi [3]``: in
    :data:`CONTACT` the spheres of the ``touching`` links that come within ``near`` metres of
    the box (``center``, ``half [3]``; the nearest one of each such link at least), the rest
    translucent grey-blue."""
    q = torch.as_tensor(q, dtype=torch.float64)
    c, r = robot.sphere_centers(q).numpy(), robot.sphere_radii.double().numpy()
    links = np.array(robot.sphere_links)
    clear = _box_clearance(c, r, center, half)
    hit = np.isin(links, list(touching)) & (clear < near)
    for link in set(touching) & set(links.tolist()):
        own = np.flatnonzero(links == link)
        hit[own[np.argmin(clear[own])]] = True
    keep = np.all((c >= np.asarray(lo)) & (c <= np.asarray(hi)), axis=1)
    s = (2 * r * _points_per_metre(ax, span)) ** 2
    for sel, color, alpha in ((keep & ~hit, _ARM, 0.18), (keep & hit, CONTACT, 0.55)):
        if sel.any():
            ax.scatter(*c[sel].T, s=s[sel], color=color, alpha=alpha, edgecolors="none", depthshade=False)


def paths_figure(record: dict, tcp: dict, contact: dict, episodes: Episodes, task, png: str | Path, k: int = 3, *,
                 q: dict | None = None, robot=None, checker=None, arm_steps: int = 1) -> None:
    """Rows: ``k`` episodes; columns: methods. TCP path, red where the robot is in contact;
    with ``q`` (``{method: joints [E, T + 1, 7]}``), ``robot`` and ``checker``, the arm's spheres
    at up to ``arm_steps`` contact steps per path (:func:`contact_poses`), the links Bullet
    reports touching the box in red (:func:`draw_arm`): what touches, not only the TCP."""
    plt = _plt()
    names = list(record["methods"])
    eps = _pick(record, k)
    fig = plt.figure(figsize=(2.3 * len(names), 2.4 * len(eps)))
    c0, r0 = np.asarray(task.center), task.radius
    for row, e in enumerate(eps):
        for col, name in enumerate(names):
            ax = fig.add_subplot(len(eps), len(names), row * len(names) + col + 1, projection="3d")
            _sphere_wire(ax, task)
            _box_edges(ax, episodes.box_center[e], episodes.box_half[e])
            p, hit = tcp[name][e].numpy(), contact[name][e].numpy()
            if q is not None and hit.any():
                for t, links in contact_poses(checker, q[name][e], hit, episodes.box_center[e], episodes.box_half[e],
                                              arm_steps):
                    draw_arm(ax, robot, q[name][e, t + 1], links, c0 - r0, c0 + r0, 2 * r0, episodes.box_center[e],
                             episodes.box_half[e])
            ax.plot(*p.T, color="#1f77b4", lw=1.5)
            if hit.any():
                ax.scatter(*p[hit].T, color=CONTACT, s=6)
            ax.scatter(*p[0], color="k", s=12, marker="o")
            ax.scatter(*episodes.p_goal[e].numpy(), color="#2ca02c", s=30, marker="*")
            _style(ax, task)
            if row == 0:
                ax.set_title(name.replace(" (chosen on calibration)", "*"), fontsize=9)
    star = " (* rho chosen on the calibration episodes)" if any("(chosen" in n for n in names) else ""
    steps = "its middle contact step" if arm_steps == 1 else f"{arm_steps} contact steps"
    arm = (f"\nspheres: the arm at {steps}; red where a link\nthat Bullet reports touching meets the box, "
           f"grey the rest\nof the arm near the sphere") if q is not None else ""
    fig.suptitle(f"TCP paths (red: robot touching the box;\ndot: start; star: goal){star}{arm}",
                 fontsize=10 if len(names) > 3 else 8)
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


def _clearance_color(c: float, d_safe: float) -> str:
    return CONTACT if c < 0 else "#f0a030" if c < d_safe else "#6a8caf"


def denoising_figure(policy, episodes: Episodes, record: dict, png: str | Path, rho: float = 0.07,
                     q_vanilla: torch.Tensor | None = None) -> dict:
    """One chunk's clean TCP estimates at each of the 10 DDIM steps, unguided vs NUDGE, and
    the smallest sphere clearance of each estimate.

    The chunk is planned from the unguided rollout's state at the replan that led into its
    first contact, in the first episode where the unguided policy collides and NUDGE at
    ``rho`` succeeds (when ``record`` has that NUDGE run), with the rollout's own noise.
    Panels: the two 3-D views (axes spanning every estimate, the task's sphere and the box;
    the final chunk's arm spheres at its closest step, coloured by clearance) and the
    smallest clearance of the arm's spheres to the box (over the chunk's 16 steps) per
    denoising step, unguided and guided. Returns ``{"episode", "replan", "unguided",
    "guided"}``: the two lists of per-step clearances (metres; the last entry is the final chunk's).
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
    arm = robot.with_spheres("arm_hand")
    d_safe = record["d_safe"]
    cost = nudge.CollisionCost(arm, episode_world(ep), d_safe=d_safe)
    guide = nudge.Guide(cost, policy.decoder(), rho=rho, kappa=record["kappa"])
    dec = policy.decoder()
    runs = []
    for title, g in (("unguided", None), (f"NUDGE rho={rho:g}", guide)):
        A, trace = policy.sample(q0, goal, guide=g, noise=noise, return_trace=True)
        qs = [dec(A_i, q0)[0] for A_i in trace.A0_tilde] + [dec(A, q0)[0]]      # every estimate, then the chunk
        runs.append((title, qs, [float(cost.diagnostics(q_i).min_clearance.min()) for q_i in qs]))
    K = len(runs[0][1]) - 1
    c0, r0 = np.asarray(task.center), task.radius
    fig = plt.figure(figsize=(18, 5.0))
    gs = fig.add_gridspec(1, 4, width_ratios=(1, 1, 1, 0.9))
    # unguided and guided with every estimate in view, then the guided one zoomed on the task's sphere
    for col, (run, zoom) in enumerate(((0, False), (1, False), (1, True))):
        title, qs, clear = runs[run]
        ax = fig.add_subplot(gs[0, col], projection="3d")
        if zoom:
            lo, hi = c0 - r0, c0 + r0
        else:  # a cube around every estimate and the task's sphere: nothing leaves the axes
            pts = np.concatenate([robot.ee_pose(q_i)[0, :, :3, 3].numpy() for q_i in qs]
                                 + [c0[None] + np.array([[-1.0], [1.0]]) * r0])
            mid, half = 0.5 * (pts.min(0) + pts.max(0)), 0.5 * float((pts.max(0) - pts.min(0)).max()) + 0.02
            lo, hi = mid - half, mid + half
        _sphere_wire(ax, task)
        _box_edges(ax, ep.box_center[0], ep.box_half[0])
        ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect((1, 1, 1))
        # the final chunk's spheres near the box (within 6 cm) at its closest step, coloured by clearance
        diag = cost.diagnostics(qs[-1])
        j = int(diag.min_clearance[0].argmin())
        c_j, r_j = arm.sphere_centers(qs[-1][0, j].double()).numpy(), arm.sphere_radii.double().numpy()
        cl = diag.clearance[0, j].double().numpy()
        near = cl < 0.06
        ax.scatter(*c_j[near].T, s=(2 * r_j[near] * _points_per_metre(ax, float(hi[0] - lo[0]))) ** 2, alpha=0.45,
                   color=[_clearance_color(v, d_safe) for v in cl[near]], edgecolors="none", depthshade=False)
        for i, q_i in enumerate(qs[:-1]):
            p = np.clip(robot.ee_pose(q_i)[0, :, :3, 3].numpy(), lo, hi) if zoom else robot.ee_pose(q_i)[0, :, :3, 3].numpy()
            ax.plot(*p.T, color=cm.viridis(i / max(1, K - 1)), lw=1.0 + (1.5 if i == K - 1 else 0))
        ax.scatter(*robot.ee_pose(q0)[0, :3, 3].numpy(), color="k", s=15)
        ax.view_init(elev=12, azim=-60)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
        verdict = "penetrate" if clear[-1] < 0 else "clear"
        ax.set_title((f"{title}, zoomed on the task's sphere\n(estimates clipped to its cube)\n" if zoom else
                      f"{title}\nfinal chunk: the arm's spheres {verdict}\nthe box (min {1e3 * clear[-1]:+.0f} mm)"), fontsize=9)
    ax = fig.add_subplot(gs[0, 3])
    steps = np.arange(1, K + 1)
    for (title, _, clear), color in zip(runs, ("#555555", "#1f77b4")):
        ax.plot(steps, 1e3 * np.array(clear[:-1]), "o-", color=color, ms=4, label=title)
    ax.axhline(0, color=CONTACT, lw=1, label="touching the box")
    ax.axhline(1e3 * d_safe, color="#f0a030", lw=1, ls="--", label=f"d_safe = {1e3 * d_safe:.0f} mm")
    ax.set_xlabel("denoising step (1 = first, 10 = last)")
    ax.set_ylabel("min sphere clearance to the box (mm)")
    ax.set_title("smallest clearance of the arm's spheres\nover the clean estimate's 16 steps", fontsize=9)
    ax.set_xticks(steps)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    sm = plt.cm.ScalarMappable(cmap=cm.viridis, norm=plt.Normalize(1, K))
    cb = fig.colorbar(sm, ax=fig.axes[:3], shrink=0.6, pad=0.02)
    cb.set_label("denoising step (1 = first, 10 = last)")
    fig.suptitle("One chunk's clean estimate (TCP) at each denoising step; spheres: the final chunk's arm spheres "
                 "within 6 cm of the box at its closest step\n(red: penetrating, orange: inside d_safe, blue: clear)",
                 fontsize=9)
    fig.savefig(png, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return {"episode": e, "replan": r, **{("unguided" if i == 0 else "guided"): c for i, (_, _, c) in enumerate(runs)}}
