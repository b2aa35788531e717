"""Live ESDF service: capture-to-map latency over loopback ZMQ, vs the in-process build.

A camera in this process sends 640x480 depth frames at 30 Hz (stamped at capture) to a
``nudge serve-esdf`` server process (one torch thread); the policy side's
``EsdfClient`` receives the snapshots. Measured per snapshot: the latency from the
frame's capture stamp until the map is ready for queries in this process
(``Snapshot.latency_s``: depth transfer, build, publish, parse, grid padding). Baseline
in the same run: ``VoxelESDF.from_depth`` of the same frame in this process, the build
the server does, so the ratio is the cost of running it as a service. Also measured:
what the control loop pays per step, ``LiveWorld.refresh()`` while updates arrive.

Under load (tables 2 and 3):

- *refresh tail*: a publisher process sends maps of 100^3, 200^3 and 320^3 voxels at
  10 Hz; the control loop calls ``EsdfClient.snapshot()`` (timeout 20 ms) at about
  500 Hz: p50 / p99 / max of that call, and the share of calls that got a fresh map.
- *refresh under load*: the publisher in this process (a thread, 200^3 maps at 10 Hz,
  the flood case) while the control loop calls ``LiveWorld.refresh()`` at about 500 Hz
  and allocates like an application (cyclic garbage, so the garbage collector runs):
  p50 / p99 / max of ``refresh()``, before and after ``gc.freeze()`` in the same run
  (the objects of start-up moved out of the collector's reach, so its full collections
  no longer walk them while the receiver thread waits for the GIL).
- *bursts* into a ``nudge serve-esdf`` process: 400 640x480 frames queued by one
  sender, 10 and 40 distinct camera ids, one 256 MB frame with a consistent header;
  each followed by one valid frame: the server's peak memory growth (``VmHWM``) and
  the time from that frame's capture until its map is ready in the client.

Run::

    python benchmarks/bench_service.py            # 90 frames, writes benchmarks/results/
    python benchmarks/bench_service.py --quick    # CI smoke run (< 20 s), prints only
"""

from __future__ import annotations

import gc
import multiprocessing
import socket
import statistics
import subprocess
import sys
import time

import torch

from nudge.bench.kit.report import machine_info, markdown_table
from nudge.bench.kit.speed import GRIDS, bench_args, camera_frame, time_call, write_results
from nudge.perception import DepthFrame, PinholeIntrinsics
from nudge.world import VoxelESDF
from nudge.world.service import DepthSender, EsdfClient, LiveWorld

GRID = "1.6 x 1.6 x 1.2 m"
FPS = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def publish_maps(addr: str, n: int, hz: float, seconds: float, stop=None) -> None:  # a spawned process
    """Publish ``n^3`` maps at ``hz`` for ``seconds`` (or until ``stop``, a ``threading.Event``, is set)."""
    import zmq

    from nudge.world.service.wire import snapshot_buffer

    if stop is None:  # its own process: one torch thread, like the server
        torch.set_num_threads(1)
    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 2)  # like EsdfServer: a slow link drops old maps instead of queueing them
    pub.bind(addr)
    values = torch.full((n, n, n), 0.05)
    values[n // 2, n // 2, n // 2] = -0.01  # not empty
    t_next, t_end, seq = time.monotonic(), time.monotonic() + seconds, 0
    while time.monotonic() < t_end and not (stop is not None and stop.is_set()):
        seq += 1
        pub.send(snapshot_buffer(VoxelESDF._trusted(values, (0, 0, 0), 0.02, 0.1, time.time()), seq), copy=False)
        t_next += 1.0 / hz
        time.sleep(max(0.0, t_next - time.monotonic()))
    pub.close(0)


def refresh_tail(n: int, seconds: float) -> dict:
    """p50/p99/max of ``snapshot()`` while ``n^3`` maps arrive at 10 Hz from another process."""
    addr = f"tcp://127.0.0.1:{free_port()}"
    proc = multiprocessing.get_context("spawn").Process(target=publish_maps, args=(addr, n, 10.0, seconds + 20))
    proc.start()
    client = EsdfClient(addr, timeout_s=0.02, max_age_s=0.5)
    try:
        t_end = time.monotonic() + 20.0
        while not client.snapshot().ok and time.monotonic() < t_end:  # first map (process start-up)
            time.sleep(0.01)
        times, ok, seqs, lat = [], 0, set(), []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            s = client.snapshot()
            times.append(time.perf_counter() - t0)
            ok += s.ok
            if s.ok and s.seq not in seqs:
                seqs.add(s.seq)
                lat.append(s.latency_s)
            time.sleep(0.002)
    finally:
        client.close()
        proc.terminate()
        proc.join(10)
    ms = [1e3 * t for t in times]
    return dict(grid=f"{n}^3 ({4 * n**3 / 1e6:.0f} MB)", calls=len(ms), p50_ms=statistics.median(ms),
                p99_ms=percentile(ms, 99), max_ms=max(ms), fresh_share=ok / len(ms), maps=len(seqs),
                latency_ms=1e3 * statistics.median(lat) if lat else float("nan"))


class _Node:
    """A node of the application garbage in :func:`refresh_under_load` (a reference cycle)."""

    def __init__(self, other=None) -> None:
        self.other, self.data = other, [0.0] * 8


def refresh_under_load(n: int, seconds: float, freeze: bool) -> dict:
    """p50/p99/max of ``LiveWorld.refresh()`` with the publisher in this process (module doc)."""
    import threading

    addr = f"tcp://127.0.0.1:{free_port()}"
    stop = threading.Event()
    pub = threading.Thread(target=publish_maps, args=(addr, n, 10.0, seconds + 20, stop), daemon=True)
    pub.start()
    world = LiveWorld(EsdfClient(addr, timeout_s=0.02, max_age_s=0.5))
    collections = [0]

    def count(phase, info):
        collections[0] += phase == "start" and info["generation"] == 2

    try:
        t_end = time.monotonic() + 20.0
        while not world.refresh().ok and time.monotonic() < t_end:
            time.sleep(0.01)
        if freeze:
            gc.collect()
            gc.freeze()  # after start-up: what an application does once its imports and models are loaded
        gc.callbacks.append(count)
        times, ok = [], 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for _ in range(200):  # an application's per-step garbage, with cycles
                a = _Node()
                a.other = _Node(a)
            t0 = time.perf_counter()
            ok += world.refresh().ok
            times.append(time.perf_counter() - t0)
            time.sleep(0.002)
    finally:
        if count in gc.callbacks:
            gc.callbacks.remove(count)
        gc.unfreeze()
        stop.set()
        world.client.close()
        pub.join(10)
    ms = [1e3 * t for t in times]
    return dict(grid=f"{n}^3 ({4 * n**3 / 1e6:.0f} MB)", freeze="after start-up" if freeze else "no",
                calls=len(ms), p50_ms=statistics.median(ms), p99_ms=percentile(ms, 99), max_ms=max(ms),
                over_20ms=sum(t > 20.0 for t in ms), fresh_share=ok / len(ms), full_collections=collections[0])


def vm_peak_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024
    except OSError:  # no /proc
        return float("nan")


def burst(name: str, messages, frame, frames_addr: str, client, pid: int, push) -> dict:
    """Send ``messages`` (a burst) and then one valid frame; its map's latency, server memory."""
    import zmq

    from nudge.world.service.wire import frame_message

    base = vm_peak_mb(pid)
    t0 = time.perf_counter()
    for m in messages:
        push.send(m() if callable(m) else m, zmq.NOBLOCK)
    stamp = time.time()
    push.send(frame_message(DepthFrame(frame.depth, frame.intrinsics, frame.T_world_camera, stamp=stamp)),
              zmq.NOBLOCK)
    t_sent = time.perf_counter() - t0
    t_end, s = time.monotonic() + 30.0, None
    while time.monotonic() < t_end:
        s = client.snapshot()
        if s.seq >= 0 and s.world is not None and getattr(s.world, "stamp", None) == stamp:
            break
        time.sleep(0.002)
    got = s is not None and getattr(s.world, "stamp", None) == stamp
    return dict(burst=name, messages=len(messages), send_s=t_sent, peak_growth_mb=vm_peak_mb(pid) - base,
                newest_latency_ms=1e3 * s.latency_s if got else float("nan"))


def bursts(quick: bool, frames_addr: str, snaps_addr: str, server) -> list[dict]:
    """The bursts into the running server (``--max-cameras`` 16); ``cam0`` is a live camera."""
    import zmq

    from nudge.world.service.wire import frame_message

    frame = camera_frame()
    K, T, depth = frame.intrinsics, frame.T_world_camera, frame.depth
    client = EsdfClient(snaps_addr, timeout_s=0.0, max_age_s=5.0)
    push = zmq.Context.instance().socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.setsockopt(zmq.SNDHWM, 2000)  # a sender that queues everything
    push.connect(frames_addr)
    rows = []

    def msg(cam="cam0"):
        return lambda: frame_message(DepthFrame(depth, K, T, stamp=time.time(), camera_id=cam))

    try:
        t_end = time.monotonic() + 30.0
        while not client.snapshot().ok and time.monotonic() < t_end:
            push.send(msg()(), zmq.NOBLOCK)
            time.sleep(0.05)
        n_frames = 100 if quick else 400
        rows.append(burst(f"{n_frames} frames, one camera", [msg()] * n_frames, frame, frames_addr, client,
                          server.pid, push))
        for n in (10,) if quick else (10, 40):
            time.sleep(0.6)  # the previous burst's cameras age out of max_age
            rows.append(burst(f"{n} camera ids", [msg()] + [msg(f"burst{n}-{i}") for i in range(n)], frame,
                              frames_addr, client, server.pid, push))
        if not quick:
            side = 8192  # 8192 x 8192 float32: 256 MiB, a consistent header
            big = PinholeIntrinsics(fx=side / 2, fy=side / 2, cx=side / 2 - 0.5, cy=side / 2 - 0.5, width=side,
                                    height=side)
            huge = frame_message(DepthFrame(torch.ones(side, side), big, T, stamp=time.time()))
            time.sleep(0.6)
            rows.append(burst("one 256 MiB frame", [huge], frame, frames_addr, client, server.pid, push))
            del huge
    finally:
        push.close(0)
        client.close()
    return rows


def main(argv: list[str] | None = None) -> None:
    args = bench_args(__doc__, argv, repeats=90)
    n_frames = 10 if args.quick else args.repeats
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
        camera.close()
        client.close()
        burst_rows = bursts(args.quick, frames_addr, snaps_addr, server)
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

    sizes = (200,) if args.quick else (100, 200, 320)
    tails = [refresh_tail(n, 1.0 if args.quick else 5.0) for n in sizes]
    tail_table = markdown_table(tails, [
        ("map", "grid"), ("snapshot() calls", "calls"), ("p50 (ms)", "p50_ms"), ("p99 (ms)", "p99_ms"),
        ("max (ms)", "max_ms"), ("fresh share", "fresh_share"), ("maps received", "maps"),
        ("publish to ready, median (ms)", "latency_ms")])
    print("snapshot(timeout_s=0.02) while maps arrive at 10 Hz:")
    print(tail_table)
    loads = [refresh_under_load(200, 2.0 if args.quick else 10.0, freeze) for freeze in (False, True)]
    load_table = markdown_table(loads, [
        ("map", "grid"), ("gc.freeze()", "freeze"), ("refresh() calls", "calls"), ("p50 (ms)", "p50_ms"),
        ("p99 (ms)", "p99_ms"), ("max (ms)", "max_ms"), ("calls over 20 ms", "over_20ms"),
        ("fresh share", "fresh_share"), ("full collections", "full_collections")])
    print("LiveWorld.refresh() with the publisher in this process (10 Hz), application garbage each step:")
    print(load_table)
    burst_table = markdown_table(burst_rows, [
        ("burst, then one valid frame", "burst"), ("messages", "messages"), ("send (s)", "send_s"),
        ("server peak memory growth (MB)", "peak_growth_mb"), ("newest frame: capture to ready (ms)",
                                                               "newest_latency_ms")])
    print(burst_table)
    if not args.quick:
        record = dict(command="python benchmarks/bench_service.py", machine=machine_info(), threads=1,
                      depth=f"{K.width}x{K.height}", fps=FPS, voxel_size=0.02, rows=[row], refresh_tail=tails,
                      refresh_under_load=loads, bursts=burst_rows)
        write_results(args.out, "bench_service", record,
                      table + "\n\nsnapshot(timeout_s=0.02) while maps arrive at 10 Hz:\n\n" + tail_table
                      + "\n\n`LiveWorld.refresh()` with the publisher in this process (10 Hz), application "
                        "garbage each step, before and after `gc.freeze()`:\n\n" + load_table
                      + "\n\nBursts into `nudge serve-esdf`:\n\n" + burst_table)


if __name__ == "__main__":
    main()
