"""The ZMQ ESDF service on real loopback sockets (random free ports): round trip, fallback
when the server is down, killed, stalled or malformed, removed obstacles, and one
consistent snapshot under concurrent updates and queries. Every test is time-bounded."""

from __future__ import annotations

import multiprocessing
import threading
import time

import numpy as np
import pytest
import torch
from test_voxel_raycast import BOXES, INTR, look_at, ray_cast

import nudge
from nudge.world import DepthFrame, VoxelESDF
from nudge.world.service import (
    DepthSender,
    EsdfClient,
    EsdfServer,
    LiveWorld,
    NoGuidance,
    add_arguments,
)
from nudge.world.wire import (
    ProtocolError,
    decode,
    encode,
    frame_message,
    parse_frame,
    snapshot_message,
)

zmq = pytest.importorskip("zmq")
LOOPBACK = "tcp://127.0.0.1:*"
GRID = dict(origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), voxel_size=0.02)
T0 = look_at((1.5, 0.0, 0.8), (0.5, 0.0, 0.2))


def depth_frame(stamp=None, boxes=BOXES, spheres=None) -> DepthFrame:
    kw = {} if spheres is None else dict(spheres=spheres)
    d = torch.from_numpy(ray_cast(INTR, T0, boxes=boxes, **kw)).float()
    return DepthFrame(d, INTR, torch.from_numpy(T0), stamp=time.time() if stamp is None else stamp)


def wait_for(client: EsdfClient, pred, timeout=3.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        s = client.snapshot()
        if pred(s):
            return s
        time.sleep(0.01)
    raise AssertionError(f"condition not met within {timeout} s; last: {s.reason}")


@pytest.fixture
def server():
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=5.0, **GRID).start()
    yield srv
    srv.stop()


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
    sender.close()
    client.close()


def test_no_server_falls_back_within_the_timeout():
    ctx = zmq.Context.instance()
    probe = ctx.socket(zmq.PUB)
    probe.bind(LOOPBACK)
    addr = probe.getsockopt(zmq.LAST_ENDPOINT).decode()
    probe.close(0)  # a free port with nobody on it
    client = EsdfClient(addr, timeout_s=0.02)
    t0 = time.perf_counter()
    s = client.snapshot()
    assert time.perf_counter() - t0 < 0.1
    assert isinstance(s.world, NoGuidance) and s.world.is_empty and "no ESDF snapshot" in s.reason
    d, g = s.world.distance(torch.zeros(4, 3))
    assert torch.all(torch.isinf(d)) and torch.all(g == 0)
    client.close()


def test_guide_sees_an_empty_world_and_says_so():
    robot = nudge.load_robot("panda")
    world = LiveWorld(EsdfClient("tcp://127.0.0.1:1", timeout_s=0.0))
    world.refresh()
    guide = nudge.Guide(nudge.CollisionCost(robot, world), nudge.decoders.JointPose(robot), w=1.0)
    A = torch.rand(4, robot.n_q)
    out, info = guide(A, torch.zeros(robot.n_q), step=1, num_steps=10)
    assert out is A and info.reason == "empty world"
    world.client.close()


def _serve_forever(frames: str, snapshots: str) -> None:  # runs in a forked child process
    torch.set_num_threads(1)
    EsdfServer(frames, snapshots, GRID["origin"], extent=GRID["extent"]).serve()


def test_killed_server_process_falls_back():
    ctx = zmq.Context.instance()
    addrs = []
    for _ in range(2):
        s = ctx.socket(zmq.PUB)
        addrs.append(f"tcp://127.0.0.1:{s.bind_to_random_port('tcp://127.0.0.1')}")
        s.close(0)
    # fork: the child starts in milliseconds (torch is already imported) and is SIGKILLed below.
    proc = multiprocessing.get_context("fork").Process(target=_serve_forever, args=tuple(addrs), daemon=True)
    proc.start()
    try:
        client = EsdfClient(addrs[1], timeout_s=0.01, max_age_s=0.3)
        sender = DepthSender(addrs[0])

        def got(s):
            if not s.ok:
                sender.send(depth_frame())
            return s.ok

        wait_for(client, got, timeout=3.0)
        proc.kill()  # SIGKILL: no goodbye message, sockets vanish
        proc.join(2)
        t0 = time.monotonic()
        s = wait_for(client, lambda s: not s.ok, timeout=1.0)
        assert time.monotonic() - t0 < 0.6 and "stale" in s.reason and s.world.is_empty
        t1 = time.perf_counter()
        client.snapshot()
        assert time.perf_counter() - t1 < 0.05  # each call stays within its timeout budget
        sender.close()
        client.close()
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(2)


def _fake_pub():
    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(LOOPBACK)
    return pub, pub.getsockopt(zmq.LAST_ENDPOINT).decode()


def _small_esdf(value=0.05, stamp=None, band=0.1):
    return VoxelESDF(torch.full((4, 4, 4), value), (0, 0, 0), 0.02, band=band,
                     stamp=time.time() if stamp is None else stamp)


def test_stalled_server_goes_stale_within_max_age():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.3)

    def got(s):
        if not s.ok:
            pub.send(snapshot_message(_small_esdf(), 1))
        return s.ok

    wait_for(client, got)
    time.sleep(0.35)  # the server stalls: nothing new arrives
    t0 = time.perf_counter()
    s = client.snapshot()
    assert time.perf_counter() - t0 < 0.05
    assert not s.ok and "stale" in s.reason and s.age_s > 0.3
    pub.send(snapshot_message(_small_esdf(stamp=time.time() - 10.0), 2))  # an old capture is stale too
    time.sleep(0.05)
    assert not client.snapshot().ok
    pub.close(0)
    client.close()


def test_malformed_messages_mean_no_guidance_then_recover():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=1.0)
    bad = [b"garbage", b"NUDGE\x01\xff\xff\xff\xff", encode("esdf", dict(origin=[0, 0, 0]), np.zeros((2, 2, 2),
                                                                                                    np.float32)),
           snapshot_message(_small_esdf(), 1)[:-4],
           encode("esdf", dict(origin=[0, 0, 0], voxel_size=0.02, band=0.1, seq=1, stamp=time.time()),
                  np.full((2, 2, 2), np.nan, np.float32))]
    for msg in bad:
        def got_error(s, msg=msg):
            pub.send(msg)
            return client.errors > 0
        wait_for(client, got_error, timeout=2.0)
        s = client.snapshot()
        assert not s.ok and "malformed" in s.reason
        client.errors = 0

    def got(s):
        if not s.ok:
            pub.send(snapshot_message(_small_esdf(), 2))
        return s.ok

    assert wait_for(client, got).seq == 2
    pub.close(0)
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
    from nudge.world import DepthFilter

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


def test_wire_format_round_trip_and_errors():
    f = depth_frame(stamp=12.5)
    f2, q = parse_frame(frame_message(f, q=[0.1] * 7))
    assert torch.equal(f2.depth, f.depth) and f2.stamp == 12.5 and q == [0.1] * 7
    assert torch.allclose(f2.T_world_camera, f.T_world_camera)
    for buf in (b"", b"xx", b"NUDGE\x01" + b"\x00" * 4, encode("depth", {}, np.zeros(3, np.float32))[:-1]):
        with pytest.raises(ProtocolError):
            decode(buf)
    with pytest.raises(ProtocolError):
        parse_frame(encode("depth", dict(fx="a"), np.zeros((2, 2), np.float32)))


def test_concurrent_updates_and_queries_see_one_consistent_snapshot():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.005, max_age_s=5.0)
    stop = threading.Event()

    def publisher():
        seq = 0
        while not stop.is_set():
            seq += 1
            # Every snapshot is uniform with value = seq / 1e4: a torn read would mix values.
            pub.send(snapshot_message(VoxelESDF(torch.full((40, 40, 40), seq * 1e-4), (0, 0, 0), 0.02, band=10.0,
                                                stamp=time.time()), seq))

    th = threading.Thread(target=publisher, daemon=True)
    th.start()
    world = LiveWorld(client)
    P = torch.rand(500, 3) * 0.7 + 0.05  # inside the grid (no blending into the free padding)
    seqs = set()
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        s = world.refresh()
        if not s.ok:
            continue
        d1, _ = world.distance(P)
        d2, _ = world.distance(P)
        assert torch.all(d1 == d1[0]) and torch.equal(d1, d2)
        assert float(d1[0]) == pytest.approx(s.seq * 1e-4, rel=1e-5)
        seqs.add(s.seq)
    stop.set()
    th.join(2)
    assert len(seqs) > 3  # updates kept arriving while we queried
    pub.close(0)
    client.close()


def test_live_world_pins_a_snapshot_across_threads():
    class FakeClient:
        def __init__(self):
            self.n = 0

        def snapshot(self):
            from nudge.world.service import Snapshot

            self.n += 1
            return Snapshot(_small_esdf(value=self.n * 1e-3, band=1e9), 0.0, self.n, "")

    world = LiveWorld(FakeClient())
    world.refresh()
    stop = threading.Event()

    def refresher():
        while not stop.is_set():
            world.refresh()

    th = threading.Thread(target=refresher, daemon=True)
    th.start()
    P = torch.rand(200, 3) * 0.05 + 0.01
    for _ in range(200):
        snap = world.current  # what a control step pins
        d, _ = snap.world.distance(P)
        assert torch.all(d == d[0]) and float(d[0]) == pytest.approx(snap.seq * 1e-3, rel=1e-5)
    stop.set()
    th.join(2)


def test_cli_arguments_parse():
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    a = p.parse_args(["--frames", "tcp://127.0.0.1:7000", "--voxel-size", "0.05", "--extent", "1", "1", "1"])
    assert a.voxel_size == 0.05 and a.extent == [1.0, 1.0, 1.0] and a.snapshots == "tcp://*:5556"
    assert a.nonfinite == "drop" and p.parse_args(["--nonfinite", "raise"]).nonfinite == "raise"


def test_client_rejects_bad_budgets():
    with pytest.raises(ValueError):
        EsdfClient("tcp://127.0.0.1:1", timeout_s=-1)
