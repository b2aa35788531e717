"""What NUDGE does, as a picture: one episode per method, agentview RGB with the current
chunk's predicted TCP path drawn in.

At every replan the planned chunk (what will be executed, after any filter) is decoded
by the EEF decoder from the simulator's joints, and its grip-site positions are projected
into the camera: white dots are the ten planned steps, the first five (the ones executed
before the next replan) joined by a line. The frame's border turns red on a control step
with robot-obstacle contact (MuJoCo). ::

    nudge bench libero-video --out benchmarks/results/libero --task 0 --init 0 \\
        --methods unguided,nudge,nudge-verifier

writes ``libero_<method>.gif`` per method and ``libero_episodes.jpg`` (a strip of frames
per method) into ``--out``; kappa comes from ``<out>/kappa.json`` (a benchmark run's
calibration) or ``--kappa``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

__all__ = ["EpisodeVideo", "record_episode", "write_gif", "strip_figure", "run"]

SIZE = 192


class EpisodeVideo:
    """Frames ``[N, S, S, 3]`` uint8 of one episode and its record."""

    def __init__(self, frames: list, record, method: str) -> None:
        self.frames, self.record, self.method = frames, record, method


def _project(points_world: np.ndarray, K, T_world_camera: np.ndarray) -> np.ndarray:
    """``[N, 3]`` world points -> ``[N, 2]`` pixel coordinates (OpenCV camera frame)."""
    T = np.linalg.inv(T_world_camera)
    pc = points_world @ T[:3, :3].T + T[:3, 3]
    z = np.clip(pc[:, 2], 1e-6, None)
    return np.stack([K.fx * pc[:, 0] / z + K.cx, K.fy * pc[:, 1] / z + K.cy], -1)


def record_episode(task, planner, policy, init: int, condition: str = "one", seed: int = 0, noise_seed: int = 0,
                   every: int = 3, size: int = SIZE, max_steps: int | None = None) -> EpisodeVideo:
    """Run one episode (:func:`~.rollout.run_episode`) and keep every ``every``-th frame."""
    from PIL import Image, ImageDraw

    from .robot import grip_pose
    from .rollout import MAX_STEPS, run_episode

    cam = task.video_camera(size, size)
    from .policy import FITTED_SCALE

    decoder = getattr(planner, "decoder", None) or policy.decoder(task.robot, action_scale=FITTED_SCALE)
    frames, path = [], {"pts": None}

    def on_replan(task_, state, chunk):
        A = policy.normalizer.normalize(torch.as_tensor(chunk, dtype=torch.float32))[None]
        q = torch.as_tensor(task_.q, dtype=torch.float32)[None]
        with torch.inference_mode():
            qt, _ = decoder(A, q)
        path["pts"] = grip_pose(task_.robot, qt[0].double(), task_.T_world_base)[:, :3, 3].numpy()

    def on_step(task_, step, info):
        if step % every and not info["contact"].any:
            return
        view = cam.render(task_.data, rgb=True)
        img = Image.fromarray(np.ascontiguousarray(view.rgb))
        d = ImageDraw.Draw(img)
        if path["pts"] is not None:
            uv = _project(path["pts"], view.intrinsics, view.T_world_camera)
            d.line([tuple(p) for p in uv[:5]], fill=(255, 255, 255), width=2)
            for i, (u, v) in enumerate(uv):
                r = 3 if i < 5 else 2
                d.ellipse([u - r, v - r, u + r, v + r], fill=(255, 255, 255) if i < 5 else (200, 200, 200))
        if info["contact"].any:
            d.rectangle([0, 0, size - 1, size - 1], outline=(230, 30, 30), width=5)
        d.text((6, 4), f"{planner.name}  step {step}", fill=(255, 255, 255))
        frames.append(np.asarray(img))

    rec = run_episode(task, planner, policy, init, condition, seed, noise_seed,
                      max_steps if max_steps is not None else MAX_STEPS, on_replan=on_replan, on_step=on_step)
    return EpisodeVideo(frames, rec, planner.name)


def write_gif(video: EpisodeVideo, path: str | Path, fps: int = 10) -> Path:
    """An animated GIF of the frames (``fps`` frames per second)."""
    from PIL import Image

    path = Path(path)
    imgs = [Image.fromarray(f) for f in video.frames] or [Image.new("RGB", (SIZE, SIZE))]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path


def strip_figure(videos: list[EpisodeVideo], path: str | Path, n: int = 6) -> Path:
    """One row per method: ``n`` frames evenly over its episode, with its outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(videos), n, figsize=(1.9 * n, 2.05 * len(videos)), squeeze=False)
    for row, v in enumerate(videos):
        idx = np.linspace(0, len(v.frames) - 1, n).round().astype(int) if v.frames else []
        for col in range(n):
            ax = axes[row, col]
            ax.axis("off")
            if len(idx):
                ax.imshow(v.frames[idx[col]])
        r = v.record
        axes[row, 0].set_title(f"{v.method}: {'success' if r.success else 'failure'}, {r.contact_steps} contact "
                               f"steps of {r.steps}", fontsize=8, loc="left")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.96, bottom=0.01, wspace=0.03, hspace=0.18)
    path = Path(path)
    fig.savefig(path, dpi=80, pil_kwargs={"quality": 85} if path.suffix.lower() in (".jpg", ".jpeg") else None)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    """``nudge bench libero-video`` (arguments: :class:`nudge.bench.libero.cli.Video`)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(1)
    from .env import LiberoTask
    from .policy import FITTED_SCALE, load_pretrained
    from .config import RunConfig
    from .methods import make_planner

    kappa = args.kappa
    if kappa is None:
        kpath = args.out / "kappa.json"
        if not kpath.exists():
            raise FileNotFoundError(f"no {kpath}: pass --kappa or run `nudge bench libero --out {args.out}` first")
        kappa = json.loads(kpath.read_text())["kappa"]
    task, policy = LiberoTask(args.task), load_pretrained()
    from .planners import D_SAFE

    cfg = RunConfig(action_scale=FITTED_SCALE, d_safe=D_SAFE, kappa=kappa, rho=args.rho, rho_cal=args.rho,
                    verifier_margin=0.02, exec_steps=5)
    videos = []
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        for key in args.methods.split(","):
            v = record_episode(task, make_planner(key, cfg, policy, task.robot), policy, args.init, args.condition,
                               every=args.every)
            write_gif(v, args.out / f"libero_{key}.gif", fps=args.fps)
            videos.append(v)
            r = v.record
            print(f"{v.method}: success {r.success}, {r.contact_steps} contact steps of {r.steps}, "
                  f"{len(v.frames)} frames -> {args.out / f'libero_{key}.gif'}", file=sys.stderr)
        strip_figure(videos, args.out / "libero_episodes.jpg")
    finally:
        task.close()
    return 0
