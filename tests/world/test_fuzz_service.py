"""Seeded fuzz / property tests for maps, freshness and the service under load (bounded:
the whole file runs in well under a minute). Every case either raises a clear
``ValueError`` (``ProtocolError``) or gives a usable result; never another exception,
a silently empty map, or a stale map reported fresh."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from test_voxel_raycast import INTR, look_at, ray_cast

from nudge.perception import DepthFrame, PinholeIntrinsics
from nudge.world import VoxelESDF
from nudge.world.service import EsdfServer
from nudge.world.service.client import map_age
from nudge.world.service.wire import ProtocolError, frame_message, parse_frame, parse_snapshot, snapshot_message

zmq = pytest.importorskip("zmq")
LOOPBACK = "tcp://127.0.0.1:*"
ODD = [float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e-12, 1e39, 1e300]


def _value(rng, good):
    return good if rng.random() < 0.6 else ODD[rng.integers(len(ODD))]


def test_maps_from_fuzzed_grids_raise_or_keep_every_obstacle():
    rng = np.random.default_rng(1301)
    for _ in range(300):
        origin = tuple(_value(rng, float(x)) for x in rng.uniform(-1, 0, 3))
        voxel = _value(rng, float(rng.uniform(0.01, 0.05)))
        band = _value(rng, 0.1)
        shape = tuple(int(n) for n in rng.integers(2, 24, 3))
        pts = torch.tensor(rng.uniform(-1, 1, (int(rng.integers(1, 30)), 3)))
        try:
            e = VoxelESDF.from_points(pts, origin, shape=shape, voxel_size=voxel, band=band)
        except ValueError:
            assert not (all(math.isfinite(o) and abs(o) <= 1e6 for o in origin) and 1e-5 <= voxel <= 1e6
                        and 0 < band <= 1e6 and band >= voxel)
            continue
        assert torch.isfinite(e.values).all()
        inside = ((pts >= torch.tensor(origin)) & (pts < torch.tensor(origin) + torch.tensor(shape) * voxel)).all(-1)
        if inside.any():  # an obstacle inside the grid never vanishes
            assert not e.is_empty and float(e.distance(pts[inside])[0].min()) < voxel


def _mutate(rng, msg: bytes) -> bytes:
    b = bytearray(msg)
    op = rng.integers(4)
    if op == 0:  # flip bytes (header or payload)
        for i in rng.integers(0, len(b), int(rng.integers(1, 8))):
            b[i] ^= int(rng.integers(1, 256))
    elif op == 1:
        b = b[:int(rng.integers(0, len(b)))]
    elif op == 2:
        b += rng.bytes(int(rng.integers(1, 64)))
    else:  # rewrite one header number
        i = b.find(b'"stamp": ')
        if i > 0:
            b[i + 9:i + 10] = rng.choice([b"-", b"9", b"N", b"1e999,"])
    return bytes(b)


def test_fuzzed_messages_parse_or_raise_protocol_errors():
    rng = np.random.default_rng(1302)
    K = PinholeIntrinsics(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)
    frame = frame_message(DepthFrame(torch.ones(24, 32), K, torch.eye(4, dtype=torch.float64), stamp=5.0), q=[0.1])
    snap = snapshot_message(VoxelESDF(torch.full((6, 5, 4), 0.05), (0, 0, 0), 0.02, stamp=5.0), 3)
    for _ in range(1500):
        for msg, parse in ((frame, parse_frame), (snap, parse_snapshot)):
            m = _mutate(rng, msg)
            try:
                out = parse(m)
            except ProtocolError:
                continue
            obj = out[0]
            if isinstance(obj, VoxelESDF):
                assert torch.isfinite(obj.values).all() and obj.oldest_stamp <= obj.stamp
            else:
                assert math.isfinite(obj.stamp) and torch.is_tensor(obj.depth)


def test_fuzzed_files_load_or_raise_value_errors(tmp_path):
    rng = np.random.default_rng(1303)
    VoxelESDF(torch.full((4, 4, 4), 0.05), (0, 0, 0), 0.02, stamp=1.0).save(tmp_path / "good.pt")
    good = (tmp_path / "good.pt").read_bytes()
    t_end = time.monotonic() + 10.0
    for i in range(150):
        if time.monotonic() > t_end:
            break
        path = tmp_path / f"f{i}.pt"
        path.write_bytes(_mutate(rng, good) if i % 3 else rng.bytes(int(rng.integers(0, 2048))))
        try:
            e = VoxelESDF.load(path)
        except ValueError as exc:
            assert str(path) in str(exc)
            continue
        assert torch.isfinite(e.values).all()


def test_freshness_property_never_younger_than_time_since_receipt():
    rng = np.random.default_rng(1304)
    for _ in range(20000):
        now = 1e9 + rng.uniform(-10, 10)
        recv_mono = rng.uniform(0, 100)
        since = rng.uniform(0, 5)
        oldest = now + rng.uniform(-5, 5)  # any stamp, future or past, a skewed clock
        a0 = max(0.0, now - since - oldest)
        age = map_age(oldest, a0, recv_mono, now + rng.uniform(-1, 1), recv_mono + since)
        assert age >= since - 1e-9 and age >= a0 - 1e-9


def _small_frame(stamp: float, camera_id: str, bad: str | None = None) -> DepthFrame:
    d = torch.from_numpy(_DEPTH).float()
    if bad == "mm":
        d = d * 1000
    return DepthFrame(d, INTR, torch.from_numpy(_T), stamp=stamp, camera_id=camera_id)


_T = look_at((1.5, 0.0, 0.8), (0.5, 0.0, 0.2))
_DEPTH = ray_cast(INTR, _T)


def test_fuzzed_backlogs_keep_the_caps_and_build_once_per_batch():
    rng = np.random.default_rng(1305)
    srv = EsdfServer(LOOPBACK, LOOPBACK, origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), max_age=2.0,
                     max_cameras=4, max_message_bytes=2**20)
    try:
        t0 = time.time() - 5.0
        for batch in range(12):
            msgs = []
            for _ in range(int(rng.integers(1, 12))):
                cam = f"c{rng.integers(8)}"
                kind = rng.choice(["ok", "ok", "ok", "mm", "future", "garbage", "big"])
                stamp = t0 + batch * 0.3 + rng.uniform(0, 0.3) + (100.0 if kind == "future" else 0.0)
                if kind == "garbage":
                    msgs.append(rng.bytes(int(rng.integers(0, 200))))
                elif kind == "big":
                    msgs.append(frame_message(_small_frame(stamp, cam)) + b"\0" * 2**20)
                else:
                    msgs.append(frame_message(_small_frame(stamp, cam, kind)))
            seq = srv.seq
            srv.fuse_backlog(msgs)
            assert srv.seq - seq <= 1  # at most one build and publish per batch
            assert len(srv._latest) <= 4
            newest = max(f.stamp for f in srv._latest.values()) if srv._latest else 0
            assert all(newest - f.stamp <= 2.0 for f in srv._latest.values())
        assert srv.seq > 0 and srv.errors > 0
    finally:
        srv.stop()


def test_fuzzed_inf_depths_are_no_return_in_every_builder():
    """+inf pixels (no return) in any share, beside NaN and zeros, at any stride and depth
    scale: never refused as millimetres, the same map as with NaN there, in the batch
    builder, the incremental one and the server."""
    from nudge.perception import DepthFilter
    from nudge.world import IncrementalESDF

    rng = np.random.default_rng(1306)
    grid = dict(origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), voxel_size=0.04)
    srv = EsdfServer(LOOPBACK, LOOPBACK, max_age=100.0, max_cameras=4, **grid)
    inc = IncrementalESDF(grid["origin"], extent=grid["extent"], voxel_size=0.04)
    try:
        for i in range(24):
            d = torch.from_numpy(_DEPTH).float()
            u = torch.from_numpy(rng.uniform(size=d.shape)).float()
            share = rng.uniform(0.0, 0.999)
            d = torch.where(u < share, torch.tensor(math.inf), d)
            d = torch.where((u > 0.999) & (u < 0.9995), torch.tensor(math.nan), d)
            scale = float(rng.choice([1.0, 0.001]))
            d = d / scale
            flt = DepthFilter(depth_scale=scale)
            stride = int(rng.integers(1, 4))
            f = DepthFrame(d, INTR, torch.from_numpy(_T), stamp=time.time() - 1.0 + i * 0.01, camera_id="c0")
            nan = DepthFrame(d.masked_fill(torch.isinf(d), math.nan), INTR, f.T_world_camera, stamp=f.stamp)
            got = VoxelESDF.from_depth(f, depth_filter=flt, stride=stride, **grid)
            want = VoxelESDF.from_depth(nan, depth_filter=flt, stride=stride, **grid)
            assert torch.equal(got.values, want.values)
            if scale == 1.0:
                assert torch.equal(inc.update(f).values, VoxelESDF.from_depth(f, **grid).values)
                assert srv.ingest(f) is not None, srv.last_error
        assert srv.errors == 0
    finally:
        srv.stop()
