"""The ESDF service's wire format: single-part ZMQ messages (so SUB sockets can CONFLATE).

Layout: ``MAGIC (6 bytes) | uint32 little-endian header length | JSON header | raw
C-order array bytes``. The header holds ``kind`` ("depth" or "esdf"), ``dtype``,
``shape`` and the kind's fields; every decoder validates all of it and raises
:class:`ProtocolError` (a ``ValueError``) on anything inconsistent.

- depth: ``fx, fy, cx, cy, width, height`` (pixels), ``T_world_camera`` (16 numbers,
  row-major), ``stamp`` (capture time, ``time.time()`` seconds), ``camera_id``, and
  optionally ``q`` (joints at capture, for the self-filter); payload ``[H, W]`` depth.
- esdf: ``origin`` (3, metres), ``voxel_size``, ``band``, ``stamp``, ``seq``; payload
  ``[nx, ny, nz]`` float32 signed distances.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from collections.abc import Sequence

import numpy as np
import torch

from nudge.world.perception import DepthFrame, PinholeIntrinsics
from nudge.world.voxel import VoxelESDF

__all__ = [
    "ProtocolError",
    "decode",
    "encode",
    "frame_message",
    "parse_frame",
    "parse_snapshot",
    "snapshot_message",
]

MAGIC = b"NUDGE\x01"
_DTYPES = {"float32": np.float32, "float64": np.float64, "uint16": np.uint16}
MAX_HEADER = 64 * 1024
MAX_NDIM = 4


class ProtocolError(ValueError):
    """A message that does not follow the wire format (says what is wrong)."""


def encode(kind: str, header: dict, array: np.ndarray) -> bytes:
    """``MAGIC | uint32 header length | JSON header | raw C-order array bytes``."""
    arr = np.ascontiguousarray(array)
    name = {np.dtype(v): k for k, v in _DTYPES.items()}.get(arr.dtype)
    if name is None:
        raise ProtocolError(f"unsupported array dtype {arr.dtype}")
    h = json.dumps(dict(header, kind=kind, dtype=name, shape=list(arr.shape))).encode()
    return MAGIC + struct.pack("<I", len(h)) + h + arr.tobytes()


def decode(buf: bytes) -> tuple[dict, np.ndarray]:
    """Inverse of :func:`encode`; raises :class:`ProtocolError` on any inconsistency."""
    if not isinstance(buf, (bytes, bytearray, memoryview)) or len(buf) < len(MAGIC) + 4:
        raise ProtocolError("message too short")
    buf = bytes(buf)
    if buf[:len(MAGIC)] != MAGIC:
        raise ProtocolError("bad magic (not a nudge ESDF message)")
    (n,) = struct.unpack_from("<I", buf, len(MAGIC))
    start = len(MAGIC) + 4
    if n > MAX_HEADER or start + n > len(buf):
        raise ProtocolError(f"bad header length {n}")
    try:
        h = json.loads(buf[start:start + n])
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"bad header: not JSON ({type(exc).__name__})") from exc
    if not isinstance(h, dict) or not isinstance(h.get("dtype"), str) or h["dtype"] not in _DTYPES:
        raise ProtocolError(f"bad header: dtype must be one of {sorted(_DTYPES)}")
    dt = np.dtype(_DTYPES[h["dtype"]])
    shape = h.get("shape")
    if not (isinstance(shape, list) and len(shape) <= MAX_NDIM and all(_is_int(x) and 0 <= x < 2**31 for x in shape)):
        raise ProtocolError(f"bad header: shape must be a list of at most {MAX_NDIM} integers in [0, 2**31), "
                            f"got {shape!r}"[:300])
    shape = tuple(shape)
    payload = buf[start + n:]
    if len(payload) != dt.itemsize * math.prod(shape):  # Python ints: no overflow
        raise ProtocolError(f"payload has {len(payload)} bytes, header says {shape} x {dt}")
    return h, np.frombuffer(payload, dtype=dt).reshape(shape).copy()


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite(x: object) -> float | None:
    """``float(x)`` for a finite JSON number (not a bool), else None."""
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return None
    try:
        f = float(x)
    except OverflowError:  # an integer beyond float range
        return None
    return f if math.isfinite(f) else None


def _floats(h: dict, key: str, n: int | None) -> list[float]:
    """A list of ``n`` finite numbers (any length if ``n`` is None)."""
    v = h.get(key)
    out = [_finite(x) for x in v] if isinstance(v, list) else None
    if out is None or (n is not None and len(out) != n) or any(x is None for x in out):
        raise ProtocolError(f"header field {key!r} must be a list of {n or 'some'} finite numbers")
    return out  # type: ignore[return-value]


def _number(h: dict, key: str) -> float:
    v = _finite(h.get(key))
    if v is None:
        raise ProtocolError(f"header field {key!r} must be a finite number")
    return v


def _integer(h: dict, key: str) -> int:
    v = h.get(key)
    if not _is_int(v):
        raise ProtocolError(f"header field {key!r} must be an integer, got {v!r}")
    return v  # type: ignore[return-value]


def frame_message(frame: DepthFrame, q: Sequence[float] | None = None) -> bytes:
    """Encode a depth frame (intrinsics, ``T_world_camera``, capture stamp, optional joints)."""
    K = frame.intrinsics
    d = frame.depth.detach().cpu().numpy() if isinstance(frame.depth, torch.Tensor) else np.asarray(frame.depth)
    T = torch.as_tensor(frame.T_world_camera, dtype=torch.float64).reshape(-1).tolist()
    h = dict(fx=float(K.fx), fy=float(K.fy), cx=float(K.cx), cy=float(K.cy), width=int(K.width),
             height=int(K.height), T_world_camera=T, camera_id=str(frame.camera_id),
             stamp=float(frame.stamp) if frame.stamp is not None else time.time())
    if q is None and frame.q is not None:
        q = torch.as_tensor(frame.q).reshape(-1).tolist()
    if q is not None:
        h["q"] = [float(x) for x in q]
    return encode("depth", h, d)


@contextlib.contextmanager
def _checked(what: str):
    """Re-raise a constructor's ``ValueError`` (bad intrinsics, grid geometry) as a ProtocolError."""
    try:
        yield
    except ProtocolError:
        raise
    except ValueError as exc:
        raise ProtocolError(f"bad {what}: {exc}") from exc


def parse_frame(buf: bytes) -> tuple[DepthFrame, list[float] | None]:
    """Decode and validate a depth-frame message (raises :class:`ProtocolError`)."""
    h, d = decode(buf)
    if h.get("kind") != "depth" or d.ndim != 2:
        raise ProtocolError("expected a 2-D 'depth' message")
    with _checked("intrinsics"):
        K = PinholeIntrinsics(_number(h, "fx"), _number(h, "fy"), _number(h, "cx"), _number(h, "cy"),
                              _integer(h, "width"), _integer(h, "height"))
    if d.shape != (K.height, K.width):
        raise ProtocolError(f"depth payload has shape {d.shape}, header says {K.height}x{K.width}")
    T = torch.tensor(_floats(h, "T_world_camera", 16), dtype=torch.float64).reshape(4, 4)
    q = _floats(h, "q", None) if "q" in h else None
    cam = h.get("camera_id", "cam0")
    if not isinstance(cam, str) or not cam:
        raise ProtocolError(f"header field 'camera_id' must be a non-empty string, got {cam!r}")
    return DepthFrame(torch.from_numpy(d), K, T, stamp=_number(h, "stamp"), camera_id=cam, q=q), q


def snapshot_message(esdf: VoxelESDF, seq: int) -> bytes:
    """Encode an ESDF snapshot (values float32 plus grid geometry, stamp and sequence number)."""
    h = dict(origin=list(esdf.origin), voxel_size=esdf.voxel_size, band=esdf.band, seq=int(seq),
             stamp=esdf.stamp if esdf.stamp is not None else time.time())
    return encode("esdf", h, esdf.values.detach().cpu().to(torch.float32).numpy())


def parse_snapshot(buf: bytes, device=None) -> tuple[VoxelESDF, int]:
    """Decode and validate a snapshot message -> ``(VoxelESDF, seq)``."""
    h, v = decode(buf)
    if h.get("kind") != "esdf" or v.ndim != 3 or v.dtype != np.float32:
        raise ProtocolError("expected a 3-D float32 'esdf' message")
    if not np.isfinite(v).all():
        raise ProtocolError("snapshot values contain NaN/Inf")
    with _checked("snapshot geometry"):
        esdf = VoxelESDF(torch.from_numpy(v).to(device or "cpu"), _floats(h, "origin", 3),
                         _number(h, "voxel_size"), band=_number(h, "band"), stamp=_number(h, "stamp"))
    return esdf, _integer(h, "seq")


