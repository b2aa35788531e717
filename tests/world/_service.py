"""What the ESDF service tests share: the grid, a ray-cast depth frame, a wait loop, free
loopback ports and a bare PUB socket standing in for a server (the ``server`` fixture is in
the conftest). Split by component: ``test_service_wire.py`` (message format),
``test_service_server.py`` (frames in, maps out), ``test_service_client.py`` (snapshots,
fallbacks, budgets), ``test_service_live.py`` (``LiveWorld`` and guidance on a live map)."""

from __future__ import annotations

import time

import torch
from test_voxel_raycast import BOXES, INTR, look_at, ray_cast

from nudge.perception import DepthFrame
from nudge.world import VoxelESDF
from nudge.world.service import EsdfClient

__all__ = ["LOOPBACK", "GRID", "T0", "BASE", "depth_frame", "frame_named", "wait_for", "free_port", "fake_pub",
           "small_esdf"]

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


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def fake_pub():
    import zmq

    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(LOOPBACK)
    return pub, pub.getsockopt(zmq.LAST_ENDPOINT).decode()


def small_esdf(value=0.05, stamp=None, band=0.1):
    return VoxelESDF(torch.full((4, 4, 4), value), (0, 0, 0), 0.02, band=band,
                     stamp=time.time() if stamp is None else stamp)


BASE = time.time() - 10.0  # recent: within any max_age the tests use


def frame_named(camera_id: str, stamp: float) -> DepthFrame:
    f = depth_frame(stamp=BASE + stamp)
    return DepthFrame(f.depth, f.intrinsics, f.T_world_camera, stamp=f.stamp, camera_id=camera_id)
