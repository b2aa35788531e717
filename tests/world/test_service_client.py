"""The ESDF client on real loopback sockets (random free ports): the newest valid map within
its timeout, and an empty world with the reason when the server is down, killed, stalled,
malformed, future-stamped or oversize; closing, forking, budgets. Every test is time-bounded."""

from __future__ import annotations

import multiprocessing
import threading
import time

import numpy as np
import pytest
import torch
from _service import GRID, depth_frame, fake_pub, free_port, small_esdf, wait_for

from nudge.world import EmptyWorld, VoxelESDF
from nudge.world.service import DepthSender, EsdfClient, EsdfServer
from nudge.world.service.wire import encode, snapshot_message

zmq = pytest.importorskip("zmq")


def test_no_server_falls_back_within_the_timeout():
    client = EsdfClient(f"tcp://127.0.0.1:{free_port()}", timeout_s=0.02)  # nobody listens there
    t0 = time.perf_counter()
    s = client.snapshot()
    assert time.perf_counter() - t0 < 0.1
    assert isinstance(s.world, EmptyWorld) and s.world.is_empty and "no ESDF snapshot" in s.reason
    d, g = s.world.distance(torch.zeros(4, 3))
    assert torch.all(torch.isinf(d)) and torch.all(g == 0)
    client.close()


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


def test_stalled_server_goes_stale_within_max_age():
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.3)

    def got(s):
        if not s.ok:
            pub.send(snapshot_message(small_esdf(), 1))
        return s.ok

    wait_for(client, got)
    time.sleep(0.35)  # the server stalls: nothing new arrives
    t0 = time.perf_counter()
    s = client.snapshot()
    assert time.perf_counter() - t0 < 0.05
    assert not s.ok and "stale" in s.reason and s.age_s > 0.3
    pub.send(snapshot_message(small_esdf(stamp=time.time() - 10.0), 2))  # an old capture is stale too
    time.sleep(0.05)
    assert not client.snapshot().ok
    pub.close(0)
    client.close()


def test_malformed_messages_mean_no_guidance_then_recover():
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=1.0)
    bad = [b"garbage", b"NUDGE\x01\xff\xff\xff\xff", encode("esdf", dict(origin=[0, 0, 0]), np.zeros((2, 2, 2),
                                                                                                    np.float32)),
           snapshot_message(small_esdf(), 1)[:-4],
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
            pub.send(snapshot_message(small_esdf(), 2))
        return s.ok

    assert wait_for(client, got).seq == 2
    pub.close(0)
    client.close()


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


def test_future_stamped_snapshot_means_no_guidance():
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.5)

    def got(s):
        pub.send(snapshot_message(small_esdf(stamp=time.time() + 3600), 1))
        return s.seq == 1

    s = wait_for(client, got)
    assert not s.ok and "future" in s.reason and s.world.is_empty
    pub.close(0)
    client.close()


def test_snapshot_returns_within_its_budget_and_first_query_is_fast():
    pub, addr = fake_pub()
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
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.5, max_future_s=0.1)
    t0 = time.time()
    _send_until(pub, snapshot_message(small_esdf(stamp=t0 + 1.0), 7),
                lambda: client.errors > 0 or client.snapshot().seq == 7)
    pub.close(0)  # a dead server: nothing new arrives
    s = client.snapshot()
    assert not s.ok and "future" in s.reason and s.seq == 7
    time.sleep(max(0.0, t0 + 1.2 - time.time()))  # the stamp is now 0.2 s in the past
    s = client.snapshot()
    assert not s.ok and s.world.is_empty, "a map rejected for its future stamp was later reported fresh"
    client.close()


def test_age_counts_from_receipt_whatever_the_stamp_says():
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=0.3, max_future_s=0.5)
    t0 = time.time()
    _send_until(pub, snapshot_message(small_esdf(stamp=t0 + 0.45), 1), lambda: client.snapshot().seq == 1)
    pub.close(0)
    t_recv = time.monotonic()
    time.sleep(0.4)  # received >= 0.4 s ago; by its stamp it would be about -0.05 s old
    s = client.snapshot()
    assert not s.ok and "stale" in s.reason and s.age_s >= time.monotonic() - t_recv - 0.05
    client.close()


def test_oversize_snapshot_is_dropped_by_the_client_and_reported():
    pub, addr = fake_pub()
    client = EsdfClient(addr, timeout_s=0.01, max_age_s=5.0, max_message_bytes=64 * 1024)
    big = snapshot_message(VoxelESDF(torch.full((40, 40, 40), 0.05), (0, 0, 0), 0.02, stamp=time.time()), 1)
    t_end = time.monotonic() + 5.0
    while client.disconnects < 1 and time.monotonic() < t_end:
        pub.send(big)
        time.sleep(0.05)
    s = client.snapshot()
    assert not s.ok and "max_message_bytes" in s.reason and client.disconnects >= 1
    wait_for(client, lambda s: s.ok or pub.send(snapshot_message(small_esdf(), 2)) or False, timeout=5.0)
    pub.close(0)
    client.close()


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


@pytest.mark.slow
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
