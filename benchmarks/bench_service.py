"""Live ESDF service: capture-to-map latency over loopback ZMQ, vs the in-process build.

A camera in this process sends 640x480 depth frames at 30 Hz (stamped at capture) to a
``nudge serve-esdf`` server process (one torch thread); the policy side's
``EsdfClient`` receives the snapshots. Measured per snapshot: the latency from the
frame's capture stamp until the map is ready for queries in this process
(``Snapshot.latency_s``: depth transfer, build, publish, parse, grid padding). Baseline
in the same run: ``VoxelESDF.from_depth`` of the same frame in this process, the build
the server does, so the ratio is the cost of running it as a service. Also measured:
what the control loop pays per step, ``LiveWorld.refresh()`` while updates arrive.

Run::

    python benchmarks/bench_service.py            # 90 frames, writes benchmarks/results/
    python benchmarks/bench_service.py --quick    # CI smoke run, 15 frames, prints only
"""

from __future__ import annotations

import socket
import statistics
import subprocess
import sys
import time

from nudge.bench.scenes import GRIDS, bench_args, camera_frame, machine_info, markdown_table, time_call, write_results
from nudge.world import DepthFrame, DepthSender, EsdfClient, LiveWorld, VoxelESDF

GRID = "1.6 x 1.6 x 1.2 m"
FPS = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def main(argv: list[str] | None = None) -> None:
    args = bench_args(__doc__, argv, repeats=90)
    n_frames = 15 if args.quick else args.repeats
    origin, extent = GRIDS[GRID]
    frame = camera_frame()
    K, T, depth = frame.intrinsics, frame.T_world_camera, frame.depth
    t_build = time_call(lambda: VoxelESDF.from_depth(frame, origin, extent=extent), 20, warmup=3)

    frames_addr, snaps_addr = (f"tcp://127.0.0.1:{free_port()}" for _ in range(2))
    server = subprocess.Popen([sys.executable, "-m", "nudge.cli", "serve-esdf", "--frames", frames_addr,
                               "--snapshots", snaps_addr, "--origin", *map(str, origin), "--extent",
                               *map(str, extent), "--threads", "1"], stdout=subprocess.DEVNULL)
    camera, client = DepthSender(frames_addr), EsdfClient(snaps_addr, timeout_s=0.0, max_age_s=1.0)
    world = LiveWorld(client)
    latencies: dict[int, float] = {}
    refresh_s: list[float] = []
    try:
        t_end = time.monotonic() + 30.0  # warm-up: until the first map arrives
        while not world.refresh().ok and time.monotonic() < t_end:
            camera.send(DepthFrame(depth, K, T, stamp=time.time()))
            time.sleep(0.05)
        if not world.current.ok:
            raise SystemExit(f"no map from the server: {world.current.reason}")
        first = world.current.seq
        sent, t_next = 0, time.monotonic()
        while sent < n_frames or time.monotonic() < t_next + 0.3:
            now = time.monotonic()
            if sent < n_frames and now >= t_next:
                sent += camera.send(DepthFrame(depth, K, T, stamp=time.time()))
                t_next += 1.0 / FPS
            t0 = time.perf_counter()
            s = world.refresh()  # what one control step pays
            refresh_s.append(time.perf_counter() - t0)
            if s.ok and s.seq > first:
                latencies.setdefault(s.seq, s.latency_s)
            time.sleep(0.001)  # a 1 kHz control loop
    finally:
        camera.close()
        client.close()
        server.terminate()
        server.wait(10)
    lat = [1e3 * x for x in latencies.values()]
    row = dict(grid=GRID, frames_sent=sent, snapshots=len(lat), build_ms=t_build,
               latency_median_ms=statistics.median(lat), latency_p90_ms=percentile(lat, 90),
               latency_max_ms=max(lat), overhead=statistics.median(lat) / t_build,
               refresh_median_us=1e6 * statistics.median(refresh_s), refresh_p99_us=1e6 * percentile(refresh_s, 99))
    print(f"{GRID}: in-process build {t_build:.2f} ms; capture -> ready in the client: median "
          f"{row['latency_median_ms']:.2f} ms (x{row['overhead']:.2f}), p90 {row['latency_p90_ms']:.2f} ms, "
          f"max {row['latency_max_ms']:.2f} ms; {len(lat)} snapshots of {sent} frames; refresh() median "
          f"{row['refresh_median_us']:.1f} us, p99 {row['refresh_p99_us']:.1f} us")
    cols = [("grid", "grid"), ("in-process build (ms)", "build_ms"),
            ("capture to ready, median (ms)", "latency_median_ms"), ("ratio to build", "overhead"),
            ("p90 (ms)", "latency_p90_ms"), ("max (ms)", "latency_max_ms"), ("frames sent", "frames_sent"),
            ("snapshots", "snapshots"), ("refresh() median (us)", "refresh_median_us"),
            ("refresh() p99 (us)", "refresh_p99_us")]
    table = markdown_table([row], cols)
    print(table)
    if not args.quick:
        record = dict(command="python benchmarks/bench_service.py", machine=machine_info(), threads=1,
                      depth=f"{K.width}x{K.height}", fps=FPS, voxel_size=0.02, rows=[row])
        write_results(args.out, "bench_service", record, table)


if __name__ == "__main__":
    main()
