"""The ESDF service's wire format: single-part ZMQ messages (so SUB sockets can CONFLATE).

Layout: ``MAGIC (6 bytes) | uint32 little-endian header length | JSON header | raw
C-order array bytes``. The header holds ``kind`` ("depth" or "esdf"), ``dtype``,
``shape`` and the kind's fields; every decoder validates all of it and raises
:class:`ProtocolError` (a ``ValueError``) on anything inconsistent.

- depth: ``fx, fy, cx, cy, width, height`` (pixels), ``T_world_camera`` (16 numbers,
  row-major), ``stamp`` (capture time, ``time.time()`` seconds), ``camera_id``, and
  optionally ``q`` (joints at capture, for the self-filter); payload ``[H, W]`` depth.
- esdf (``version`` 2): ``origin`` (3, metres), ``voxel_size``, ``band``, ``stamp`` (the
  newest fused frame's capture time), ``oldest_stamp`` (the oldest fused frame's capture
  time, ``<= stamp``: the client judges a map's freshness by it), ``seq``; payload
  ``[nx, ny, nz]`` float32 signed distances. A snapshot without ``version`` (version 1,
  which had no ``oldest_stamp``) or of another version is rejected, naming both.

Sizes: a message larger than the receiver's cap never reaches these decoders -- the
sockets set ZMQ's ``MAXMSGSIZE`` (``DEFAULT_MAX_FRAME_BYTES`` for depth frames,
:func:`max_snapshot_bytes` for snapshots), which drops it (and the sender's connection)
before it is buffered. Decoding takes ``bytes`` or any buffer (a ``zmq.Frame``'s
``memoryview``): with ``copy=False`` the array is a view of the message, no copy made.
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

from nudge._checks import check_data
from nudge.perception.depth import DepthFrame, PinholeIntrinsics
from nudge.world.voxel import DEFAULT_MAX_VOXELS, VoxelESDF

__all__ = [
    "DEFAULT_MAX_FRAME_BYTES",
    "SNAPSHOT_VERSION",
    "ProtocolError",
    "decode",
    "max_snapshot_bytes",
    "peek_header",
    "encode",
    "frame_key",
    "frame_message",
    "parse_frame",
    "parse_snapshot",
    "snapshot_buffer",
    "snapshot_message",
]

MAGIC = b"NUDGE\x01"
_DTYPES = {"float32": np.float32, "float64": np.float64, "uint16": np.uint16}
MAX_HEADER = 64 * 1024
MAX_NDIM = 4
SNAPSHOT_VERSION = 2
DEFAULT_MAX_FRAME_BYTES = 32 * 2**20
"""Default cap on one depth-frame message (32 MiB: a 2048x2048 float64 depth image)."""


def max_snapshot_bytes(max_voxels: int = DEFAULT_MAX_VOXELS) -> int:
    """The largest valid snapshot message: a float32 grid of ``max_voxels`` voxels plus the header."""
    return len(MAGIC) + 4 + MAX_HEADER + 4 * int(max_voxels)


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


def _view(buf) -> memoryview:
    if isinstance(buf, (bytes, bytearray, memoryview)):
        mv = memoryview(buf)
    elif hasattr(buf, "buffer"):  # a zmq.Frame (received with copy=False)
        mv = buf.buffer
    else:
        raise ProtocolError("message too short")
    if mv.ndim != 1 or mv.itemsize != 1:
        mv = mv.cast("B")
    return mv


def peek_header(buf) -> tuple[dict, memoryview, int]:
    """Validate ``MAGIC | length | JSON header`` and return ``(header, buffer, payload
    offset)`` without touching the payload (cheap at any message size)."""
    mv = _view(buf)
    if len(mv) < len(MAGIC) + 4:
        raise ProtocolError("message too short")
    if mv[:len(MAGIC)].tobytes() != MAGIC:
        raise ProtocolError("bad magic (not a nudge ESDF message)")
    (n,) = struct.unpack_from("<I", mv, len(MAGIC))
    start = len(MAGIC) + 4
    if n > MAX_HEADER or start + n > len(mv):
        raise ProtocolError(f"bad header length {n}")
    try:
        h = json.loads(mv[start:start + n].tobytes())
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"bad header: not JSON ({type(exc).__name__})") from exc
    if not isinstance(h, dict):
        raise ProtocolError("bad header: not a JSON object")
    return h, mv, start + n


def decode(buf, copy: bool = True) -> tuple[dict, np.ndarray]:
    """Inverse of :func:`encode`; raises :class:`ProtocolError` on any inconsistency.

    ``copy=False`` returns the array as a view of ``buf`` (zero-copy; it keeps ``buf``
    alive) when ``buf`` is writable, e.g. a received ``zmq.Frame``; else a copy."""
    h, mv, start = peek_header(buf)
    if not isinstance(h.get("dtype"), str) or h["dtype"] not in _DTYPES:
        raise ProtocolError(f"bad header: dtype must be one of {sorted(_DTYPES)}")
    dt = np.dtype(_DTYPES[h["dtype"]])
    shape = h.get("shape")
    if not (isinstance(shape, list) and len(shape) <= MAX_NDIM and all(_is_int(x) and 0 <= x < 2**31 for x in shape)):
        raise ProtocolError(f"bad header: shape must be a list of at most {MAX_NDIM} integers in [0, 2**31), "
                            f"got {shape!r}"[:300])
    shape = tuple(shape)
    n_payload = len(mv) - start
    if n_payload != dt.itemsize * math.prod(shape):  # Python ints: no overflow
        raise ProtocolError(f"payload has {n_payload} bytes, header says {shape} x {dt}")
    arr = np.frombuffer(mv, dtype=dt, count=math.prod(shape), offset=start).reshape(shape)
    if copy or not arr.flags.writeable:
        arr = arr.copy()  # numpy copies without holding the GIL
    return h, arr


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
    check_data(frame.depth, "depth")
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


def frame_key(header: dict) -> tuple[str, float]:
    """``(camera_id, stamp)`` of a depth-frame header (from :func:`peek_header`), validated."""
    if header.get("kind") != "depth":
        raise ProtocolError("expected a 2-D 'depth' message")
    cam = header.get("camera_id", "cam0")
    if not isinstance(cam, str) or not cam:
        raise ProtocolError(f"header field 'camera_id' must be a non-empty string, got {cam!r}"[:300])
    return cam, _number(header, "stamp")


def parse_frame(buf, copy: bool = True) -> tuple[DepthFrame, list[float] | None]:
    """Decode and validate a depth-frame message (raises :class:`ProtocolError`);
    ``copy=False``: the depth is a view of the received message (see :func:`decode`)."""
    h, d = decode(buf, copy=copy)
    if h.get("kind") != "depth" or d.ndim != 2:
        raise ProtocolError("expected a 2-D 'depth' message")
    d = d if d.flags.writeable else d.copy()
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


def _snapshot_header(esdf: VoxelESDF, seq: int) -> dict:
    stamp = esdf.stamp if esdf.stamp is not None else time.time()
    oldest = getattr(esdf, "oldest_stamp", None)
    return dict(version=SNAPSHOT_VERSION, origin=list(esdf.origin), voxel_size=esdf.voxel_size, band=esdf.band,
                seq=int(seq), stamp=stamp, oldest_stamp=min(stamp, oldest) if oldest is not None else stamp)


def snapshot_message(esdf: VoxelESDF, seq: int) -> bytes:
    """Encode an ESDF snapshot (values float32 plus grid geometry, stamps and sequence number)."""
    return encode("esdf", _snapshot_header(esdf, seq), esdf.values.detach().cpu().to(torch.float32).numpy())


def snapshot_buffer(esdf: VoxelESDF, seq: int) -> np.ndarray:
    """:func:`snapshot_message` as one uint8 buffer (a numpy array), allocated and filled
    by torch without holding the GIL, for ``send(..., copy=False)``: large maps never stall
    other threads of the sending process."""
    values = esdf.values.detach().cpu().to(torch.float32)
    h = json.dumps(dict(_snapshot_header(esdf, seq), kind="esdf", dtype="float32",
                        shape=list(values.shape))).encode()
    h += b" " * (-(len(MAGIC) + 4 + len(h)) % 4)  # JSON allows trailing blanks: payload 4-byte aligned
    prefix = MAGIC + struct.pack("<I", len(h)) + h
    out = torch.empty(len(prefix) + 4 * values.numel(), dtype=torch.uint8)  # allocated without the GIL
    out[:len(prefix)] = torch.frombuffer(bytearray(prefix), dtype=torch.uint8)
    out[len(prefix):].view(torch.float32).view(values.shape).copy_(values)
    return out.numpy()


def parse_snapshot(buf, device=None) -> tuple[VoxelESDF, int]:
    """Decode and validate a snapshot message -> ``(VoxelESDF, seq)``.

    Large maps: pass the received ``zmq.Frame`` (or a writable buffer); the values are
    read in place and copied once by torch ops, which do not hold the GIL."""
    h, v = decode(buf, copy=False)
    if h.get("kind") != "esdf" or v.ndim != 3 or v.dtype != np.float32:
        raise ProtocolError("expected a 3-D float32 'esdf' message")
    version = h.get("version", 1)
    if version != SNAPSHOT_VERSION:
        raise ProtocolError(f"snapshot wire version {version!r}, this client reads version {SNAPSHOT_VERSION} "
                            f"(update the server and its clients together)"[:300])
    t = torch.from_numpy(v)
    stamp, oldest = _number(h, "stamp"), _number(h, "oldest_stamp")
    if oldest > stamp:
        raise ProtocolError(f"header field 'oldest_stamp' ({oldest}) must be <= 'stamp' ({stamp})")
    origin, voxel_size, band, seq = _floats(h, "origin", 3), _number(h, "voxel_size"), _number(h, "band"), \
        _integer(h, "seq")
    try:  # checks finiteness in the same pass as emptiness, holding no GIL over the grid
        esdf = VoxelESDF._from_buffer(t.to(device or "cpu"), origin, voxel_size, band, stamp, oldest)
    except ValueError as exc:
        if str(exc).startswith("values contain"):
            raise ProtocolError(f"snapshot {exc}") from exc
        raise ProtocolError(f"bad snapshot geometry: {exc}") from exc
    return esdf, seq
