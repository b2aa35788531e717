"""The live ESDF service over ZMQ: depth frames in, ESDF snapshots out.

Processes and sockets (single-part messages, see :mod:`nudge.world.wire`):

    camera process --PUSH-->  [frames address]  EsdfServer  --PUB-->  [snapshots address]
      DepthSender                               (nudge serve-esdf)     EsdfClient (SUB, CONFLATE)
                                                                        in the policy process

- ``DepthSender.send`` never blocks (a full queue drops the frame).
- ``EsdfServer`` keeps the newest frame per camera (frames older than ``max_age`` s
  behind the newest are dropped, so removed obstacles disappear with the next frame),
  rebuilds the ESDF from them (several cameras -> one map, each frame self-filtered at
  the joints it was captured with) and publishes an immutable snapshot stamped with the
  newest capture time. Malformed, out-of-order and future-stamped frames are counted
  and skipped without touching the fused set.
- ``EsdfClient.snapshot()`` returns within ``timeout_s`` (keep it below one control
  period) a :class:`Snapshot`: the newest valid ESDF and its age, or -- when nothing
  arrived, the server is down or stalled (age > ``max_age_s``), the stamp lies in the
  future (clock skew), or the data were malformed -- a :class:`NoGuidance` world
  (``is_empty`` True, so the guide returns the identity and reports "empty world") with
  the reason. A receiver thread owns the socket, so any thread may call it. Clocks: stamps are
  ``time.time()`` seconds; sender and client must share a clock (same host or NTP/PTP).
- ``LiveWorld`` is an SDF whose ``refresh()`` pins one snapshot: every query until the
  next refresh sees that one consistent snapshot, while updates keep arriving.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from nudge.world.perception import DepthFilter, DepthFrame
from nudge.world.voxel import VoxelESDF
from nudge.world.wire import (
    frame_message,
    parse_frame,
    parse_snapshot,
    snapshot_message,
)

__all__ = [
    "DepthSender",
    "EsdfClient",
    "EsdfServer",
    "LiveWorld",
    "NoGuidance",
    "Snapshot",
    "add_arguments",
    "run",
]

class NoGuidance:
    """The empty world the policy falls back to (SDF protocol): ``dist = +inf``, zero
    gradient, ``is_empty`` True; ``reason`` says why there is no map."""

    def __init__(self, reason: str) -> None:
        self.reason = reason

    @property
    def is_empty(self) -> bool:
        return True

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.full(points.shape[:-1], float("inf"), dtype=points.dtype, device=points.device), \
            torch.zeros_like(points)

    def __repr__(self) -> str:
        return f"NoGuidance({self.reason!r})"


@dataclass(frozen=True)
class Snapshot:
    """What the client hands the control loop: ``world`` (VoxelESDF or NoGuidance),
    ``age_s`` (now - capture stamp, inf if none), ``seq`` (-1 if none), ``reason`` ('' if
    ok), and ``latency_s``: capture stamp to the moment the map was ready for queries in
    this process (depth transfer, build, publish, parse), inf if none."""

    world: object
    age_s: float
    seq: int
    reason: str
    latency_s: float = float("inf")

    @property
    def ok(self) -> bool:
        return not self.reason


def _zmq():
    try:
        import zmq
    except ImportError as exc:  # pragma: no cover - dependency missing
        raise ImportError("the ESDF service needs pyzmq: pip install 'nudge-robotics[service]'") from exc
    return zmq


class DepthSender:
    """Camera side: ``send(frame, q=None)`` pushes a frame without ever blocking."""

    def __init__(self, address: str, hwm: int = 2) -> None:
        zmq = _zmq()
        self._sock = zmq.Context.instance().socket(zmq.PUSH)
        self._sock.setsockopt(zmq.SNDHWM, hwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.IMMEDIATE, 1)  # queue only to a connected server: no stale backlog
        self._sock.connect(address)

    def send(self, frame: DepthFrame, q: Sequence[float] | None = None) -> bool:
        """True if queued, False if dropped (queue full / no server connected). ``q``
        (joints at capture, for the self-filter) defaults to ``frame.q``."""
        zmq = _zmq()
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
        zmq = _zmq()
        from nudge.world.voxel import grid_shape

        self.shape = grid_shape(shape, extent, voxel_size)
        for name, v in (("band", band), ("max_age", max_age)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 (seconds or metres), got {v!r}")
        if not (isinstance(max_future, (int, float)) and math.isfinite(max_future) and max_future >= 0):
            raise ValueError(f"max_future must be a finite number >= 0 (seconds), got {max_future!r}")
        self.origin, self.voxel_size, self.band = tuple(origin), voxel_size, float(band)
        self.max_age, self.max_future = float(max_age), float(max_future)
        self.depth_filter, self.robot = depth_filter or DepthFilter(), robot
        ctx = zmq.Context.instance()
        self._pull = ctx.socket(zmq.PULL)
        self._pull.setsockopt(zmq.LINGER, 0)
        self._pull.bind(frames)
        self._pub = ctx.socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.setsockopt(zmq.SNDHWM, 2)
        self._pub.bind(snapshots)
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
        zmq = _zmq()
        self.seq += 1
        try:
            self._pub.send(snapshot_message(esdf, self.seq), zmq.NOBLOCK)
        except zmq.ZMQError:  # queue full (Again) or socket closed by stop(): the snapshot is skipped
            pass

    def serve(self, max_frames: int | None = None) -> None:
        """Loop until :meth:`stop` (or until ``max_frames`` frames were received), see
        :meth:`fuse_backlog` for what happens to frames that queued up meanwhile."""
        zmq = _zmq()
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


class _Receiver:
    """What the client's receiver thread shares with it. The thread holds only this
    (never the client), so a client that is dropped without ``close()`` is collected
    and its finalizer stops the thread."""

    def __init__(self, sock, device: torch.device, dtype: torch.dtype) -> None:
        self.sock, self.device, self.dtype = sock, device, dtype
        self.current: tuple[VoxelESDF, int, float] | None = None  # map, seq, ready time
        self.errors, self.last_error, self.dead = 0, "", ""
        self.arrived = threading.Condition()
        self.stop = threading.Event()

    def run(self) -> None:
        zmq = _zmq()
        try:
            while not self.stop.is_set():
                if not self.sock.poll(20):
                    continue
                try:
                    buf = self.sock.recv(zmq.NOBLOCK)
                except zmq.Again:
                    continue
                try:
                    esdf, seq = parse_snapshot(buf, self.device)
                    esdf._consts(self.dtype, self.device)  # pad the grid here, not in the control loop
                    current, error = (esdf, seq, time.time()), ""
                except Exception as exc:  # noqa: BLE001 - any bad message means "no new map"
                    current, error = self.current, f"malformed snapshot: {exc}"
                with self.arrived:
                    self.errors += bool(error)
                    self.current, self.last_error = current, error
                    self.arrived.notify_all()
        except Exception as exc:  # noqa: BLE001 - e.g. the ZMQ context was terminated
            self.dead = f"ESDF receiver thread stopped: {type(exc).__name__}: {exc}"
        finally:
            self.sock.close(0)
            with self.arrived:
                self.arrived.notify_all()

    def shutdown(self) -> None:
        self.stop.set()
        with self.arrived:
            self.arrived.notify_all()


class EsdfClient:
    """Policy side: the newest snapshot, never blocking longer than ``timeout_s``.

    A background thread owns the SUB socket: it receives, validates and parses each
    snapshot and prepares its query tables (for ``dtype`` on ``device``), so
    :meth:`snapshot` only reads a reference -- from any number of threads -- and the
    first query on a new map costs no more than any other. After ``close()`` or in a
    forked child process the client only returns "no guidance" (create a new client
    in the child).

    Args:
        address: the server's snapshot address (e.g. ``tcp://127.0.0.1:5556``).
        timeout_s: the most :meth:`snapshot` waits for a map when it has no fresh one
            (keep it below one control period; 0 never waits).
        max_age_s: a snapshot whose capture stamp is older than this is stale -> fallback.
        max_future_s: a snapshot stamped further in the future is rejected (clock skew).
        device, dtype: where snapshots' values live and the floating dtype the policy
            queries in.
    """

    def __init__(self, address: str, timeout_s: float = 0.005, max_age_s: float = 0.5, device=None,
                 max_future_s: float = 0.1, dtype: torch.dtype = torch.float32) -> None:
        zmq = _zmq()
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in (timeout_s, max_age_s, max_future_s))
        if not (ok and 0 <= timeout_s <= 10 and max_age_s > 0 and max_future_s >= 0):
            raise ValueError(f"need finite 0 <= timeout_s <= 10, max_age_s > 0, max_future_s >= 0 (seconds), "
                             f"got {timeout_s}, {max_age_s}, {max_future_s}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype must be a floating torch dtype (the policy's query dtype), got {dtype!r}")
        self.timeout_s, self.max_age_s, self.max_future_s = timeout_s, max_age_s, max_future_s
        self.device, self.dtype = torch.device(device or "cpu"), dtype
        sock = zmq.Context.instance().socket(zmq.SUB)
        sock.setsockopt(zmq.CONFLATE, 1)  # keep only the newest message
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SUBSCRIBE, b"")
        sock.connect(address)
        self._rx = _Receiver(sock, self.device, dtype)
        self._pid = os.getpid()
        self._thread = threading.Thread(target=self._rx.run, name="EsdfClient", daemon=True)
        self._thread.start()  # the socket belongs to this thread from here on
        self._finalizer = weakref.finalize(self, self._rx.shutdown)

    @property
    def errors(self) -> int:
        """Malformed snapshots received so far (assignable, e.g. reset to 0)."""
        return self._rx.errors

    @errors.setter
    def errors(self, n: int) -> None:
        self._rx.errors = n

    @property
    def last_error(self) -> str:
        """Why the last message was rejected ('' after a valid one)."""
        return self._rx.last_error

    def _age(self, current) -> float:
        return time.time() - current[0].stamp if current else float("inf")

    def _fresh(self, current) -> bool:
        return current is not None and -self.max_future_s <= self._age(current) <= self.max_age_s

    def snapshot(self) -> Snapshot:
        """The newest valid snapshot, or :class:`NoGuidance` with the reason (module doc)."""
        rx = self._rx
        if os.getpid() != self._pid:  # checked before any lock: a fork may have copied one held
            return _no_guidance("EsdfClient used in a forked child process: create a new client there")
        if rx.stop.is_set():
            return _no_guidance("EsdfClient is closed")
        current = rx.current
        if not self._fresh(current) and self.timeout_s > 0 and not rx.dead:
            with rx.arrived:  # wait for a new arrival, at most timeout_s
                rx.arrived.wait_for(lambda: rx.current is not current or rx.stop.is_set() or rx.dead,
                                    self.timeout_s)
            current = rx.current
        last_error = rx.dead or rx.last_error
        if current is None:
            return _no_guidance(last_error or "no ESDF snapshot received (server down or not started?)")
        esdf, seq, ready = current
        age = self._age(current)
        if age > self.max_age_s:
            reason = f"stale ESDF: newest snapshot is {age:.3f} s old (> max_age_s={self.max_age_s})"
        elif age < -self.max_future_s:
            reason = (f"ESDF snapshot stamped {-age:.3f} s in the future (> max_future_s={self.max_future_s}): "
                      f"server and client clocks differ")
        else:
            return Snapshot(esdf, age, seq, "", ready - esdf.stamp)
        if last_error:
            reason += f"; {last_error}"
        return Snapshot(NoGuidance(reason), age, seq, reason, ready - esdf.stamp)

    def close(self) -> None:
        """Stop the receiver thread (it closes the socket); later snapshots say "closed"."""
        self._finalizer()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)


def _no_guidance(reason: str) -> Snapshot:
    return Snapshot(NoGuidance(reason), float("inf"), -1, reason)


class LiveWorld:
    """An SDF over a client's snapshots: ``refresh()`` pins the newest one (once per
    control step); ``distance`` / ``is_empty`` use only the pinned snapshot."""

    def __init__(self, client: EsdfClient) -> None:
        self.client = client
        self.current = Snapshot(NoGuidance("not refreshed yet"), float("inf"), -1, "not refreshed yet")

    def refresh(self) -> Snapshot:
        self.current = self.client.snapshot()  # one reference swap: atomic for readers
        return self.current

    @property
    def is_empty(self) -> bool:
        return self.current.world.is_empty

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.current.world.distance(points)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``nudge serve-esdf``."""
    parser.add_argument("--frames", default="tcp://*:5555", help="bind address for depth frames (PULL)")
    parser.add_argument("--snapshots", default="tcp://*:5556", help="bind address for ESDF snapshots (PUB)")
    parser.add_argument("--origin", type=float, nargs=3, default=(-0.3, -0.8, -0.1), metavar=("X", "Y", "Z"),
                        help="grid minimum corner in the world frame (m)")
    parser.add_argument("--extent", type=float, nargs=3, default=(1.6, 1.6, 1.2), metavar=("EX", "EY", "EZ"),
                        help="grid size (m), rounded up to whole voxels")
    parser.add_argument("--voxel-size", type=float, default=0.02, help="voxel edge (m)")
    parser.add_argument("--band", type=float, default=0.10, help="truncation band (m)")
    parser.add_argument("--max-age", type=float, default=1.0, help="drop frames older than this behind the newest (s)")
    parser.add_argument("--max-future", type=float, default=0.1,
                        help="reject frames stamped further ahead of this host's clock (s)")
    parser.add_argument("--min-depth", type=float, default=0.1)
    parser.add_argument("--max-depth", type=float, default=3.0)
    parser.add_argument("--depth-scale", type=float, default=1.0, help="metres per depth unit (0.001 for mm)")
    parser.add_argument("--nonfinite", choices=("drop", "raise"), default="drop",
                        help="NaN/inf depth pixels: drop as no return, or reject the frame")
    parser.add_argument("--robot", default=None, help="robot for the self-filter (frames carry q)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``nudge serve-esdf``: serve until interrupted."""
    torch.set_num_threads(args.threads)
    robot = None
    if args.robot:
        from nudge.robot.model import load_robot

        robot = load_robot(args.robot)
    server = EsdfServer(args.frames, args.snapshots, args.origin, extent=args.extent, voxel_size=args.voxel_size,
                        band=args.band, max_age=args.max_age, max_future=args.max_future, robot=robot,
                        depth_filter=DepthFilter(args.min_depth, args.max_depth, depth_scale=args.depth_scale,
                                                 nonfinite=args.nonfinite))
    print(f"serve-esdf: frames on {server.frames_address}, snapshots on {server.snapshots_address}, "
          f"grid {server.shape} at {args.voxel_size} m", flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="python -m nudge.world.service")
    add_arguments(_p)
    sys.exit(run(_p.parse_args()))
