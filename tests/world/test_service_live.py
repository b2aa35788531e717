"""``LiveWorld`` over the ESDF client: one consistent snapshot per control step under
concurrent updates and queries, and a guide that sees an empty world and says so."""

from __future__ import annotations

import threading
import time

import pytest
import torch
from _service import fake_pub, small_esdf

import nudge
from nudge.world import VoxelESDF
from nudge.world.service import EsdfClient, LiveWorld, Snapshot
from nudge.world.service.wire import snapshot_message

zmq = pytest.importorskip("zmq")


def test_guide_sees_an_empty_world_and_says_so():
    robot = nudge.load_robot("panda")
    world = LiveWorld(EsdfClient("tcp://127.0.0.1:1", timeout_s=0.0))
    world.refresh()
    guide = nudge.Guide(nudge.CollisionCost(robot, world), nudge.decoders.JointPose(robot), w=1.0)
    A = torch.rand(4, robot.n_q)
    out, info = guide(A, torch.zeros(robot.n_q), step=1, num_steps=10)
    assert out is A and info.reason == "empty world"
    world.client.close()


def test_refresh_from_several_threads_is_safe():
    pub, addr = fake_pub()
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


def test_concurrent_updates_and_queries_see_one_consistent_snapshot():
    pub, addr = fake_pub()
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
            return Snapshot(small_esdf(value=self.n * 1e-3, band=1e9), 0.0, self.n, "")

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
