"""The ESDF service's wire format (:mod:`nudge.world.service.wire`): round trips, and every
malformed, hostile or inconsistent message a ``ProtocolError`` naming the field. No sockets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _service import depth_frame, small_esdf
from test_voxel_raycast import INTR

from nudge.perception import DepthFrame
from nudge.world.service.wire import (ProtocolError, decode, encode, frame_message, parse_frame, parse_snapshot,
                                     snapshot_message)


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
    esdf = decode(snapshot_message(small_esdf(), 3))[0]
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
    snap = {k: v for k, v in decode(snapshot_message(small_esdf(), 1))[0].items()
            if k not in ("kind", "dtype", "shape")}
    for field, value in (("voxel_size", 1e-9), ("band", 0.0)):
        with pytest.raises(ProtocolError, match="bad snapshot geometry"):
            parse_snapshot(encode("esdf", dict(snap, **{field: value}), np.zeros((4, 4, 4), np.float32)))
    with pytest.raises(ProtocolError, match="bad snapshot geometry"):
        parse_snapshot(encode("esdf", snap, np.zeros((1, 4, 4), np.float32)))
