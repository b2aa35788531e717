"""Faults of the live ESDF service (issue 23): the camera cap never locks a live camera out,
badly stamped frames are rejected and counted without touching the map, meta-device
tensors are named, and two "any free port" addresses are two addresses."""

from __future__ import annotations

import math
import time

import pytest
import torch
from test_voxel_raycast import BOXES, INTR, look_at, ray_cast

from nudge.cli import serve_esdf
from nudge.perception import DepthFrame
from nudge.world import VoxelESDF

zmq = pytest.importorskip("zmq")
from nudge.world.service import EsdfServer  # noqa: E402

LOOPBACK = "tcp://127.0.0.1:*"
GRID = dict(origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), voxel_size=0.02)
T0 = torch.from_numpy(look_at((1.5, 0.0, 0.8), (0.5, 0.0, 0.2)))
DEPTH = torch.from_numpy(ray_cast(INTR, T0.numpy(), boxes=BOXES)).float()


def frame(cam: str, stamp, depth=DEPTH, T=T0, **kw) -> DepthFrame:
    return DepthFrame(depth, INTR, T, stamp=stamp, camera_id=cam, **kw)


@pytest.fixture
def server():
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=0.5, max_cameras=4, **GRID)
    yield srv
    srv.stop()


def test_one_shot_camera_ids_never_lock_a_live_camera_out(server):
    now = time.time()
    assert server.ingest(frame("real", now - 3.0)) is not None
    for i in range(4):  # a burst of one-shot ids fills every slot; the real camera's frame ages out
        server.ingest(frame(f"burst{i}", now - 2.0))
    assert sorted(server._latest) == [f"burst{i}" for i in range(4)]
    esdf = server.ingest(frame("real", now))  # the burst ids never send again
    assert esdf is not None and sorted(server._latest) == ["real"]
    assert server.dropped["expired"] == 4 and server.dropped["cameras"] == 0
    ref = VoxelESDF.from_depth(frame("real", now), GRID["origin"], extent=GRID["extent"])
    assert torch.equal(esdf.values, ref.values)  # the real camera's obstacles are in the map


def test_a_camera_fused_before_takes_the_stalest_slot_when_none_expired(server):
    now = time.time()
    server.ingest(frame("real", now - 0.9))
    for i in range(4):  # live ids (within max_age of each other) fill the slots
        server.ingest(frame(f"c{i}", now - 0.3 + 0.01 * i))
    assert "real" not in server._latest
    assert server.ingest(frame("new", now - 0.2)) is None and server.dropped["cameras"] == 1  # never fused
    assert "max_cameras=4" in server.last_error
    assert server.ingest(frame("real", now - 0.1)) is not None  # fused before: never locked out
    assert "real" in server._latest and "c0" not in server._latest and server.dropped["evicted"] == 1


@pytest.mark.parametrize("stamp", [math.nan, -math.inf, math.inf, None, True, "now"],
                         ids=["nan", "-inf", "inf", "None", "bool", "str"])
def test_a_badly_stamped_frame_is_rejected_counted_and_the_map_stays(server, stamp):
    good = server.ingest(frame("A", time.time() - 0.1))
    seq, fused = server.seq, dict(server._latest)
    assert server.ingest(frame("A", stamp)) is None
    assert server.seq == seq and server._latest == fused  # no new (empty) map published
    assert server.dropped["stamp"] == 1 and server.errors == 1
    assert "stamp" in server.last_error and "'A'" in server.last_error
    assert not good.is_empty


def test_meta_device_tensors_are_named(server):
    now = time.time()
    for kw, name in ((dict(depth=DEPTH.to("meta")), "depth"), (dict(T=T0.to("meta")), "T_world_camera"),
                     (dict(exclude=torch.zeros(INTR.height, INTR.width, dtype=torch.bool, device="meta")),
                      "exclude")):
        assert server.ingest(frame("A", now, **kw)) is None
        assert server.last_error.startswith(f"{name} is a meta-device tensor")
        with pytest.raises(ValueError, match=f"^{name} is a meta-device tensor"):
            VoxelESDF.from_depth(frame("A", now, **kw), GRID["origin"], extent=GRID["extent"])
    with pytest.raises(ValueError, match="^values is a meta-device tensor"):
        VoxelESDF(torch.zeros(4, 4, 4, device="meta"), (0, 0, 0), 0.02)


def test_two_any_free_port_addresses_are_two_addresses():
    p = serve_esdf.argparse.ArgumentParser()
    serve_esdf.add_arguments(p)
    args = p.parse_args(["--frames", LOOPBACK, "--snapshots", LOOPBACK, "--extent", "0.2", "0.2", "0.2"])
    serve_esdf.check_arguments(args)  # each bind takes its own free port
    args = p.parse_args(["--frames", "tcp://127.0.0.1:5999", "--snapshots", "tcp://127.0.0.1:5999"])
    with pytest.raises(ValueError, match="both"):
        serve_esdf.check_arguments(args)


def test_camera_slots_policy():
    from nudge.world.cameras import CameraSlots, check_stamp

    slots = CameraSlots(2, max_age=1.0)
    assert slots.admit("a", 0.0, {}) == [] and slots.admit("a", 5.0, {"a": 0.0, "b": 0.0}) == []
    with pytest.raises(ValueError, match="max_cameras=2"):
        slots.admit("c", 0.5, {"a": 0.0, "b": 0.2})
    assert slots.admit("c", 1.1, {"a": 0.0, "b": 0.2}) == ["a"]  # a is 1.1 s behind c
    slots.fused(["a", "b"])
    assert slots.admit("a", 0.5, {"b": 0.2, "c": 0.4}) == ["b"]  # fused before: the stalest slot
    small = CameraSlots(1, known=2)
    small.fused(["x", "y", "z"])
    assert not small.was_fused("x") and small.was_fused("z")  # bounded memory
    for bad in (math.nan, math.inf, None, False):
        with pytest.raises(ValueError, match="cam"):
            check_stamp(bad, "cam")
    with pytest.raises(ValueError, match="max_cameras"):
        CameraSlots(0)
    with pytest.raises(ValueError, match="max_age"):
        CameraSlots(1, max_age=math.nan)
