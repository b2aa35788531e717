"""The frames side of the live ESDF service: the camera's sender and the fusing server.

    camera process --PUSH-->  [frames address]  EsdfServer  --PUB-->  [snapshots address]
      DepthSender                               (nudge serve-esdf)

Messages are single-part (:mod:`nudge.world.service.wire`). ``DepthSender.send`` never blocks
(a full queue drops the frame). ``EsdfServer`` keeps the newest frame per camera
(frames older than ``max_age`` s behind the newest are dropped, so removed obstacles
disappear with the next frame), rebuilds the ESDF from them (several cameras -> one
map, each frame self-filtered at the joints it was captured with) and publishes an
immutable snapshot stamped with the newest capture time and the oldest fused frame's
(``oldest_stamp``: the client judges freshness by it, so a dead camera's obstacle is
never served as fresh). Malformed, out-of-order, future-stamped and badly stamped (NaN, inf,
None: ``dropped["stamp"]``) frames are counted and skipped without touching the fused set. Clocks: stamps are ``time.time()`` seconds.

Under load. ZMQ drops a message over ``max_message_bytes`` before buffering it
(``MAXMSGSIZE``; it also drops that sender's connection, counted in ``disconnects``) and
queues at most ``max_queued`` messages per sender connection (``RCVHWM``). The serve
loop drains what queued up reading only headers, keeps per camera the two newest
candidates (older ones are dropped, counted in ``dropped["superseded"]``), admits at most
``max_cameras`` cameras (:mod:`nudge.world.cameras`: expired slots free themselves, a
camera fused before is never locked out; frames of more are dropped,
``dropped["cameras"]``), and then
builds one map from the whole batch: memory stays bounded by the caps, and the newest
frame never waits behind old ones' builds.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence

import torch

from nudge.perception.depth import DepthFilter, DepthFrame
from nudge.world.cameras import CameraSlots, check_stamp
from nudge.world.service.snapshot import require_zmq
from nudge.world.voxel import VoxelESDF, grid_shape
from nudge.world.service.wire import (
    DEFAULT_MAX_FRAME_BYTES,
    frame_key,
    frame_message,
    parse_frame,
    peek_header,
    snapshot_buffer,
)

__all__ = ["DepthSender", "EsdfServer"]


class DepthSender:
    """Camera side: ``send(frame, q=None)`` pushes a frame without ever blocking."""

    def __init__(self, address: str, hwm: int = 2) -> None:
        zmq = require_zmq()
        self._sock = zmq.Context.instance().socket(zmq.PUSH)
        self._sock.setsockopt(zmq.SNDHWM, hwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.IMMEDIATE, 1)  # queue only to a connected server: no stale backlog
        self._sock.connect(address)

    def send(self, frame: DepthFrame, q: Sequence[float] | None = None) -> bool:
        """True if queued, False if dropped (queue full / no server connected). ``q``
        (joints at capture, for the self-filter) defaults to ``frame.q``."""
        zmq = require_zmq()
        try:
            self._sock.send(frame_message(frame, q), zmq.NOBLOCK)
            return True
        except zmq.Again:
            return False

    def close(self) -> None:
        self._sock.close(0)


class EsdfServer:
    """Fuse the newest depth frame of each camera into an ESDF and publish snapshots.

    Args:
        frames: address to bind the PULL socket for depth frames (e.g. ``tcp://*:5555``).
        snapshots: address to bind the PUB socket for snapshots (e.g. ``tcp://*:5556``).
        origin, shape / extent, voxel_size, band: the grid (see :class:`VoxelESDF`).
        max_age: seconds; frames this much older than the newest frame are dropped. The
            same 0.5 s default as ``EsdfClient.max_age_s`` (which judges a map by its
            oldest fused frame).
        max_future: seconds; frames stamped further ahead of this host's clock are
            rejected (a skewed camera clock would otherwise evict every other camera);
            the same 0.1 s default as ``EsdfClient.max_future_s``.
        depth_filter: :class:`DepthFilter` for every frame.
        robot: optional robot for the self-filter: each frame is filtered at the
            joints ``q`` it carries (frames without ``q`` are not self-filtered).
        max_cameras: at most this many cameras are fused (:mod:`nudge.world.cameras`):
            a new camera's frame takes the slot of cameras more than ``max_age`` behind it
            (``dropped["expired"]``), or, when it was fused before, the stalest camera's
            (``dropped["evicted"]``: a burst of one-shot ids never locks a real camera out);
            else it is dropped and counted (``dropped["cameras"]``).
        max_message_bytes: larger frame messages are dropped by ZMQ before they are
            buffered (and counted, ``dropped["oversize"]`` / ``disconnects``).
        max_queued: frame messages ZMQ queues per sender connection (``RCVHWM``).
    """

    def __init__(self, frames: str, snapshots: str, origin: Sequence[float], shape: Sequence[int] | None = None,
                 voxel_size: float = 0.02, *, extent: Sequence[float] | None = None, band: float = 0.10,
                 max_age: float = 0.5, max_future: float = 0.1, depth_filter: DepthFilter | None = None,
                 robot=None, max_cameras: int = 16, max_message_bytes: int = DEFAULT_MAX_FRAME_BYTES,
                 max_queued: int = 8) -> None:
        zmq = require_zmq()
        self.shape = grid_shape(shape, extent, voxel_size)
        for name, v in (("band", band), ("max_age", max_age)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 (seconds or metres), got {v!r}")
        if not (isinstance(max_future, (int, float)) and math.isfinite(max_future) and max_future >= 0):
            raise ValueError(f"max_future must be a finite number >= 0 (seconds), got {max_future!r}")
        for name, v, low in (("max_cameras", max_cameras, 1), ("max_message_bytes", max_message_bytes, 1024),
                             ("max_queued", max_queued, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        try:
            o = tuple(float(x) for x in origin)
        except (TypeError, ValueError):
            o = ()
        if len(o) != 3 or not all(math.isfinite(x) for x in o):
            raise ValueError(f"origin must be 3 finite numbers (metres), got {origin!r}")
        self.origin, self.voxel_size, self.band = o, voxel_size, float(band)
        self.max_age, self.max_future = float(max_age), float(max_future)
        self.max_cameras, self.max_message_bytes, self.max_queued = max_cameras, max_message_bytes, max_queued
        self.depth_filter, self.robot = depth_filter or DepthFilter(), robot
        ctx = zmq.Context.instance()
        self._pull = ctx.socket(zmq.PULL)
        self._pub = ctx.socket(zmq.PUB)
        self._monitor = None
        try:
            for sock in (self._pull, self._pub):
                sock.setsockopt(zmq.LINGER, 0)
            self._pub.setsockopt(zmq.SNDHWM, 2)
            self._pull.setsockopt(zmq.MAXMSGSIZE, max_message_bytes)  # oversize: dropped before buffering
            self._pull.setsockopt(zmq.RCVHWM, max_queued)  # bounded backlog per sender connection
            self._monitor = self._pull.get_monitor_socket(zmq.EVENT_DISCONNECTED)
            self._pull.bind(frames)
            self._pub.bind(snapshots)
        except zmq.ZMQError:  # e.g. a bad address or a port in use: release both sockets
            if self._monitor is not None:
                self._monitor.close(0)
            self._pull.close(0)
            self._pub.close(0)
            raise
        self.frames_address = self._pull.getsockopt(zmq.LAST_ENDPOINT).decode()
        self.snapshots_address = self._pub.getsockopt(zmq.LAST_ENDPOINT).decode()
        self._latest: dict[str, DepthFrame] = {}
        self.seq, self.errors, self.last_error = 0, 0, ""
        self.dropped = {"oversize": 0, "cameras": 0, "superseded": 0, "stamp": 0, "expired": 0, "evicted": 0}
        self._slots = CameraSlots(max_cameras, self.max_age)
        self.disconnects = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, buf) -> VoxelESDF | None:
        """Ingest one frame message, rebuild and publish; returns the snapshot (None if bad)."""
        return self.fuse_backlog([buf])

    def _check_key(self, camera_id: str, stamp: object) -> float:
        stamp = check_stamp(stamp, camera_id)
        now, prev = time.time(), self._latest.get(camera_id)
        if stamp > now + self.max_future:
            raise ValueError(f"frame from {camera_id!r} is stamped {stamp - now:.3f} s in the "
                             f"future (> max_future={self.max_future} s): camera and server clocks differ")
        if prev is not None and stamp < prev.stamp:
            raise ValueError(f"frame from {camera_id!r} is older than the one already fused "
                             f"({stamp} < {prev.stamp}): out of order")
        return stamp

    def check(self, frame: DepthFrame) -> None:
        """The cheap checks of a parsed frame (``ValueError``): not stamped in the future,
        not older than its camera's fused frame, joints of the robot's length."""
        self._check_key(frame.camera_id, frame.stamp)
        if self.robot is not None and frame.q is not None:
            q = self.robot.check_q(torch.as_tensor(frame.q, dtype=torch.float64), "q")
            if q.ndim != 1:
                raise ValueError(f"q must have shape [{self.robot.n_q}], got {tuple(q.shape)}")

    def ingest(self, frame: DepthFrame) -> VoxelESDF | None:
        """Fuse a parsed frame with the newest frame of every other camera, rebuild and
        publish. A frame that fails (:meth:`check`, or rejected by the builder) is
        counted and leaves the fused set as it was."""
        return self.fuse_backlog([frame])

    def _reject(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = str(exc)
        print(f"serve-esdf: dropped a frame: {exc}", file=sys.stderr)
        return None

    def publish(self, esdf: VoxelESDF) -> None:
        """Publish a snapshot (never blocks; a slow subscriber just misses old ones)."""
        zmq = require_zmq()
        self.seq += 1
        try:
            self._pub.send(snapshot_buffer(esdf, self.seq), zmq.NOBLOCK, copy=False)
        except zmq.ZMQError:  # queue full (Again) or socket closed by stop(): the snapshot is skipped
            pass

    # ------------------------------------------------------------------ batches
    def _collect(self, candidates: dict[str, list], item) -> None:
        """Add one message (or parsed frame) to a batch's per-camera candidates: only its
        header is read; per camera the two newest are kept, older ones dropped."""
        try:
            if isinstance(item, DepthFrame):
                cam, stamp = item.camera_id, item.stamp
            else:
                n = len(item) if not hasattr(item, "buffer") else len(item.buffer)
                if n > self.max_message_bytes:  # transports ZMQ does not cap (inproc)
                    self.dropped["oversize"] += 1
                    raise ValueError(f"frame message of {n:,} bytes is over max_message_bytes="
                                     f"{self.max_message_bytes:,}")
                cam, stamp = frame_key(peek_header(item)[0])
            try:
                stamp = check_stamp(stamp, cam)
            except ValueError:
                self.dropped["stamp"] += 1
                raise
            self._check_key(cam, stamp)
            self._admit(cam, stamp, candidates)
        except Exception as exc:  # noqa: BLE001 - malformed data: skip, never crash
            self._reject(exc)
            return
        kept = candidates.setdefault(cam, [])
        kept.append((stamp, item))
        if len(kept) > 2:
            kept.sort(key=lambda c: c[0], reverse=True)
            del kept[2:]
            self.dropped["superseded"] += 1

    def _admit(self, cam: str, stamp: float, candidates: dict[str, list]) -> None:
        """Give ``cam`` a slot (:class:`~nudge.world.cameras.CameraSlots`): expired cameras
        free theirs, a camera fused before takes the stalest; else ``ValueError`` (counted)."""
        held = {k: f.stamp for k, f in self._latest.items()}
        held.update({k: max(s for s, _ in v) for k, v in candidates.items()})
        try:
            drop = self._slots.admit(cam, stamp, held)
        except ValueError as exc:
            self.dropped["cameras"] += 1
            raise ValueError(f"{exc}; {self.dropped['cameras']} dropped so far") from None
        why = "expired" if self._slots.expired(held, stamp) else "evicted"
        for k in drop:
            self._latest.pop(k, None)
            candidates.pop(k, None)
            self.dropped[why] += 1

    def _build(self, frames: dict[str, DepthFrame]) -> tuple[dict[str, DepthFrame], VoxelESDF]:
        gone = set(self._slots.expired({k: f.stamp for k, f in frames.items()}))
        latest = {k: f for k, f in frames.items() if k not in gone}
        esdf = VoxelESDF.from_depth(list(latest.values()), self.origin, self.shape, self.voxel_size,
                                    band=self.band, depth_filter=self.depth_filter, robot=self.robot)
        return latest, esdf

    def _fuse(self, candidates: dict[str, list]) -> VoxelESDF | None:
        """Per camera the newest candidate that parses and passes the checks, fused with
        the other cameras' frames in one build, published. If the build fails, each new
        frame is built alone to find the bad ones (counted; the camera's next candidate is
        tried), and the rest are fused."""
        options = {cam: [it for _, it in sorted(items, key=lambda c: c[0], reverse=True)]
                   for cam, items in candidates.items()}
        chosen: dict[str, DepthFrame] = {}

        def next_frame(cam: str) -> None:
            while options[cam]:
                item = options[cam].pop(0)
                try:
                    f = item if isinstance(item, DepthFrame) else parse_frame(item, copy=False)[0]
                    self.check(f)
                except Exception as exc:  # noqa: BLE001
                    self._reject(exc)
                    continue
                chosen[cam] = f
                return
            chosen.pop(cam, None)

        for cam in options:
            next_frame(cam)
        if not chosen:
            return None
        try:
            latest, esdf = self._build({**self._latest, **chosen})
        except Exception:  # noqa: BLE001 - find the frame(s) that fail
            for cam in list(chosen):
                while cam in chosen:
                    try:
                        self._build({cam: chosen[cam]})
                        break
                    except Exception as exc:  # noqa: BLE001
                        self._reject(exc)
                        next_frame(cam)
            if not chosen:
                return None
            try:
                latest, esdf = self._build({**self._latest, **chosen})
            except Exception as exc:  # noqa: BLE001 - out-of-range data: skip, never crash
                return self._reject(exc)
        self._latest = latest  # only frames that built a map join the fused set
        self._slots.fused(latest)
        self.publish(esdf)
        return esdf

    def fuse_backlog(self, queued: Sequence) -> VoxelESDF | None:
        """Handle frame messages (or parsed frames) that queued up, with one build: per camera only the
        newest *passing* frame (by capture stamp) is fused; frames that fail the checks or
        the build are counted, and then the camera's next-newest frame is tried, so one
        bad frame never hides a good one. Superseded older frames are dropped."""
        candidates: dict[str, list] = {}
        for buf in queued:
            self._collect(candidates, buf)
        return self._fuse(candidates) if candidates else None

    def _count_events(self, zmq) -> None:
        from zmq.utils.monitor import recv_monitor_message

        while True:
            try:
                event = recv_monitor_message(self._monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            if event["event"] == zmq.EVENT_DISCONNECTED:
                self.disconnects += 1

    def serve(self, max_frames: int | None = None) -> None:
        """Loop until :meth:`stop` (or until ``max_frames`` frames were received). Each
        pass drains what queued up (headers only, at most ``4 * max_cameras + 64``
        messages or 0.1 s; in a burst it waits up to 2 ms for the next message) and
        builds once (:meth:`fuse_backlog`)."""
        zmq = require_zmq()
        poller = zmq.Poller()
        poller.register(self._pull, zmq.POLLIN)
        poller.register(self._monitor, zmq.POLLIN)
        n, limit = 0, 4 * self.max_cameras + 64
        try:
            while not self._stop.is_set() and (max_frames is None or n < max_frames):
                ready = dict(poller.poll(50))
                if self._monitor in ready:
                    self._count_events(zmq)
                if self._pull not in ready:
                    continue
                candidates: dict[str, list] = {}
                t_end, k = time.monotonic() + 0.1, 0
                while k < limit and time.monotonic() < t_end:
                    try:
                        msg = self._pull.recv(zmq.NOBLOCK, copy=False)
                    except zmq.Again:  # in a burst, wait 2 ms for the rest: one build, not one per few frames
                        if k > 1 and self._pull.poll(2):
                            continue
                        break
                    k += 1
                    self._collect(candidates, msg)
                    del msg
                n += k
                if candidates:
                    self._fuse(candidates)
        except zmq.ZMQError:
            if not self._stop.is_set():  # sockets closed by stop(): a normal exit
                raise

    def start(self) -> EsdfServer:
        """Serve in a background thread (for tests and single-process setups)."""
        self._thread = threading.Thread(target=self.serve, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        try:
            self._pull.disable_monitor()
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        self._monitor.close(0)
        self._pull.close(0)
        self._pub.close(0)
