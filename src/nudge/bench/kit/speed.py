"""What the speed benchmarks in ``benchmarks/`` share: their scenes, the reference they
compare against, and the timing and result-file harness.

Scenes: :func:`one_box` (the sphere-manifold task's kind of obstacle), :func:`table_top`
(five analytic primitives), and the depth-camera table-top of :data:`SPHERES` and
:data:`BOXES` with its exact 640x480 depth frame (:func:`camera_frame`, intrinsics
:data:`K`) and the voxel grids :data:`GRIDS` the ESDF, service and latency benchmarks
build over it. :class:`PkBaseline` is the collision cost computed by pytorch_kinematics
+ autograd. Each benchmark is a script that imports this module, never another benchmark.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

import nudge
from nudge.perception import DepthFrame, PinholeIntrinsics, look_at
from nudge.world import Box, Cylinder, Sphere, Union

__all__ = [
    "BOXES", "CAMERA_EYE", "CAMERA_TARGET", "GRIDS", "K", "SPHERES", "PkBaseline", "bench_args", "camera_frame",
    "one_box", "ray_cast", "ray_hit", "camera_scene", "table_top", "time_call",
    "write_results",
]


# ----------------------------------------------------------------------------- analytic scenes

def one_box() -> Box:
    """A 10 cm box in the arm's workspace, like the sphere-manifold benchmark's obstacle."""
    return Box(center=(0.45, 0.05, 0.40), half_extents=(0.05, 0.05, 0.05))


def table_top() -> Union:
    """A table-top scene: table slab, two boxes, a pole and a ball near the arm."""
    return Union([
        Box(center=(0.5, 0.0, -0.02), half_extents=(0.4, 0.6, 0.02)),
        Box(center=(0.45, 0.1, 0.35), half_extents=(0.05, 0.04, 0.06)),
        Box(center=(0.35, -0.3, 0.2), half_extents=(0.06, 0.06, 0.2)),
        Cylinder(center=(0.6, 0.35, 0.3), radius=0.03, half_height=0.3),
        Sphere(center=(0.4, 0.0, 0.6), radius=0.06),
    ])


class PkBaseline:
    """The Panda's collision cost computed by pytorch_kinematics FK and autograd (the speed baseline).

    ``baseline(q [..., 7])`` returns ``(cost [...], dC/dq [..., 7], order)``, where ``order``
    maps its sphere order to the robot's.
    """

    def __init__(self, robot: nudge.Robot, world, d_safe: float):
        import pytorch_kinematics as pk

        urdf = Path(str(nudge.robot.model._builtin_dir("panda") / "panda.urdf")).read_bytes()
        self.chain = pk.build_chain_from_urdf(urdf).to(dtype=torch.float32)
        self.names = self.chain.get_joint_parameter_names()
        self.world, self.d_safe = world, d_safe
        self.links = sorted(set(robot.sphere_links))
        idx = [[i for i, s in enumerate(robot.spheres) if s.link == link] for link in self.links]
        self.order = torch.tensor([i for ids in idx for i in ids])
        self.centers = [torch.tensor([robot.spheres[i].center for i in ids]) for ids in idx]
        self.radii = robot.sphere_radii.float()[self.order]
        self.arm = [self.names.index(n) for n in robot.joint_names]

    def __call__(self, q: torch.Tensor):
        q = q.detach().requires_grad_(True)
        full = torch.full((*q.shape[:-1], len(self.names)), 0.04)
        full = full.index_copy(-1, torch.tensor(self.arm), q)
        fk = self.chain.forward_kinematics(full.reshape(-1, len(self.names)))
        p = torch.cat([fk[link].transform_points(c).reshape(*q.shape[:-1], -1, 3)
                       for link, c in zip(self.links, self.centers)], dim=-2)
        dist = self.world.distance(p)[0]
        value = torch.relu(self.d_safe - dist + self.radii).pow(2).sum((-1, -2))
        (grad,) = torch.autograd.grad(value.sum(), q)
        return value.detach(), grad, self.order


# ----------------------------------------------------------------------------- the depth-camera table-top

K = PinholeIntrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)  # D435-like
SPHERES = [((0.55, 0.20, 0.12), 0.08), ((0.35, -0.25, 0.06), 0.06)]
BOXES = [((0.50, -0.05, 0.12), (0.06, 0.05, 0.12)), ((0.70, 0.0, 0.05), (0.04, 0.15, 0.05)),
         ((0.5, 0.0, -0.25), (0.8, 0.9, 0.25))]  # last: the table, top at z = 0
GRIDS = {"1.6 x 1.6 x 1.2 m": ((-0.3, -0.8, -0.2), (1.6, 1.6, 1.2)),
         "2 x 2 x 1.5 m": ((-0.5, -1.0, -0.3), (2.0, 2.0, 1.5))}


def camera_scene(spheres=None, boxes=None) -> Union:
    """The depth camera's table-top as analytic SDFs (default :data:`SPHERES` and :data:`BOXES`)."""
    spheres, boxes = SPHERES if spheres is None else spheres, BOXES if boxes is None else boxes
    return Union([Sphere(center=c, radius=r) for c, r in spheres] + [Box(center=c, half_extents=h)
                                                                      for c, h in boxes])


CAMERA_EYE, CAMERA_TARGET = (1.4, 0.0, 0.9), (0.5, 0.0, 0.05)


def camera_frame(stamp: float = 0.0, spheres=None, boxes=None) -> DepthFrame:
    """The benchmarks' 640x480 depth frame of :func:`camera_scene`, exactly ray-cast
    (``spheres`` / ``boxes``: another scene seen by the same camera, default
    :data:`SPHERES` / :data:`BOXES`)."""
    T = look_at(CAMERA_EYE, CAMERA_TARGET)
    return DepthFrame(torch.from_numpy(ray_cast(T.numpy(), spheres, boxes)), K, T, stamp=stamp)


def ray_cast(T: np.ndarray, spheres=None, boxes=None) -> np.ndarray:
    """Exact depth image (z in metres, 0 = no hit) of ``spheres`` ``[(centre, radius)]``
    and axis-aligned ``boxes`` ``[(centre, half extents)]`` (default :data:`SPHERES`,
    :data:`BOXES`) seen by the camera ``T_world_camera`` with intrinsics :data:`K`."""
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d = np.stack(((u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)), -1) @ T[:3, :3].T
    best = ray_hit(T[:3, 3], d, spheres, boxes)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def ray_hit(o: np.ndarray, d: np.ndarray, spheres=None, boxes=None) -> np.ndarray:
    """First hit ``t`` (inf: none) of the rays ``o + t d`` (``o [3]``, ``d [..., 3]``,
    ``t > 0``) with ``spheres`` and axis-aligned ``boxes`` (default :data:`SPHERES`, :data:`BOXES`)."""
    spheres, boxes = SPHERES if spheres is None else spheres, BOXES if boxes is None else boxes
    o, best = np.asarray(o, dtype=np.float64), np.full(d.shape[:-1], np.inf)
    for c, r in spheres:
        oc = o - np.asarray(c)
        a, b, cc = (d * d).sum(-1), 2 * (d @ oc), oc @ oc - r * r
        disc = b * b - 4 * a * cc
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        best = np.minimum(best, np.where((disc >= 0) & (t > 0), t, np.inf))
    for c, h in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (np.asarray(c) - h - o) / d, (np.asarray(c) + h - o) / d
        tmin, tmax = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
        best = np.minimum(best, np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf))
    return best


# ----------------------------------------------------------------------------- harness

def time_call(fn: Callable[[], object], repeats: int, warmup: int = 10, rounds: int = 3) -> float:
    """Wall time of ``fn()`` in milliseconds: the smallest of ``rounds`` medians, each over
    ``repeats`` calls, after ``warmup`` calls. (This machine is a shared VM; the best
    round's median discards rounds slowed by other tenants without trusting one outlier.)"""
    for _ in range(warmup):
        fn()
    medians = []
    for _ in range(rounds):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        medians.append(statistics.median(times))
    return 1e3 * min(medians)


def write_results(out: Path, name: str, record: dict, table: str) -> None:
    """Write ``<name>.json`` (every number) and ``<name>.md`` (table, command, machine)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
    m = record["machine"]
    md = (f"# {name}\n\nCommand: `{record['command']}`  \n"
          f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, "
          f"Python {m['python']}, torch {m['torch']}, {record.get('threads', '?')} thread(s), {m['date']}\n\n"
          f"{table}\n")
    (out / f"{name}.md").write_text(md)
    print(f"wrote {out / (name + '.json')} and {out / (name + '.md')}")


def _results_dir() -> Path:
    """``results/`` beside the running benchmark script (``benchmarks/results`` for the README's commands)."""
    script = getattr(sys.modules.get("__main__"), "__file__", None)
    return (Path(script).resolve().parent if script else Path("benchmarks").resolve()) / "results"


def bench_args(doc: str, argv: list[str] | None, repeats: int = 100) -> argparse.Namespace:
    """The flags every speed benchmark takes; also pins torch to one thread."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smallest case, few repeats, no result files")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile column")
    ap.add_argument("--repeats", type=int, default=repeats, help=f"timed calls per measurement (default {repeats})")
    ap.add_argument("--out", type=Path, default=_results_dir(),
                    help="folder for the result files (default: results/ beside the script)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    return args
