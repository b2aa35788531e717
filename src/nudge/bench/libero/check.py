"""Measurements behind docs/libero.md: where the step time goes, FK and ESDF against the
simulator, and the pictures of the conditions.

    nudge bench libero-check [--task 0] [--figures docs/images]

(arguments: :class:`nudge.bench.libero.cli.Check`)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _ms(f, n: int = 10) -> float:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def timings(task, n: int = 20) -> dict[str, float]:
    from .camera import DepthCamera

    task.reset(0, 1, seed=0)
    gen = np.random.default_rng(0)
    out = {"step (env.step + contact)": _ms(lambda: task.step(np.r_[gen.uniform(-0.5, 0.5, 6), -1.0]), n)}
    from .contact import contacts_now

    out["contact reading, end of step"] = _ms(lambda: contacts_now(task.model, task.data, task.contact_groups), n)
    for px in (64, 128):
        for backend in ("renderer", "raycast"):
            cam = DepthCamera(task.model, "agentview", px, px, task.geom_label, backend)
            out[f"depth+labels {px}px ({backend})"] = _ms(lambda: cam.render(task.data), n)
            cam.close()
        cam = DepthCamera(task.model, "agentview", px, px, task.geom_label, "renderer")
        view = cam.render(task.data)
        out[f"ESDF build from {px}px (2 cm)"] = _ms(lambda: task.esdf(view), n)
        cam.close()
    out["reset (hard_reset=False) + init state + obstacles"] = _ms(lambda: task.reset(3, 3, seed=0), 5)
    return out


def fk_check(task, episodes=(0, 1, 2, 3, 4), steps: int = 40) -> dict[str, float]:
    from .robot import fk_errors

    gen = np.random.default_rng(1)
    worst: dict[str, float] = {}
    for i in episodes:
        task.reset(i)
        for _ in range(steps):
            for k, (dp, _dr) in fk_errors(task.robot, task.model, task.data).items():
                worst[k] = max(worst.get(k, 0.0), dp)
            task.step(np.r_[gen.uniform(-1, 1, 6), gen.choice([-1.0, 1.0])])
    return worst


def esdf_check(task, inits=range(5), seed: int = 0) -> dict[str, float]:
    """|ESDF - exact| at points 2-8 cm off each obstacle sphere (one-obstacle condition),
    split into the side the camera sees and the hidden side."""
    from nudge.perception import depth_to_points

    errs = {"seen": [], "hidden": []}
    for i in inits:
        task.reset(i, "one", seed=seed)
        s = task.obstacles[0]
        view = task.render()
        esdf = task.esdf(view, frame="world")
        c, cam = np.asarray(s.center), view.T_world_camera[:3, 3]
        to_cam = (cam - c) / np.linalg.norm(cam - c)
        gen = np.random.default_rng(i)
        dirs = gen.normal(size=(3000, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        gaps = gen.uniform(0.02, 0.08, len(dirs))
        P = c + dirs * (s.radius + gaps)[:, None]
        fr = view.frame()
        pts = depth_to_points(fr).double().numpy()
        other = pts[np.abs(np.linalg.norm(pts - c, axis=1) - s.radius) > 0.01]
        if len(other):
            near = np.array([np.linalg.norm(other - p, axis=1).min() for p in P])
            keep = near > gaps + 0.02
        else:
            keep = np.ones(len(P), bool)
        d = esdf.distance(torch.from_numpy(P[keep]))[0].numpy()
        e = d - gaps[keep]
        seen = (dirs[keep] @ to_cam) > 0.3
        errs["seen"].append(e[seen])
        errs["hidden"].append(e[~seen])
    out = {}
    for k, v in errs.items():
        v = np.concatenate(v)
        out[f"{k}: median |err| (mm)"] = 1e3 * float(np.median(np.abs(v)))
        out[f"{k}: p95 |err| (mm)"] = 1e3 * float(np.percentile(np.abs(v), 95))
        out[f"{k}: mean signed err (mm)"] = 1e3 * float(np.mean(v))
    return out


def sphere_check(task, inits=range(3), seed: int = 0, band: float = 0.10) -> dict[str, float]:
    """The ESDF at the robot's sphere centres against the exact distance to the obstacle
    sphere, at every replan of the shipped policy's unguided rollouts with one obstacle:
    centres within ``band`` of the obstacle's surface, and nearer to it (by 2 cm) than to
    anything else the camera sees (there the map's value is the obstacle's)."""
    from nudge.perception import depth_to_points

    from .policy import load_pretrained
    from .planners import Unguided
    from .rollout import run_episode

    policy = load_pretrained()
    errs, n_replans = [], [0]

    def on_replan(task, state, chunk):
        n_replans[0] += 1
        view = task.render()
        esdf = task.esdf(view, frame="world")
        T = torch.as_tensor(task.T_world_base)
        c_base = task.robot.sphere_centers(torch.as_tensor(task.q, dtype=torch.float64))
        c = (c_base @ T[:3, :3].T + T[:3, 3]).numpy()
        s = task.obstacles[0]
        exact = np.linalg.norm(c - np.asarray(s.center), axis=1) - s.radius
        pts = depth_to_points(view.frame()).double().numpy()
        other = pts[np.abs(np.linalg.norm(pts - np.asarray(s.center), axis=1) - s.radius) > 0.01]
        near = np.array([np.linalg.norm(other - p, axis=1).min() for p in c]) if len(other) else np.full(len(c), np.inf)
        keep = (exact < band) & (near > exact + 0.02)
        if keep.any():
            errs.append(esdf.distance(torch.from_numpy(c[keep]))[0].numpy() - exact[keep])

    for i in inits:
        run_episode(task, Unguided(policy), policy, int(i), "one", seed=seed, on_replan=on_replan)
    e = np.concatenate(errs) if errs else np.zeros(0)
    if not len(e):
        return {"sphere centres compared": 0.0, "replans": float(n_replans[0])}
    return {"sphere centres compared": float(len(e)), "replans": float(n_replans[0]),
            "median |err| (mm)": 1e3 * float(np.median(np.abs(e))),
            "p95 |err| (mm)": 1e3 * float(np.percentile(np.abs(e), 95)),
            "mean signed err (mm)": 1e3 * float(np.mean(e)),
            "optimistic by > 2 cm (%)": 100 * float(np.mean(e > 0.02))}


def figures(task, out_dir: str, init: int = 0, seed: int = 0) -> list[str]:
    """The pictures of the conditions (``libero_one_obstacle.png``, ``libero_three_obstacles.png``)
    and the denoising figure (``libero_denoising.png``, :func:`.figures.denoising_figure`) of
    init state ``init`` into ``out_dir``; returns their paths."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .camera import DepthCamera

    cam = DepthCamera(task.model, "agentview", 256, 256, task.geom_label, "renderer")
    paths = []
    for cond in ("one", "three"):
        task.reset(init, cond, seed=seed)
        big = cam.render(task.data, rgb=True)
        view = task.render()
        esdf = task.esdf(view, frame="world")
        s = task.obstacles[0]
        fig, ax = plt.subplots(1, 3, figsize=(9, 3.1), dpi=80)
        ax[0].imshow(big.rgb)
        ax[0].set_title(f"agentview RGB ({cond} obstacle{'s' if cond == 'three' else ''})", fontsize=8)
        dep = np.where(view.depth > 0, view.depth, np.nan)
        ax[1].imshow(dep, cmap="viridis")
        ax[1].contour(np.isin(view.labels, (1, 2, 3, 4)) == 0, levels=[0.5], colors="w", linewidths=0.5)
        ax[1].set_title("depth 128 px (white: unmasked = obstacle)", fontsize=8)
        xs = np.linspace(-0.5, 0.4, 181)
        ys = np.linspace(-0.5, 0.5, 201)
        X, Y = np.meshgrid(xs, ys)
        P = np.stack([X, Y, np.full_like(X, s.center[2])], -1)
        D = esdf.distance(torch.from_numpy(P))[0].numpy()
        im = ax[2].imshow(D, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="RdBu", vmin=-0.1,
                          vmax=0.1)
        for o in task.obstacles:
            r = np.sqrt(max(o.radius ** 2 - (o.center[2] - s.center[2]) ** 2, 0.0))
            ax[2].add_patch(plt.Circle(o.center[:2], r, fill=False, color="k", lw=0.8))
        ax[2].set_title(f"ESDF slice z = {s.center[2]:.2f} m (black: true)", fontsize=8)
        ax[2].set_xlabel("x (m)", fontsize=7)
        fig.colorbar(im, ax=ax[2], fraction=0.046)
        for a in ax[:2]:
            a.set_axis_off()
        fig.tight_layout()
        p = os.path.join(out_dir, f"libero_{cond}_obstacle{'s' if cond == 'three' else ''}.png")
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    from .demo import DEMO_KAPPA
    from .figures import denoising_figure
    from .policy import load_pretrained

    # before the 256 px camera closes: closing its GL context first breaks the task's own renderer
    paths.append(str(denoising_figure(task, load_pretrained(), DEMO_KAPPA, os.path.join(out_dir, "libero_denoising.png"),
                                      init=init, seed=seed)))
    cam.close()
    return paths


def run(args: argparse.Namespace) -> int:
    """``nudge bench libero-check``: ``args.task`` (index or name), ``args.figures`` (folder or None)."""
    from .env import LiberoTask

    t0 = time.perf_counter()
    task = LiberoTask(int(args.task) if args.task.isdigit() else args.task)
    print(f"build: {time.perf_counter() - t0:.1f} s ({task.timings})")
    torch.set_num_threads(1)
    for k, v in timings(task).items():
        print(f"time  {k}: {v:.1f} ms")
    for k, v in fk_check(task).items():
        print(f"fk    {k}: max position error {1e3 * v:.3f} mm")
    for k, v in esdf_check(task).items():
        print(f"esdf  {k}: {v:.1f}")
    for k, v in sphere_check(task).items():
        print(f"spheres along rollouts  {k}: {v:.1f}")
    if args.figures:
        print("figures:", figures(task, str(args.figures)))
    task.close()
    return 0
