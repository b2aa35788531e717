"""The ESDF server on real loopback sockets (random free ports): frames in, maps out;
malformed, future, out-of-order and oversize frames dropped without poisoning the other
cameras; removed obstacles; memory under a burst. Every test is time-bounded."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from _service import BASE, GRID, LOOPBACK, T0, depth_frame, frame_named, free_port, small_esdf, wait_for
from test_voxel_raycast import BOXES, INTR

import nudge
from nudge.perception import DepthFrame, PinholeIntrinsics
from nudge.world import VoxelESDF
from nudge.world.service import DepthSender, EsdfClient, EsdfServer
from nudge.world.service.wire import ProtocolError, decode, encode, frame_message, parse_snapshot, snapshot_message

zmq = pytest.importorskip("zmq")


def test_round_trip_frame_to_snapshot(server):
    client = EsdfClient(server.snapshots_address, timeout_s=0.01, max_age_s=2.0)
    sender = DepthSender(server.frames_address)
    f = depth_frame()
    ref = VoxelESDF.from_depth(f, GRID["origin"], extent=GRID["extent"])

    def got(s):
        if not s.ok:
            sender.send(f)  # PUB/SUB slow joiner: resend until the subscription is up
        return s.ok

    s = wait_for(client, got)
    assert torch.equal(s.world.values, ref.values) and s.world.stamp == pytest.approx(f.stamp)
    assert 0 <= s.age_s < 2.0 and s.seq >= 1
    assert 0 < s.latency_s <= s.age_s  # capture -> ready here, never more than its age now
    sender.close()
    client.close()


def test_server_skips_malformed_frames_and_keeps_serving(server):
    assert server.handle(b"not a frame") is None
    bad_intr = bytearray(frame_message(depth_frame()))
    bad_intr = bad_intr.replace(b'"fx": 320.0', b'"fx": -1.00')
    assert server.handle(bytes(bad_intr)) is None
    mm = depth_frame()
    mm = DepthFrame(mm.depth * 1000, mm.intrinsics, mm.T_world_camera, stamp=mm.stamp)
    assert server.handle(frame_message(mm)) is None and "millimetres" in server.last_error
    assert server.errors == 3
    assert server.handle(frame_message(depth_frame())) is not None


def test_rejected_frame_does_not_poison_the_other_cameras():
    from nudge.perception import DepthFilter

    strict = DepthFilter(nonfinite="raise")
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, depth_filter=strict, **GRID)
    try:
        f = depth_frame()
        d = f.depth.clone()
        d[5, 5] = float("nan")
        nan_frame = DepthFrame(d, f.intrinsics, f.T_world_camera, stamp=f.stamp, camera_id="cam1")
        assert srv.handle(frame_message(nan_frame)) is None
        assert srv.errors == 1 and "non-finite" in srv.last_error
        # cam0's next frame builds a map of cam0 alone: the rejected cam1 frame was not kept.
        e = srv.handle(frame_message(f))
        ref = VoxelESDF.from_depth(f, GRID["origin"], extent=GRID["extent"], depth_filter=strict)
        assert e is not None and srv.errors == 1 and torch.equal(e.values, ref.values)
    finally:
        srv.stop()
    # The default server treats the same pixel as no return.
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, **GRID)
    try:
        assert srv.handle(frame_message(nan_frame)) is not None and srv.errors == 0
    finally:
        srv.stop()


def test_removed_obstacle_disappears_with_the_next_frame(server):
    p = torch.tensor([[0.50, -0.10, 0.35]])  # centre of the box that will be removed
    e1 = server.handle(frame_message(depth_frame()))
    assert float(e1.distance(p)[0]) < 0
    e2 = server.handle(frame_message(depth_frame(boxes=BOXES[1:])))
    assert float(e2.distance(p)[0]) == pytest.approx(0.1)


def test_server_fuses_the_newest_frame_of_every_camera_from_a_backlog():
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, **GRID)  # not serving yet: frames queue up
    try:
        sender = DepthSender(srv.frames_address, hwm=10)
        t_end = time.monotonic() + 2.0
        while not sender.send(frame_named("A", 1.0)) and time.monotonic() < t_end:  # until connected
            time.sleep(0.01)
        for f in (frame_named("B", 1.0), frame_named("A", 2.0), frame_named("B", 2.0), frame_named("C", 2.0)):
            assert sender.send(f)
            time.sleep(0.02)
        time.sleep(0.2)
        srv.serve(max_frames=1)
        assert sorted(srv._latest) == ["A", "B", "C"] and all(f.stamp == BASE + 2.0 for f in srv._latest.values())
    finally:
        sender.close()
        srv.stop()


def test_future_and_out_of_order_frames_are_rejected_without_evicting_others(server):
    now = time.time()
    assert server.handle(frame_message(frame_named("A", 5.0))) is not None
    future = DepthFrame(depth_frame().depth, INTR, torch.from_numpy(T0), stamp=now + 3600, camera_id="B")
    assert server.handle(frame_message(future)) is None and "future" in server.last_error
    assert server.handle(frame_message(frame_named("A", 4.0))) is None and "out of order" in server.last_error
    assert server.handle(frame_message(frame_named("C", 5.5))) is not None
    assert sorted(server._latest) == ["A", "C"] and server.errors == 2


def test_a_bad_frame_in_a_backlog_never_hides_a_good_one(server):
    now = time.time()
    good = DepthFrame(depth_frame().depth, INTR, torch.from_numpy(T0), stamp=now - 1.0, camera_id="A")
    future = DepthFrame(good.depth, INTR, good.T_world_camera, stamp=now + 100.0, camera_id="A")
    mm = DepthFrame(good.depth * 1000, INTR, good.T_world_camera, stamp=now - 0.5, camera_id="A")  # fails the build
    older = DepthFrame(good.depth, INTR, good.T_world_camera, stamp=now - 2.0, camera_id="A")
    server.fuse_backlog([frame_message(f) for f in (good, future, mm, older)])
    assert server.seq == 1 and server.errors == 2  # the future frame and the millimetre frame
    assert server._latest["A"].stamp == good.stamp  # newest passing stamp, not last to arrive
    assert server.handle(frame_message(older)) is None and "out of order" in server.last_error


def test_frames_carry_their_joints_and_a_wrong_length_is_rejected():
    robot = nudge.load_robot("panda")
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, robot=robot, **GRID)
    try:
        f = depth_frame()
        ok = frame_message(f, q=[0.0] * robot.n_q)
        bad = frame_message(DepthFrame(f.depth, INTR, f.T_world_camera, stamp=f.stamp + 0.01), q=[0.0] * 3)
        srv.fuse_backlog([ok, bad])
        assert srv.seq == 1 and srv.errors == 1 and srv._latest["cam0"].q == [0.0] * robot.n_q
    finally:
        srv.stop()


def test_server_and_client_configuration_is_checked():
    for kw in (dict(max_age=float("nan")), dict(max_age=-1.0), dict(band=0.0), dict(max_future=float("inf")),
               dict(max_future=-0.1)):
        with pytest.raises(ValueError):
            EsdfServer(LOOPBACK, LOOPBACK, **GRID, **kw)
    for origin in ((0.0, float("nan"), 0.0), (0.0, 0.0), ("a", 0, 0)):
        with pytest.raises(ValueError, match="origin"):
            EsdfServer(LOOPBACK, LOOPBACK, **{**GRID, "origin": origin})
    for kw in (dict(timeout_s=float("inf")), dict(timeout_s=1e9), dict(max_age_s=float("nan")),
               dict(max_future_s=-1.0)):
        with pytest.raises(ValueError, match="timeout_s"):
            EsdfClient("tcp://127.0.0.1:1", **kw)


def test_sender_reports_dropped_frames_when_no_server_is_connected():
    sender = DepthSender("tcp://127.0.0.1:1")  # nobody listens there
    assert sender.send(depth_frame()) is False
    sender.close()


def test_defaults_of_server_client_and_command_agree_on_max_age():
    import inspect

    from nudge.cli import serve_esdf

    p = __import__("argparse").ArgumentParser()
    serve_esdf.add_arguments(p)
    server_default = inspect.signature(EsdfServer).parameters["max_age"].default
    client_default = inspect.signature(EsdfClient).parameters["max_age_s"].default
    assert server_default == client_default == p.parse_args([]).max_age


def test_map_is_as_old_as_its_oldest_camera_frame():
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=1.0, **GRID)  # a server whose max_age is above the client's
    client = EsdfClient(srv.snapshots_address, timeout_s=0.01, max_age_s=0.5)
    try:
        now = time.time()
        dead = DepthFrame(depth_frame().depth, INTR, torch.from_numpy(T0), stamp=now - 0.7, camera_id="dead")
        msgs = [frame_message(dead)]
        t_end = time.monotonic() + 3.0
        while client.snapshot().seq < 1 and time.monotonic() < t_end:
            live = DepthFrame(dead.depth, INTR, dead.T_world_camera, stamp=time.time(), camera_id="live")
            srv.fuse_backlog(msgs + [frame_message(live)])  # both cameras fused (0.7 s apart < max_age 1.0)
            time.sleep(0.02)
        assert sorted(srv._latest) == ["dead", "live"]
        s = client.snapshot()
        assert s.seq >= 1 and not s.ok and "stale" in s.reason and "oldest" in s.reason and s.world.is_empty
        assert s.age_s >= 0.7 - 0.05
    finally:
        client.close()
        srv.stop()
    esdf, _ = parse_snapshot(snapshot_message(VoxelESDF.from_depth([dead, live], GRID["origin"],
                                                                   extent=GRID["extent"]), 1))
    assert esdf.oldest_stamp == pytest.approx(dead.stamp) and esdf.stamp == pytest.approx(live.stamp)
    with pytest.raises(ProtocolError, match="version"):  # a snapshot of the old wire format is named
        h = {k: v for k, v in decode(snapshot_message(small_esdf(), 1))[0].items()
             if k not in ("kind", "dtype", "shape", "version")}
        parse_snapshot(encode("esdf", h, np.zeros((4, 4, 4), np.float32)))
    with pytest.raises(ProtocolError, match="oldest_stamp"):
        h = {k: v for k, v in decode(snapshot_message(small_esdf(), 1))[0].items()
             if k not in ("kind", "dtype", "shape")}
        parse_snapshot(encode("esdf", dict(h, oldest_stamp=h["stamp"] + 1), np.zeros((4, 4, 4), np.float32)))


def _big_frame_message(side=1100) -> bytes:
    K = PinholeIntrinsics(fx=side / 2, fy=side / 2, cx=side / 2 - 0.5, cy=side / 2 - 0.5,
                                      width=side, height=side)
    return frame_message(DepthFrame(torch.ones(side, side), K, torch.eye(4, dtype=torch.float64),
                                    stamp=time.time()))


def test_oversize_frame_is_dropped_before_it_is_buffered_and_counted():
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, max_message_bytes=2**20, **GRID).start()
    client = EsdfClient(srv.snapshots_address, timeout_s=0.01, max_age_s=5.0)
    push = zmq.Context.instance().socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    try:
        push.connect(srv.frames_address)
        big = _big_frame_message()  # 4.8 MB with a consistent header
        assert len(big) > 2**20
        push.send(big)
        t_end = time.monotonic() + 5.0
        while srv.disconnects < 1 and time.monotonic() < t_end:
            time.sleep(0.02)
        assert srv.disconnects >= 1 and srv.seq == 0  # dropped by ZMQ, counted, never built
        wait_for(client, lambda s: s.ok or push.send(frame_message(depth_frame())) or False, timeout=5.0)
    finally:
        push.close(0)
        client.close()
        srv.stop()
    # Transports ZMQ does not cap (inproc, or a message handed over directly) are checked too.
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_message_bytes=2**20, **GRID)
    try:
        assert srv.handle(big) is None and srv.dropped["oversize"] == 1 and "max_message_bytes" in srv.last_error
    finally:
        srv.stop()


def test_many_camera_ids_build_once_per_batch_and_are_capped():
    now = time.time() - 0.05
    frames = [DepthFrame(depth_frame().depth, INTR, torch.from_numpy(T0), stamp=now, camera_id=f"c{i}")
              for i in range(10)]
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, **GRID)
    try:
        srv.fuse_backlog([frame_message(f) for f in frames])
        assert srv.seq == 1 and len(srv._latest) == 10  # one build for the batch, not one per camera
    finally:
        srv.stop()
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, max_cameras=4, **GRID)
    try:
        srv.fuse_backlog([frame_message(f) for f in frames])
        assert srv.seq == 1 and sorted(srv._latest) == ["c0", "c1", "c2", "c3"]
        assert srv.dropped["cameras"] == 6 and srv.errors == 6 and "max_cameras=4" in srv.last_error
        late = DepthFrame(frames[0].depth, INTR, frames[0].T_world_camera, stamp=time.time(), camera_id="c0")
        assert srv.handle(frame_message(late)) is not None  # a known camera keeps its slot
    finally:
        srv.stop()


def _rss_peak_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/status"), reason="needs /proc")
def test_burst_of_frames_keeps_server_memory_bounded_and_newest_frame_first():
    import subprocess
    import sys

    from nudge.bench.kit.speed import camera_frame

    frame = camera_frame()  # 640x480
    ports = [free_port(), free_port()]
    frames_addr, snaps_addr = (f"tcp://127.0.0.1:{p}" for p in ports)
    proc = subprocess.Popen([sys.executable, "-m", "nudge.cli", "serve-esdf", "--frames", frames_addr,
                             "--snapshots", snaps_addr], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = EsdfClient(snaps_addr, timeout_s=0.01, max_age_s=5.0)
    push = zmq.Context.instance().socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.setsockopt(zmq.SNDHWM, 1000)  # a sender that queues everything
    push.connect(frames_addr)

    def frame_at(stamp):
        return frame_message(DepthFrame(frame.depth, frame.intrinsics, frame.T_world_camera, stamp=stamp))

    try:
        wait_for(client, lambda s: s.ok or push.send(frame_at(time.time())) or False, timeout=30.0)
        base = _rss_peak_mb(proc.pid)
        for _ in range(200):
            push.send(frame_at(time.time()), zmq.NOBLOCK)
        newest = time.time()
        push.send(frame_at(newest), zmq.NOBLOCK)
        s = wait_for(client, lambda s: s.ok and s.world.stamp == newest, timeout=20.0)
        growth = _rss_peak_mb(proc.pid) - base
        assert growth < 200, f"server peak memory grew {growth:.0f} MB during a 200-frame burst (unbounded backlog)"
        assert s.latency_s < 10.0
    finally:
        push.close(0)
        client.close()
        proc.terminate()
        proc.wait(10)
