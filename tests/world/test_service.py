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
from nudge.world import DepthFrame, EmptyWorld, VoxelESDF
from nudge.world.service import (
    DepthSender,
    EsdfClient,
    EsdfServer,
    LiveWorld,
    Snapshot,
)
from nudge.world.wire import (
    ProtocolError,
    decode,
    encode,
    frame_message,
    parse_frame,
    parse_snapshot,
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
    assert 0 < s.latency_s <= s.age_s  # capture -> ready here, never more than its age now
    sender.close()
    client.close()


def test_no_server_falls_back_within_the_timeout():
    client = EsdfClient(f"tcp://127.0.0.1:{free_port()}", timeout_s=0.02)  # nobody listens there
    t0 = time.perf_counter()
    s = client.snapshot()
    assert time.perf_counter() - t0 < 0.1
    assert isinstance(s.world, EmptyWorld) and s.world.is_empty and "no ESDF snapshot" in s.reason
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


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _serve_forever(frames: str, snapshots: str) -> None:  # runs in a forked child process
    torch.set_num_threads(1)
    EsdfServer(frames, snapshots, GRID["origin"], extent=GRID["extent"]).serve()


def test_killed_server_process_falls_back():
    # Free ports from the OS: a plain socket releases its port on close, synchronously
    # (a ZMQ socket's port is released later by the context's I/O thread).
    addrs = [f"tcp://127.0.0.1:{free_port()}" for _ in range(2)]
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


def _raw(header: dict, payload: bytes = b"") -> bytes:
    import json
    import struct

    h = json.dumps(header).encode() if isinstance(header, dict) else header
    return b"NUDGE\x01" + struct.pack("<I", len(h)) + h + payload


def test_wire_rejects_hostile_headers_with_protocol_errors():
    good = dict(kind="depth", dtype="float32", shape=[2, 2])
    hostile = [
        b"[" * 60000,  # nesting deep enough to overflow the JSON parser's recursion
        dict(good, shape=[2 ** 32, 2 ** 32, 4]),  # the product must not wrap to 0
        dict(good, shape=[2.9, 2]), dict(good, shape=[True, 2]), dict(good, shape="22"), dict(good, dtype="int8"),
    ]
    for h in hostile:
        with pytest.raises(ProtocolError):
            decode(_raw(h, np.zeros((2, 2), np.float32).tobytes()))
    ok = decode(frame_message(depth_frame(stamp=1.0)))[0]
    for field, value in [("stamp", 10 ** 400), ("stamp", float("nan")), ("width", 320.9), ("q", 5), ("q", None),
                         ("q", [0.1, float("nan")]), ("camera_id", [1, 2]), ("T_world_camera", [True] * 16)]:
        h = dict(ok, **{field: value})
        h.pop("kind"), h.pop("dtype"), h.pop("shape")
        msg = encode("depth", h, np.zeros((INTR.height, INTR.width), np.float32)) if field != "stamp" or \
            value == value and value != 10 ** 400 else _raw(dict(h, kind="depth", dtype="float32",
                                                                  shape=[INTR.height, INTR.width]),
                                                            np.zeros((INTR.height, INTR.width), np.float32).tobytes())
        with pytest.raises(ProtocolError, match=field):
            parse_frame(msg)
    esdf = decode(snapshot_message(_small_esdf(), 3))[0]
    for field, value in [("seq", 1.7), ("origin", [True, 0, 0]), ("voxel_size", "0.02")]:
        h = {k: v for k, v in esdf.items() if k not in ("kind", "dtype", "shape")}
        h[field] = value
        with pytest.raises(ProtocolError, match=field):
            parse_snapshot(encode("esdf", h, np.zeros((4, 4, 4), np.float32)))
    # The sender takes numpy scalars (JSON cannot).
    K = INTR
    K64 = type(K)(np.float64(K.fx), K.fy, K.cx, K.cy, np.int64(K.width), np.int64(K.height))
    f = depth_frame(stamp=np.float32(2.5))
    assert parse_frame(frame_message(DepthFrame(f.depth, K64, f.T_world_camera, stamp=f.stamp)))[0].stamp == 2.5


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


BASE = time.time() - 10.0  # recent: within any max_age the tests use


def frame_named(camera_id: str, stamp: float) -> DepthFrame:
    f = depth_frame(stamp=BASE + stamp)
    return DepthFrame(f.depth, f.intrinsics, f.T_world_camera, stamp=f.stamp, camera_id=camera_id)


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


def test_dropped_client_is_collected_and_its_thread_stops():
    import gc
    import weakref

    client = EsdfClient("tcp://127.0.0.1:1", timeout_s=0.0)
    ref, thread = weakref.ref(client), client._thread
    del client
    gc.collect()
    thread.join(2.0)
    assert ref() is None and not thread.is_alive()


def test_closed_client_wakes_waiters_and_says_closed():
    client = EsdfClient("tcp://127.0.0.1:1", timeout_s=2.0)
    out = []
    th = threading.Thread(target=lambda: out.append((client.snapshot(), time.perf_counter())))
    th.start()
    time.sleep(0.1)
    t_close = time.perf_counter()
    client.close()
    th.join(3.0)
    assert out and out[0][1] - t_close < 0.5 and not out[0][0].ok
    assert "closed" in client.snapshot().reason
    client.close()  # twice is fine


def _child_snapshot(client, conn):  # runs in a forked child
    t0 = time.perf_counter()
    s = client.snapshot()
    conn.send((s.ok, s.reason, time.perf_counter() - t0))


def test_forked_child_gets_no_guidance_even_if_a_lock_was_held_at_fork():
    client = EsdfClient("tcp://127.0.0.1:1", timeout_s=0.05)
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe()
    with client._rx.arrived:  # a lock held at fork time is never released in the child
        proc = ctx.Process(target=_child_snapshot, args=(client, child), daemon=True)
        proc.start()
    try:
        assert parent.poll(5.0)
        ok, reason, dt = parent.recv()
        assert not ok and "forked" in reason and dt < 0.05
    finally:
        proc.join(2)
        if proc.is_alive():
            proc.kill()
        client.close()


def test_client_dtype_must_be_floating():
    with pytest.raises(ValueError, match="dtype"):
        EsdfClient("tcp://127.0.0.1:1", dtype=torch.int32)


def test_wire_turns_every_bad_field_into_a_protocol_error():
    depth = np.zeros((INTR.height, INTR.width), np.float32)
    for h in (dict(kind="depth", dtype=[], shape=[2]), dict(kind="depth", dtype={}, shape=[2]),
              dict(kind="depth", dtype="float32", shape=[1] * 70), dict(kind="depth", dtype="float32", shape=[0, 2**70])):
        with pytest.raises(ProtocolError):
            decode(_raw(h))
    h = {k: v for k, v in decode(frame_message(depth_frame(stamp=1.0)))[0].items()
         if k not in ("kind", "dtype", "shape")}
    for field, value in (("width", 0), ("fx", -3.0), ("cx", 1e4)):
        with pytest.raises(ProtocolError, match="bad intrinsics"):
            parse_frame(encode("depth", dict(h, **{field: value}), depth))
    with pytest.raises(ProtocolError, match="payload has shape"):
        parse_frame(encode("depth", h, depth[:, :-1]))
    snap = {k: v for k, v in decode(snapshot_message(_small_esdf(), 1))[0].items()
            if k not in ("kind", "dtype", "shape")}
    for field, value in (("voxel_size", 1e-9), ("band", 0.0)):
        with pytest.raises(ProtocolError, match="bad snapshot geometry"):
            parse_snapshot(encode("esdf", dict(snap, **{field: value}), np.zeros((4, 4, 4), np.float32)))
    with pytest.raises(ProtocolError, match="bad snapshot geometry"):
        parse_snapshot(encode("esdf", snap, np.zeros((1, 4, 4), np.float32)))


def test_future_stamped_snapshot_means_no_guidance():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.5)

    def got(s):
        pub.send(snapshot_message(_small_esdf(stamp=time.time() + 3600), 1))
        return s.seq == 1

    s = wait_for(client, got)
    assert not s.ok and "future" in s.reason and s.world.is_empty
    pub.close(0)
    client.close()


def test_refresh_from_several_threads_is_safe():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.002, max_age_s=5.0)
    stop, failures, seen = threading.Event(), [], set()

    def publisher():
        seq = 0
        while not stop.is_set():
            seq += 1
            pub.send(snapshot_message(VoxelESDF(torch.full((20, 20, 20), seq * 1e-4), (0, 0, 0), 0.02, band=10.0,
                                                stamp=time.time()), seq))
            time.sleep(0.001)

    def refresher():
        world = LiveWorld(client)
        P = torch.rand(100, 3) * 0.3 + 0.05
        while not stop.is_set():
            try:
                s = world.refresh()
                if s.ok:
                    d = world.distance(P)[0]
                    if not (torch.all(d == d[0]) and abs(float(d[0]) - s.seq * 1e-4) < 1e-6):
                        failures.append(s.seq)
                    seen.add(s.seq)
            except Exception as exc:  # noqa: BLE001
                failures.append(exc)

    threads = [threading.Thread(target=publisher, daemon=True)] + [
        threading.Thread(target=refresher, daemon=True) for _ in range(4)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    stop.set()
    for t in threads:
        t.join(2)
    assert not failures and len(seen) > 3
    pub.close(0)
    client.close()


def test_snapshot_returns_within_its_budget_and_first_query_is_fast():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.005, max_age_s=5.0)
    big = VoxelESDF(torch.full((160, 160, 120), 0.05), (0, 0, 0), 0.02, stamp=time.time())
    msg = snapshot_message(big, 1)

    def got(s):
        pub.send(msg)
        return s.ok

    wait_for(client, got)
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        s = client.snapshot()
        times.append(time.perf_counter() - t0)
    # The receiver thread parsed and padded the grid: the control loop only reads a reference.
    assert s.ok and max(times) < 0.005
    assert (torch.float32, torch.device("cpu")) in s.world._tables._store
    pub.close(0)
    client.close()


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


def test_client_rejects_bad_budgets():
    with pytest.raises(ValueError):
        EsdfClient("tcp://127.0.0.1:1", timeout_s=-1)


# ---------------------------------------------------------------- issue 13: clocks, ageing, load
def _send_until(pub, msg, pred, timeout=3.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        pub.send(msg)
        time.sleep(0.02)
        if pred():
            return
    raise AssertionError("the client never received the message")


def test_future_stamped_snapshot_never_becomes_fresh_when_its_stamp_comes_due():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.5, max_future_s=0.1)
    t0 = time.time()
    _send_until(pub, snapshot_message(_small_esdf(stamp=t0 + 1.0), 7),
                lambda: client.errors > 0 or client.snapshot().seq == 7)
    pub.close(0)  # a dead server: nothing new arrives
    s = client.snapshot()
    assert not s.ok and "future" in s.reason and s.seq == 7
    time.sleep(max(0.0, t0 + 1.2 - time.time()))  # the stamp is now 0.2 s in the past
    s = client.snapshot()
    assert not s.ok and s.world.is_empty, "a map rejected for its future stamp was later reported fresh"
    client.close()


def test_age_counts_from_receipt_whatever_the_stamp_says():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.3, max_future_s=0.5)
    t0 = time.time()
    _send_until(pub, snapshot_message(_small_esdf(stamp=t0 + 0.45), 1), lambda: client.snapshot().seq == 1)
    pub.close(0)
    t_recv = time.monotonic()
    time.sleep(0.4)  # received >= 0.4 s ago; by its stamp it would be about -0.05 s old
    s = client.snapshot()
    assert not s.ok and "stale" in s.reason and s.age_s >= time.monotonic() - t_recv - 0.05
    client.close()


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
        h = {k: v for k, v in decode(snapshot_message(_small_esdf(), 1))[0].items()
             if k not in ("kind", "dtype", "shape", "version")}
        parse_snapshot(encode("esdf", h, np.zeros((4, 4, 4), np.float32)))
    with pytest.raises(ProtocolError, match="oldest_stamp"):
        h = {k: v for k, v in decode(snapshot_message(_small_esdf(), 1))[0].items()
             if k not in ("kind", "dtype", "shape")}
        parse_snapshot(encode("esdf", dict(h, oldest_stamp=h["stamp"] + 1), np.zeros((4, 4, 4), np.float32)))


def _big_frame_message(side=1100) -> bytes:
    K = nudge.world.PinholeIntrinsics(fx=side / 2, fy=side / 2, cx=side / 2 - 0.5, cy=side / 2 - 0.5,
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


def test_oversize_snapshot_is_dropped_by_the_client_and_reported():
    pub, addr = _fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=5.0, max_message_bytes=64 * 1024)
    big = snapshot_message(VoxelESDF(torch.full((40, 40, 40), 0.05), (0, 0, 0), 0.02, stamp=time.time()), 1)
    t_end = time.monotonic() + 5.0
    while client.disconnects < 1 and time.monotonic() < t_end:
        pub.send(big)
        time.sleep(0.05)
    s = client.snapshot()
    assert not s.ok and "max_message_bytes" in s.reason and client.disconnects >= 1
    wait_for(client, lambda s: s.ok or pub.send(snapshot_message(_small_esdf(), 2)) or False, timeout=5.0)
    pub.close(0)
    client.close()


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


def _publish_big_maps(addr: str, n: int, hz: float, seconds: float) -> None:  # runs in a spawned process
    import torch

    torch.set_num_threads(1)
    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 2)  # like EsdfServer: a slow link drops old maps instead of queueing them
    pub.bind(addr)
    values = torch.full((n, n, n), 0.05)
    t_end, seq = time.monotonic() + seconds, 0
    while time.monotonic() < t_end:
        seq += 1
        pub.send(snapshot_message(VoxelESDF._trusted(values, (0, 0, 0), 0.02, 0.1, time.time()), seq), copy=False)
        time.sleep(1.0 / hz)


def test_snapshot_stays_within_its_timeout_while_large_maps_arrive():
    addr = f"tcp://127.0.0.1:{free_port()}"
    proc = multiprocessing.get_context("spawn").Process(target=_publish_big_maps, args=(addr, 200, 10.0, 15.0),
                                                        daemon=True)
    proc.start()
    client = EsdfClient(addr, timeout_s=0.02, max_age_s=2.0)

    def loop(c, seconds):
        times, ok = [], 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            ok += c.snapshot().ok
            times.append(time.perf_counter() - t0)
            time.sleep(0.002)
        return max(times), ok

    idle = EsdfClient(f"tcp://127.0.0.1:{free_port()}", timeout_s=0.02)  # baseline: this machine's jitter
    try:
        base, _ = loop(idle, 1.0)
        idle.close()
        wait_for(client, lambda s: s.ok, timeout=15.0)
        worst, ok = loop(client, 2.0)
        # 32 MB maps (200^3) arrive 10 times a second, the case that stalled the control loop for up to
        # 57 ms before; the receiver thread never holds the GIL for long.
        assert ok > 0 and worst < max(0.07, base + 0.05), \
            f"snapshot() took up to {1e3 * worst:.0f} ms (idle baseline {1e3 * base:.0f} ms)"
    finally:
        client.close()
        proc.join(10)
