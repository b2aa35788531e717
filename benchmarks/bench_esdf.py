"""Voxel ESDF: one 640x480 depth frame to a signed distance grid, end to end, vs scipy's EDT.

Ours: ``VoxelESDF.from_depth`` (filtering, back-projection, band-limited exact EDT,
camera-ray sign), timed end to end from the raw depth image. Baseline: scipy's signed
EDT on the same grid in the same run, ``distance_transform_edt`` twice (outside and
inside of the occupancy our map produced; the occupancy is given to scipy for free, so
the ratio is conservative). Also timed: the sub-voxel splat variant (the CUDA default,
here on CPU), and a 3,000-point query with gradients (Panda sphere centres along a
50-step chunk, and uniform random points), next to an analytic 5-primitive Union for
scale. Depth comes from an exact ray caster of a table-top scene of boxes and spheres.

Run (one CPU thread, as SPEC section 8 states)::

    python benchmarks/bench_esdf.py            # both grids, writes benchmarks/results/
    python benchmarks/bench_esdf.py --quick    # CI smoke run, prints only
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

import nudge
from nudge.bench.scenes import (GRIDS, K, bench_args, camera_frame, camera_scene, machine_info, markdown_table,
                                time_call, write_results)
from nudge.world import VoxelESDF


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


def main(argv: list[str] | None = None) -> None:
    args = bench_args(__doc__, argv, repeats=100)
    repeats = 10 if args.quick else args.repeats
    frame = camera_frame()
    robot = nudge.load_robot("panda")
    P_robot = query_points(robot)
    analytic = camera_scene()
    rows = []
    grids = list(GRIDS.items())[:1] if args.quick else list(GRIDS.items())
    for name, (origin, extent) in grids:
        build = lambda: VoxelESDF.from_depth(frame, origin, extent=extent, voxel_size=0.02)
        esdf = build()
        occ = (esdf.values <= 0).numpy()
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
    cols = [("grid", "grid"), ("shape", "shape"), ("ESDF from depth, end to end (ms)", "build_ms"),
            ("scipy signed EDT (ms)", "scipy_ms"), ("speed-up", "speedup"), ("splat variant (ms)", "splat_ms"),
            ("query 3000 robot pts (ms)", "query_robot_ms"), ("query 3000 random pts (ms)", "query_random_ms"),
            ("analytic 5-primitive query (ms)", "query_analytic_ms")]
    table = markdown_table(rows, cols)
    print(table)
    if not args.quick:
        record = dict(command="python benchmarks/bench_esdf.py", machine=machine_info(), threads=1,
                      depth=f"{K.width}x{K.height}", voxel_size=0.02, band=0.10, rows=rows)
        write_results(args.out, "bench_esdf", record, table)


if __name__ == "__main__":
    main()
