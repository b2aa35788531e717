"""Voxel ESDF: one 640x480 depth frame to a signed distance grid, end to end, vs scipy's EDT;
its accuracy against exact distances; and the incremental update.

Speed. Ours: ``VoxelESDF.from_depth`` (filtering, back-projection, band-limited distance to
the sensed surface, camera-ray sign), timed end to end from the raw depth image.
Baseline: scipy's signed EDT on the same grid in the same run, ``distance_transform_edt``
twice (outside and inside of the occupancy of the same back-projected points; the
occupancy is given to scipy for free, so the ratio is conservative). Also timed: the
exact splat variant (the CUDA default, here on CPU), and a 3,000-point query with
gradients (Panda sphere centres along a 50-step chunk, and uniform random points), next
to an analytic 5-primitive Union for scale. Depth comes from an exact ray caster of a
table-top scene of boxes and spheres.

Accuracy, measured in the same run, at random free-space points 1-15 cm from the
surfaces, against the closed-form distance and its gradient: (a) ``from_points`` on
samples every 4 mm on three floating boxes; (b) ``from_depth`` on MuJoCo-rendered depth of
the benchmark scene (skipped, with the reason printed, where MuJoCo or EGL is missing),
at points the camera sees as free whose nearest surface point the camera sees. Rows: ours
(edt, splat), the old rule (scipy EDT of the occupancy, i.e. distance to occupied voxel
centres, minus half a voxel) and a ceiling (exact distances at the voxel centres, same
trilinear interpolation: what the grid can reach at best).

Incremental: ``IncrementalESDF.update`` of a frame where one sphere moved 3 cm, against
the full ``from_depth`` of that frame (the two maps are checked equal).

Run (one CPU thread, as SPEC section 8 states)::

    python benchmarks/bench_esdf.py            # both grids, writes benchmarks/results/
    python benchmarks/bench_esdf.py --quick    # CI smoke run, prints only
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial import cKDTree

import nudge
from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import (BOXES, CAMERA_EYE, CAMERA_TARGET, GRIDS, K, SPHERES, bench_args, camera_frame,
                                   camera_scene, ray_hit, time_call, write_results)
from nudge.perception import DepthFilter, DepthFrame, depth_to_points, frames_to_points, look_at
from nudge.world import IncrementalESDF, VoxelESDF
from nudge.world.distance_transform import voxelize

# Accuracy scene (a): three floating boxes (centre, half extents), sampled every 4 mm.
ACC_BOXES = [((0.4, 0.0, 0.3), (0.05, 0.08, 0.06)), ((0.6, 0.25, 0.25), (0.1, 0.04, 0.1)),
             ((0.3, -0.3, 0.4), (0.07, 0.07, 0.03))]
ACC_ORIGIN, ACC_SHAPE, ACC_VOXEL, ACC_BAND, ACC_STEP = (0.1, -0.5, 0.0), (40, 50, 35), 0.02, 0.16, 0.004
NEAR, FAR = 0.01, 0.15  # query points lie this far (metres) from the nearest surface
FOOT_TOL = 0.005  # depth accuracy: a depth pixel's point this near (metres) the nearest surface point


def scipy_signed_edt(occupied: np.ndarray, voxel_size: float) -> np.ndarray:
    """The baseline: exact signed EDT of an occupancy grid (outside minus inside)."""
    return (ndimage.distance_transform_edt(~occupied, sampling=voxel_size)
            - ndimage.distance_transform_edt(occupied, sampling=voxel_size))


def query_points(robot) -> torch.Tensor:
    """3,000 Panda sphere centres along a 50-step joint-space chunk (float32, world = base)."""
    s = torch.linspace(0, 1, 50, dtype=torch.float64)[:, None]
    q0 = torch.tensor([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], dtype=torch.float64)
    q1 = torch.tensor([0.8, 0.2, 0.1, -1.6, 0.1, 1.8, 0.3], dtype=torch.float64)
    return robot.sphere_centers(q0 + s * (q1 - q0)).reshape(-1, 3)[:3000].float()


def occupancy(points: torch.Tensor, origin, shape, voxel_size: float) -> np.ndarray:
    """The voxels holding at least one of ``points`` (NaN rows and points outside ignored)."""
    flat, _, _, keep = voxelize(points, torch.tensor(origin, dtype=torch.float64), tuple(shape), voxel_size)
    occ = torch.zeros(math.prod(shape), dtype=torch.bool)
    occ[flat[keep]] = True
    return occ.reshape(shape).numpy()


def depth_occupancy(frame: DepthFrame, origin, shape, voxel_size: float) -> np.ndarray:
    """The occupancy of the points ``from_depth`` back-projects from ``frame`` (same filter and stride)."""
    lo = [float(x) for x in origin]
    pts, _ = frames_to_points([frame], DepthFilter(), stride="auto", voxel_size=voxel_size,
                              box=(lo, [o + n * voxel_size for o, n in zip(lo, shape)]))
    return occupancy(pts, origin, shape, voxel_size)


def old_rule(occ: np.ndarray, origin, voxel_size: float, band: float, inside: np.ndarray | None = None) -> VoxelESDF:
    """The map before sites: distance to the nearest occupied voxel centre (scipy's EDT of
    the occupancy), signed by ``inside`` (the carving sign, for depth), minus half a voxel,
    ``band`` beyond the band."""
    d = ndimage.distance_transform_edt(~occ, sampling=voxel_size)
    signed = np.where(inside, -d, d) if inside is not None else d
    phi = np.where(d < band, signed - 0.5 * voxel_size, band)
    return VoxelESDF(torch.from_numpy(phi).float(), origin, voxel_size, band=band)


def box_samples(center, half, step: float) -> np.ndarray:
    """Points every ``step`` on the six faces of an axis-aligned box (edges included)."""
    axes = [np.linspace(-h, h, int(round(2 * h / step)) + 1) for h in half]
    faces = []
    for a in range(3):
        b, c = [i for i in range(3) if i != a]
        U, V = np.meshgrid(axes[b], axes[c], indexing="ij")
        for sign in (-1.0, 1.0):
            P = np.empty((U.size, 3))
            P[:, a], P[:, b], P[:, c] = sign * half[a], U.ravel(), V.ravel()
            faces.append(P)
    return np.unique(np.concatenate(faces), axis=0) + np.asarray(center)


def boxes_distance(P: np.ndarray, boxes) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance ``[N]`` from points outside all ``boxes`` to their union, and its
    gradient ``[N, 3]`` (NaN distance for a point inside a box)."""
    best, grad = np.full(len(P), np.inf), np.zeros_like(P)
    for c, h in boxes:
        c, h = np.asarray(c), np.asarray(h)
        v = P - np.clip(P, c - h, c + h)
        d = np.linalg.norm(v, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = v / d[:, None]
        closer = d < best
        best, grad = np.where(closer, d, best), np.where(closer[:, None], g, grad)
    return np.where(best > 0, best, np.nan), grad


def centre_box(origin, shape, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The box between the first and last voxel centres (where interpolation sees no padding)."""
    lo = np.asarray(origin) + 0.5 * voxel_size
    return lo, lo + (np.asarray(shape) - 1) * voxel_size


def sample_queries(n: int, lo, hi, truth, keep=None, seed: int = 0):
    """``n`` uniform points in ``[lo, hi]`` whose true distance is in ``[NEAR, FAR]`` (and
    ``keep(P, d, g)``), with that distance and gradient (rejection sampling)."""
    rng = np.random.default_rng(seed)
    out, total = [], 0
    while total < n:
        P = rng.uniform(lo, hi, size=(max(4 * n, 100_000), 3))
        d, g = truth(P)
        ok = (d >= NEAR) & (d <= FAR)
        if keep is not None:
            ok[ok] = keep(P[ok], d[ok], g[ok])
        out.append((P[ok], d[ok], g[ok]))
        total += int(ok.sum())
    P, d, g = (np.concatenate(x)[:n] for x in zip(*out))
    return P, d, g


def accuracy(name: str, esdf: VoxelESDF, P: np.ndarray, d_true: np.ndarray, g_true: np.ndarray) -> dict:
    """Signed error (map minus truth) and gradient direction of ``esdf`` at ``P``."""
    with torch.inference_mode():
        d, g = esdf.distance(torch.from_numpy(P))
    err, g = d.numpy() - d_true, g.numpy()
    cos = (g * g_true).sum(-1) / np.maximum(np.linalg.norm(g, axis=-1), 1e-12)
    return dict(map=name, mean_mm=1e3 * float(err.mean()), min_mm=1e3 * float(err.min()),
                max_mm=1e3 * float(err.max()), within_voxel=100 * float((np.abs(err) <= esdf.voxel_size).mean()),
                within_5mm=100 * float((np.abs(err) <= 0.005).mean()),
                grad_20deg=100 * float((cos >= math.cos(math.radians(20))).mean()))


ACC_COLS = [("map", "map"), ("mean signed error (mm)", "mean_mm"), ("min error (mm)", "min_mm"),
            ("max error (mm)", "max_mm"), ("% within one voxel", "within_voxel"), ("% within 5 mm", "within_5mm"),
            ("gradient % within 20 deg", "grad_20deg")]


def print_accuracy(title: str, rows: list[dict]) -> str:
    table = markdown_table(rows, ACC_COLS, floats="{:.2f}")
    print(f"\n{title}\n{table}")
    return table


def box_accuracy(n_queries: int) -> tuple[list[dict], dict]:
    """Accuracy table (a): ``from_points`` on the floating boxes (module doc)."""
    samples = np.concatenate([box_samples(c, h, ACC_STEP) for c, h in ACC_BOXES])
    pts = torch.from_numpy(samples)
    kw = dict(voxel_size=ACC_VOXEL, band=ACC_BAND)
    maps = {"ours, edt": VoxelESDF.from_points(pts, ACC_ORIGIN, ACC_SHAPE, method="edt", **kw),
            "ours, splat": VoxelESDF.from_points(pts, ACC_ORIGIN, ACC_SHAPE, method="splat", **kw),
            "old rule (scipy EDT to occupied centres - half voxel)":
                old_rule(occupancy(pts, ACC_ORIGIN, ACC_SHAPE, ACC_VOXEL), ACC_ORIGIN, ACC_VOXEL, ACC_BAND)}
    X = maps["ours, edt"].centers().reshape(-1, 3).numpy()
    d_sites, _ = cKDTree(samples).query(X)
    exact = torch.from_numpy(np.minimum(d_sites, ACC_BAND).reshape(ACC_SHAPE)).float()
    maps["ceiling (exact distance to the samples at voxel centres)"] = VoxelESDF(exact, ACC_ORIGIN, ACC_VOXEL,
                                                                                 band=ACC_BAND)
    lo, hi = centre_box(ACC_ORIGIN, ACC_SHAPE, ACC_VOXEL)
    blo = np.min([np.subtract(c, h) for c, h in ACC_BOXES], 0) - FAR
    bhi = np.max([np.add(c, h) for c, h in ACC_BOXES], 0) + FAR
    P, d, g = sample_queries(n_queries, np.maximum(lo, blo), np.minimum(hi, bhi),
                             lambda P: boxes_distance(P, ACC_BOXES))
    rows = [accuracy(name, m, P, d, g) for name, m in maps.items()]
    meta = dict(samples=int(len(samples)), sample_step=ACC_STEP, queries=int(len(P)), origin=ACC_ORIGIN,
                shape=ACC_SHAPE, voxel_size=ACC_VOXEL, band=ACC_BAND, near=NEAR, far=FAR)
    return rows, meta


# ----------------------------------------------------------------------------- MuJoCo depth

_RENDER = """
import sys, numpy as np, mujoco
xml, out = open(sys.argv[1]).read(), sys.argv[2]
m = mujoco.MjModel.from_xml_string(xml)
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, %d, %d)
r.enable_depth_rendering()
r.update_scene(d, camera="cam")
depth = np.array(r.render(), dtype=np.float32)
np.savez(out, depth=depth, far=m.vis.map.zfar * m.stat.extent, xpos=d.cam_xpos[0], xmat=d.cam_xmat[0])
""" % (K.height, K.width)


def _scene_xml(T: np.ndarray) -> str:
    """The benchmark scene (:data:`SPHERES`, :data:`BOXES`) and its camera as MJCF (fine sphere tessellation)."""
    geoms = [f'<geom type="sphere" pos="{c[0]} {c[1]} {c[2]}" size="{r}"/>' for c, r in SPHERES]
    geoms += [f'<geom type="box" pos="{c[0]} {c[1]} {c[2]}" size="{h[0]} {h[1]} {h[2]}"/>' for c, h in BOXES]
    x, y, e = T[:3, 0], -T[:3, 1], T[:3, 3]  # MuJoCo cameras: x right, y up, looking along -z
    fovy = math.degrees(2 * math.atan((K.height / 2) / K.fy))
    cam = (f'<camera name="cam" pos="{e[0]} {e[1]} {e[2]}" fovy="{fovy}" '
           f'xyaxes="{x[0]} {x[1]} {x[2]} {y[0]} {y[1]} {y[2]}"/>')
    return (f'<mujoco><statistic extent="1" center="0.5 0 0"/><visual><global offwidth="{K.width}" '
            f'offheight="{K.height}"/><map znear="0.05" zfar="4"/><quality numslices="128" numstacks="64"/>'
            f'</visual><worldbody>{"".join(geoms)}{cam}</worldbody></mujoco>')


def mujoco_frame() -> tuple[DepthFrame | None, str]:
    """The benchmark camera's depth rendered by MuJoCo offscreen (EGL), in a child process
    (MUJOCO_GL must be set before mujoco is first imported); ``(None, reason)`` if unavailable."""
    if importlib.util.find_spec("mujoco") is None:
        return None, "mujoco is not installed"
    T = look_at(CAMERA_EYE, CAMERA_TARGET).numpy()
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "scene.xml").write_text(_scene_xml(T))
        env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
        try:
            res = subprocess.run([sys.executable, "-c", _RENDER, str(Path(tmp) / "scene.xml"),
                                  str(Path(tmp) / "depth.npz")], env=env, capture_output=True, text=True,
                                 timeout=120)
        except (OSError, subprocess.TimeoutExpired) as e:
            return None, f"MuJoCo offscreen rendering failed: {e}"
        if res.returncode != 0:
            return None, f"MuJoCo offscreen (EGL) rendering unavailable: {res.stderr.strip()[-300:]}"
        out = np.load(Path(tmp) / "depth.npz")
        depth = out["depth"].copy()
        depth[depth > 0.9 * float(out["far"])] = 0.0  # background (far plane) = no return
        T_mj = np.eye(4)
        T_mj[:3, :3] = out["xmat"].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # MuJoCo camera -> OpenCV
        T_mj[:3, 3] = out["xpos"]
    return DepthFrame(torch.from_numpy(depth), K, torch.from_numpy(T_mj), stamp=0.0), ""


def seen(T: np.ndarray, X: np.ndarray, tol: float) -> np.ndarray:
    """Which points ``X [N, 3]`` the camera ``T`` sees: in the image, and nothing of the
    scene on the ray before them (``tol`` metres: a point on the surface counts as seen)."""
    o, R = T[:3, 3], T[:3, :3]
    c = (X - o) @ R
    z = np.maximum(c[:, 2], 1e-9)
    u, v = K.fx * c[:, 0] / z + K.cx, K.fy * c[:, 1] / z + K.cy
    inside = (c[:, 2] > 0) & (u >= -0.5) & (u < K.width - 0.5) & (v >= -0.5) & (v < K.height - 0.5)
    dist = np.linalg.norm(X - o, axis=-1)
    t = ray_hit(o, (X - o) / dist[:, None])
    return inside & (t >= dist - tol)


def depth_accuracy(n_queries: int, grid) -> tuple[list[dict] | None, dict]:
    """Accuracy table (b): ``from_depth`` on MuJoCo-rendered depth (module doc)."""
    frame, why = mujoco_frame()
    if frame is None:
        print(f"\nMuJoCo depth accuracy skipped: {why}")
        return None, dict(skipped=why)
    origin, extent = grid
    scene = camera_scene()
    P_frame = depth_to_points(frame).double()
    backproj = scene.distance(P_frame)[0].abs().numpy()
    kw = dict(extent=extent, voxel_size=ACC_VOXEL, band=ACC_BAND)
    edt = VoxelESDF.from_depth(frame, origin, method="edt", **kw)
    maps = {"ours, edt": edt, "ours, splat": VoxelESDF.from_depth(frame, origin, method="splat", **kw),
            "old rule (scipy EDT to occupied centres - half voxel)":
                old_rule(depth_occupancy(frame, origin, edt.shape, ACC_VOXEL), origin, ACC_VOXEL, ACC_BAND,
                         inside=(edt.values < 0).numpy())}
    X = edt.centers().reshape(-1, 3)
    exact = scene.distance(X)[0].reshape(edt.shape).float()
    maps["ceiling (exact scene SDF at voxel centres)"] = VoxelESDF(exact, origin, ACC_VOXEL, band=ACC_BAND)
    T = look_at(CAMERA_EYE, CAMERA_TARGET).numpy()
    lo, hi = centre_box(origin, edt.shape, ACC_VOXEL)
    g_lo, g_hi = np.asarray(origin), np.asarray(origin) + np.asarray(edt.shape) * ACC_VOXEL

    def truth(P):
        d, g = scene.distance(torch.from_numpy(P))
        return d.numpy(), g.numpy()

    pixels = cKDTree(depth_to_points(frame, DepthFilter(flying_threshold=0.0)).numpy())

    def keep(P, d, g):  # seen free; the nearest surface point inside the grid, seen, and sampled
        foot = P - d[:, None] * g
        ok = ((foot >= g_lo) & (foot <= g_hi)).all(-1) & seen(T, P, 0.0) & seen(T, foot, 1e-3)
        ok[ok] = np.isfinite(pixels.query(foot[ok], distance_upper_bound=FOOT_TOL)[0])
        return ok

    P, d, g = sample_queries(n_queries, lo, hi, truth, keep)
    rows = [accuracy(name, m, P, d, g) for name, m in maps.items()]
    meta = dict(renderer="MuJoCo offscreen (EGL)", depth=f"{K.width}x{K.height}", queries=int(len(P)),
                origin=origin, extent=extent, voxel_size=ACC_VOXEL, band=ACC_BAND, near=NEAR, far=FAR,
                backprojection_error_mm=dict(median=1e3 * float(np.median(backproj)),
                                             p99=1e3 * float(np.quantile(backproj, 0.99)),
                                             max=1e3 * float(backproj.max())),
                restricted_to=f"free points the camera sees whose nearest surface point lies in the grid, is seen "
                              f"(no surface on the ray before it) and is sampled (a depth pixel's point within "
                              f"{FOOT_TOL * 1e3:.0f} mm: excludes faces seen edge-on)")
    print(f"\nMuJoCo depth: back-projected points off the true surface by median "
          f"{meta['backprojection_error_mm']['median']:.2f} mm, p99 {meta['backprojection_error_mm']['p99']:.2f} mm")
    return rows, meta


# ----------------------------------------------------------------------------- incremental

def incremental_row(name: str, origin, extent, repeats: int, depth_filter: DepthFilter | None = None) -> dict:
    """``IncrementalESDF.update`` of a frame where the first sphere moved 3 cm vs the full
    ``from_depth`` of that frame (equal maps, checked)."""
    moved = [((c[0], c[1] + 0.03, c[2]), r) if i == 0 else (c, r) for i, (c, r) in enumerate(SPHERES)]
    frames = [camera_frame(stamp=0.0), camera_frame(stamp=1.0, spheres=moved)]
    kw = dict(extent=extent, voxel_size=0.02, depth_filter=depth_filter)
    flt = "default" if depth_filter is None else f"flying_threshold={depth_filter.flying_threshold:g}"
    inc = IncrementalESDF(origin, **kw)
    inc.update(frames[0])

    def check(k: int) -> None:
        full = VoxelESDF.from_depth(frames[k], origin, **kw)
        if not torch.equal(inc.map.values, full.values):
            diff = (inc.map.values - full.values).abs()
            raise RuntimeError(f"IncrementalESDF.update differs from VoxelESDF.from_depth on {name}: "
                               f"{int((diff > 0).sum())} voxels, max |difference| {float(diff.max()):.3g} m")

    inc.update(frames[1])
    info = inc.last
    check(1)
    state = [1]

    stamp = [1.0]

    def step():  # every call: the sphere moves 3 cm (there and back), in a newer frame
        state[0] ^= 1
        stamp[0] += 1.0
        inc.update(dataclasses.replace(frames[state[0]], stamp=stamp[0]))

    t_inc = time_call(step, repeats, warmup=2)
    check(state[0])
    t_full = time_call(lambda: VoxelESDF.from_depth(frames[1], origin, **kw), repeats, warmup=2)
    row = dict(grid=name, shape="x".join(map(str, inc.shape)), moved="sphere 0, 3 cm along y", depth_filter=flt,
               region=f"{info.region[0]}-{info.region[1]}", fraction=100 * info.fraction, recomputed=info.voxels,
               full_update=info.full, incremental_ms=t_inc, full_ms=t_full, speedup=t_full / t_inc, equal=True)
    print(f"{name:18s} ({flt}) incremental update {t_inc:7.2f} ms vs full from_depth {t_full:7.2f} ms  "
          f"x{row['speedup']:.1f}   recomputed {row['fraction']:.1f}% of the grid ({info.voxels} voxels, "
          f"box {row['region']}); maps equal")
    return row


def main(argv: list[str] | None = None) -> None:
    args = bench_args(__doc__, argv, repeats=100)
    repeats = 10 if args.quick else args.repeats
    n_queries = 20_000 if args.quick else 200_000
    frame = camera_frame()
    robot = nudge.load_robot("panda")
    P_robot = query_points(robot)
    analytic = camera_scene()
    rows, inc_rows = [], []
    grids = list(GRIDS.items())[:1] if args.quick else list(GRIDS.items())
    for name, (origin, extent) in grids:
        build = lambda: VoxelESDF.from_depth(frame, origin, extent=extent, voxel_size=0.02)
        esdf = build()
        occ = depth_occupancy(frame, origin, esdf.shape, 0.02)
        t_ours = time_call(build, repeats, warmup=3)
        t_splat = time_call(lambda: VoxelESDF.from_depth(frame, origin, extent=extent, method="splat"),
                            max(3, repeats // 10), warmup=1)
        t_scipy = time_call(lambda: scipy_signed_edt(occ, 0.02), max(3, repeats // 5), warmup=1)
        lo = torch.tensor(origin)
        P_rand = torch.rand(3000, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor(extent) + lo
        with torch.inference_mode():
            t_q_robot = time_call(lambda: esdf.distance(P_robot), repeats * 10)
            t_q_rand = time_call(lambda: esdf.distance(P_rand), repeats * 10)
            t_q_analytic = time_call(lambda: analytic.distance(P_robot), repeats * 10)
        row = dict(grid=name, shape="x".join(map(str, esdf.shape)), voxels=int(np.prod(esdf.shape)),
                   build_ms=t_ours, splat_ms=t_splat, scipy_ms=t_scipy, speedup=t_scipy / t_ours,
                   query_robot_ms=t_q_robot, query_random_ms=t_q_rand, query_analytic_ms=t_q_analytic,
                   in_band_voxels=int((esdf.values < esdf.band).sum()))
        rows.append(row)
        print(f"{name:18s} {row['shape']:10s} build {t_ours:7.2f} ms (splat {t_splat:7.2f})  scipy signed EDT "
              f"{t_scipy:7.2f} ms  x{row['speedup']:.1f}   query 3000 pts: robot {t_q_robot:.3f} ms, random "
              f"{t_q_rand:.3f} ms (analytic Union {t_q_analytic:.3f} ms)")
        for flt in (None, DepthFilter(flying_threshold=0.0)):
            inc_rows.append(incremental_row(name, origin, extent, max(3, repeats // 5), flt))
    cols = [("grid", "grid"), ("shape", "shape"), ("ESDF from depth, end to end (ms)", "build_ms"),
            ("scipy signed EDT (ms)", "scipy_ms"), ("speed-up", "speedup"), ("splat variant (ms)", "splat_ms"),
            ("query 3000 robot pts (ms)", "query_robot_ms"), ("query 3000 random pts (ms)", "query_random_ms"),
            ("analytic 5-primitive query (ms)", "query_analytic_ms")]
    table = markdown_table(rows, cols)
    print(table)
    inc_cols = [("grid", "grid"), ("shape", "shape"), ("change", "moved"), ("depth filter", "depth_filter"),
                ("recomputed box (voxels)", "region"),
                ("recomputed (% of grid)", "fraction"), ("IncrementalESDF.update (ms)", "incremental_ms"),
                ("full from_depth (ms)", "full_ms"), ("speed-up", "speedup")]
    inc_table = markdown_table(inc_rows, inc_cols)
    print(inc_table)

    box_rows, box_meta = box_accuracy(n_queries)
    box_title = (f"Accuracy (a), measured in the same run: from_points on {box_meta['samples']:,} samples every 4 mm "
                 f"on 3 floating boxes, grid {'x'.join(map(str, ACC_SHAPE))} at {ACC_VOXEL * 1e3:.0f} mm, band "
                 f"{ACC_BAND} m; {box_meta['queries']:,} random points {NEAR * 100:.0f}-{FAR * 100:.0f} cm from the "
                 f"boxes, error = map - exact distance")
    box_table = print_accuracy(box_title, box_rows)
    depth_rows, depth_meta = depth_accuracy(n_queries, grids[0][1])
    if depth_rows is not None:
        depth_title = (f"Accuracy (b), measured in the same run: from_depth on MuJoCo-rendered {K.width}x{K.height} "
                       f"depth of the benchmark scene, grid {grids[0][0]} at {ACC_VOXEL * 1e3:.0f} mm, band "
                       f"{ACC_BAND} m; {depth_meta['queries']:,} random free points {NEAR * 100:.0f}-"
                       f"{FAR * 100:.0f} cm from the surfaces, restricted to points the camera sees as free whose "
                       f"nearest surface point it sees and samples (a depth pixel within {FOOT_TOL * 1e3:.0f} mm; the "
                       f"hidden sides of objects are not measured); back-projected depth off the "
                       f"true surface by median {depth_meta['backprojection_error_mm']['median']:.2f} mm, p99 "
                       f"{depth_meta['backprojection_error_mm']['p99']:.2f} mm")
        depth_table = print_accuracy(depth_title, depth_rows)
    else:
        depth_table = f"Accuracy (b) skipped: {depth_meta['skipped']}"
    if not args.quick:
        record = dict(command="python benchmarks/bench_esdf.py", machine=machine_info(), threads=1,
                      depth=f"{K.width}x{K.height}", voxel_size=0.02, band=0.10, rows=rows, incremental=inc_rows,
                      accuracy_boxes=dict(meta=box_meta, rows=box_rows),
                      accuracy_depth=dict(meta=depth_meta, rows=depth_rows))
        md = (f"{table}\n\nIncremental: one sphere moved 3 cm, `IncrementalESDF.update` vs the full "
              f"`VoxelESDF.from_depth` of the same frame (maps checked equal with `torch.equal`), with the default "
              f"depth filter and with its flying-pixel filter off (silhouette pixels that the filter drops in one "
              f"frame and keeps in the other change validity, and the box then spans their whole rays)."
              f"\n\n{inc_table}"
              f"\n\n{box_title}.\n\n{box_table}\n\n"
              + (f"{depth_title}.\n\n{depth_table}" if depth_rows is not None else depth_table))
        write_results(args.out, "bench_esdf", record, md)


if __name__ == "__main__":
    main()
