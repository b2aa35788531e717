"""The frames side of the live ESDF service: the camera's sender and the fusing server.

    camera process --PUSH-->  [frames address]  EsdfServer  --PUB-->  [snapshots address]
      DepthSender                               (nudge serve-esdf)

Messages are single-part (:mod:`nudge.world.wire`). ``DepthSender.send`` never blocks
(a full queue drops the frame). ``EsdfServer`` keeps the newest frame per camera
(frames older than ``max_age`` s behind the newest are dropped, so removed obstacles
disappear with the next frame), rebuilds the ESDF from them (several cameras -> one
map, each frame self-filtered at the joints it was captured with) and publishes an
immutable snapshot stamped with the newest capture time. Malformed, out-of-order and
future-stamped frames are counted and skipped without touching the fused set.
Clocks: stamps are ``time.time()`` seconds.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence

import torch

from nudge.world.perception import DepthFilter, DepthFrame
from nudge.world.service.snapshot import require_zmq
from nudge.world.voxel import VoxelESDF, grid_shape
from nudge.world.wire import frame_message, parse_frame, snapshot_message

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
        max_age: seconds; frames this much older than the newest frame are dropped.
        max_future: seconds; frames stamped further ahead of this host's clock are
            rejected (a skewed camera clock would otherwise evict every other camera);
            the same 0.1 s default as ``EsdfClient.max_future_s``.
        depth_filter: :class:`DepthFilter` for every frame.
        robot: optional robot for the self-filter: each frame is filtered at the
            joints ``q`` it carries (frames without ``q`` are not self-filtered).
    """

    def __init__(self, frames: str, snapshots: str, origin: Sequence[float], shape: Sequence[int] | None = None,
                 voxel_size: float = 0.02, *, extent: Sequence[float] | None = None, band: float = 0.10,
                 max_age: float = 1.0, max_future: float = 0.1, depth_filter: DepthFilter | None = None,
                 robot=None) -> None:
        zmq = require_zmq()
        self.shape = grid_shape(shape, extent, voxel_size)
        for name, v in (("band", band), ("max_age", max_age)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 (seconds or metres), got {v!r}")
        if not (isinstance(max_future, (int, float)) and math.isfinite(max_future) and max_future >= 0):
            raise ValueError(f"max_future must be a finite number >= 0 (seconds), got {max_future!r}")
        try:
            o = tuple(float(x) for x in origin)
        except (TypeError, ValueError):
            o = ()
        if len(o) != 3 or not all(math.isfinite(x) for x in o):
            raise ValueError(f"origin must be 3 finite numbers (metres), got {origin!r}")
        self.origin, self.voxel_size, self.band = o, voxel_size, float(band)
        self.max_age, self.max_future = float(max_age), float(max_future)
        self.depth_filter, self.robot = depth_filter or DepthFilter(), robot
        ctx = zmq.Context.instance()
        self._pull = ctx.socket(zmq.PULL)
        self._pub = ctx.socket(zmq.PUB)
        try:
            for sock in (self._pull, self._pub):
                sock.setsockopt(zmq.LINGER, 0)
            self._pub.setsockopt(zmq.SNDHWM, 2)
            self._pull.bind(frames)
            self._pub.bind(snapshots)
        except zmq.ZMQError:  # e.g. a bad address or a port in use: release both sockets
            self._pull.close(0)
            self._pub.close(0)
            raise
        self.frames_address = self._pull.getsockopt(zmq.LAST_ENDPOINT).decode()
        self.snapshots_address = self._pub.getsockopt(zmq.LAST_ENDPOINT).decode()
        self._latest: dict[str, DepthFrame] = {}
        self.seq, self.errors, self.last_error = 0, 0, ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, buf: bytes) -> VoxelESDF | None:
        """Ingest one frame message, rebuild and publish; returns the snapshot (None if bad)."""
        try:
            frame = parse_frame(buf)[0]
        except Exception as exc:  # noqa: BLE001 - malformed data: skip, never crash
            return self._reject(exc)
        return self.ingest(frame)

    def check(self, frame: DepthFrame) -> None:
        """The cheap checks of a parsed frame (``ValueError``): not stamped in the future,
        not older than its camera's fused frame, joints of the robot's length."""
        now, prev = time.time(), self._latest.get(frame.camera_id)
        if frame.stamp > now + self.max_future:
            raise ValueError(f"frame from {frame.camera_id!r} is stamped {frame.stamp - now:.3f} s in the "
                             f"future (> max_future={self.max_future} s): camera and server clocks differ")
        if prev is not None and frame.stamp < prev.stamp:
            raise ValueError(f"frame from {frame.camera_id!r} is older than the one already fused "
                             f"({frame.stamp} < {prev.stamp}): out of order")
        if self.robot is not None and frame.q is not None:
            q = self.robot.check_q(torch.as_tensor(frame.q, dtype=torch.float64), "q")
            if q.ndim != 1:
                raise ValueError(f"q must have shape [{self.robot.n_q}], got {tuple(q.shape)}")

    def ingest(self, frame: DepthFrame) -> VoxelESDF | None:
        """Fuse a parsed frame with the newest frame of every other camera, rebuild and
        publish. A frame that fails (:meth:`check`, or rejected by the builder) is
        counted and leaves the fused set as it was."""
        try:
            self.check(frame)
            latest = {**self._latest, frame.camera_id: frame}
            newest = max(f.stamp for f in latest.values())
            latest = {k: f for k, f in latest.items() if newest - f.stamp <= self.max_age}
            esdf = VoxelESDF.from_depth(list(latest.values()), self.origin, self.shape, self.voxel_size,
                                        band=self.band, depth_filter=self.depth_filter, robot=self.robot)
        except Exception as exc:  # noqa: BLE001 - out-of-range data: skip, never crash
            return self._reject(exc)
        self._latest = latest  # only a frame that built a map joins the fused set
        self.publish(esdf)
        return esdf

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
            self._pub.send(snapshot_message(esdf, self.seq), zmq.NOBLOCK)
        except zmq.ZMQError:  # queue full (Again) or socket closed by stop(): the snapshot is skipped
            pass

    def serve(self, max_frames: int | None = None) -> None:
        """Loop until :meth:`stop` (or until ``max_frames`` frames were received), see
        :meth:`fuse_backlog` for what happens to frames that queued up meanwhile."""
        zmq = require_zmq()
        poller = zmq.Poller()
        poller.register(self._pull, zmq.POLLIN)
        n = 0
        try:
            while not self._stop.is_set() and (max_frames is None or n < max_frames):
                if not poller.poll(50):
                    continue
                queued = [self._pull.recv()]
                while True:
                    try:
                        queued.append(self._pull.recv(zmq.NOBLOCK))
                    except zmq.Again:
                        break
                self.fuse_backlog(queued)
                n += len(queued)
        except zmq.ZMQError:
            if not self._stop.is_set():  # sockets closed by stop(): a normal exit
                raise

    def fuse_backlog(self, queued: Sequence[bytes]) -> None:
        """Handle frame messages that queued up: per camera only the newest *passing*
        frame (by capture stamp) is fused; frames that fail the checks or the build are
        counted, and then the camera's next-newest frame is tried, so one bad frame
        never hides a good one. Superseded older frames are dropped silently."""
        per_camera: dict[str, list[DepthFrame]] = {}
        for buf in queued:
            try:
                f = parse_frame(buf)[0]
                self.check(f)
            except Exception as exc:  # noqa: BLE001
                self._reject(exc)
                continue
            per_camera.setdefault(f.camera_id, []).append(f)
        for frames in per_camera.values():
            for f in sorted(frames, key=lambda f: f.stamp, reverse=True):
                if self.ingest(f) is not None:
                    break

    def start(self) -> EsdfServer:
        """Serve in a background thread (for tests and single-process setups)."""
        self._thread = threading.Thread(target=self.serve, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close both sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._pull.close(0)
        self._pub.close(0)
