"""The live ESDF service over ZMQ: depth frames in, ESDF snapshots out.

Processes and sockets (single-part messages, see :mod:`nudge.world.wire`):

    camera process --PUSH-->  [frames address]  EsdfServer  --PUB-->  [snapshots address]
      DepthSender                               (nudge serve-esdf)     EsdfClient (SUB, CONFLATE)
                                                                        in the policy process

- ``DepthSender.send`` never blocks (a full queue drops the frame).
- ``EsdfServer`` keeps the newest frame per camera (frames older than ``max_age`` s
  behind the newest are dropped, so removed obstacles disappear with the next frame),
  rebuilds the ESDF from them (several cameras -> one map) and publishes an immutable
  snapshot stamped with the newest capture time. Malformed frames are counted and skipped.
- ``EsdfClient.snapshot()`` returns within ``timeout_s`` (keep it below one control
  period) a :class:`Snapshot`: the newest valid ESDF and its age, or -- when nothing
  arrived, the server is down or stalled (age > ``max_age_s``), or the data were
  malformed -- a :class:`NoGuidance` world (``is_empty`` True, so the guide returns
  the identity and reports "empty world") with the reason. Clocks: stamps are
  ``time.time()`` seconds; sender and client must share a clock (same host or NTP/PTP).
- ``LiveWorld`` is an SDF whose ``refresh()`` pins one snapshot: every query until the
  next refresh sees that one consistent snapshot, while updates keep arriving.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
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
    ``age_s`` (now - capture stamp, inf if none), ``seq`` (-1 if none), ``reason`` ('' if ok)."""

    world: object
    age_s: float
    seq: int
    reason: str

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
        self._sock.connect(address)

    def send(self, frame: DepthFrame, q: Sequence[float] | None = None) -> bool:
        """True if queued, False if dropped (queue full / no server)."""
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
        depth_filter: :class:`DepthFilter` for every frame.
        robot: optional robot for the self-filter (frames then carry joints ``q``).
    """

    def __init__(self, frames: str, snapshots: str, origin: Sequence[float], shape: Sequence[int] | None = None,
                 voxel_size: float = 0.02, *, extent: Sequence[float] | None = None, band: float = 0.10,
                 max_age: float = 1.0, depth_filter: DepthFilter | None = None, robot=None) -> None:
        zmq = _zmq()
        from nudge.world.voxel import grid_shape

        self.shape = grid_shape(shape, extent, voxel_size)
        self.origin, self.voxel_size, self.band, self.max_age = tuple(origin), voxel_size, band, max_age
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
        self._latest: dict[str, tuple[DepthFrame, list[float] | None]] = {}
        self.seq, self.errors, self.last_error = 0, 0, ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, buf: bytes) -> VoxelESDF | None:
        """Ingest one frame message, rebuild and publish; returns the snapshot (None if bad)."""
        try:
            frame, q = parse_frame(buf)
            latest = {**self._latest, frame.camera_id: (frame, q)}
            newest = max(f.stamp for f, _ in latest.values())
            latest = {k: v for k, v in latest.items() if newest - v[0].stamp <= self.max_age}
            esdf = VoxelESDF.from_depth([f for f, _ in latest.values()], self.origin, self.shape,
                                        self.voxel_size, band=self.band, depth_filter=self.depth_filter,
                                        robot=self.robot if q is not None else None, q=q)
            self._latest = latest  # only a frame that built a map joins the fused set
        except Exception as exc:  # noqa: BLE001 - malformed or out-of-range data: skip, never crash
            self.errors += 1
            self.last_error = str(exc)
            print(f"serve-esdf: dropped a frame: {exc}", file=sys.stderr)
            return None
        self.publish(esdf)
        return esdf

    def publish(self, esdf: VoxelESDF) -> None:
        """Publish a snapshot (never blocks; a slow subscriber just misses old ones)."""
        zmq = _zmq()
        self.seq += 1
        try:
            self._pub.send(snapshot_message(esdf, self.seq), zmq.NOBLOCK)
        except zmq.Again:
            pass

    def serve(self, max_frames: int | None = None) -> None:
        """Loop until :meth:`stop` (or ``max_frames`` frames), handling the newest frame."""
        zmq = _zmq()
        poller = zmq.Poller()
        poller.register(self._pull, zmq.POLLIN)
        n = 0
        while not self._stop.is_set() and (max_frames is None or n < max_frames):
            if not poller.poll(50):
                continue
            buf = self._pull.recv()
            while True:  # skip to the newest queued frame
                try:
                    buf = self._pull.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
            self.handle(buf)
            n += 1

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


class EsdfClient:
    """Policy side: the newest snapshot, never blocking longer than ``timeout_s``.

    Args:
        address: the server's snapshot address (e.g. ``tcp://127.0.0.1:5556``).
        timeout_s: the most :meth:`snapshot` waits when it has no fresh map (keep it
            below one control period; 0 never waits).
        max_age_s: a snapshot whose capture stamp is older than this is stale -> fallback.
        device: where snapshots' values live (the policy's device).
    """

    def __init__(self, address: str, timeout_s: float = 0.005, max_age_s: float = 0.5, device=None) -> None:
        zmq = _zmq()
        if not (timeout_s >= 0 and max_age_s > 0):
            raise ValueError(f"timeout_s >= 0 and max_age_s > 0 required, got {timeout_s}, {max_age_s}")
        self.timeout_s, self.max_age_s, self.device = timeout_s, max_age_s, device
        self._sock = zmq.Context.instance().socket(zmq.SUB)
        self._sock.setsockopt(zmq.CONFLATE, 1)  # keep only the newest message
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        self._sock.connect(address)
        self._current: tuple[VoxelESDF, int] | None = None
        self.errors, self.last_error = 0, ""

    def _receive(self, wait_s: float) -> None:
        zmq = _zmq()
        if not self._sock.poll(int(wait_s * 1000)):
            return
        try:
            buf = self._sock.recv(zmq.NOBLOCK)
        except zmq.Again:
            return
        try:
            self._current = parse_snapshot(buf, self.device)
            self.last_error = ""
        except Exception as exc:  # noqa: BLE001 - any bad message means "no new map"
            self.errors += 1
            self.last_error = f"malformed snapshot: {exc}"

    def _age(self) -> float:
        return time.time() - self._current[0].stamp if self._current else float("inf")

    def snapshot(self) -> Snapshot:
        """The newest valid snapshot, or :class:`NoGuidance` with the reason (module doc)."""
        self._receive(0.0)
        if self._current is None or self._age() > self.max_age_s:
            self._receive(self.timeout_s)
        if self._current is None:
            reason = self.last_error or "no ESDF snapshot received (server down or not started?)"
            return Snapshot(NoGuidance(reason), float("inf"), -1, reason)
        esdf, seq = self._current
        age = self._age()
        if age > self.max_age_s:
            reason = f"stale ESDF: newest snapshot is {age:.3f} s old (> max_age_s={self.max_age_s})"
            if self.last_error:
                reason += f"; {self.last_error}"
            return Snapshot(NoGuidance(reason), age, seq, reason)
        return Snapshot(esdf, age, seq, "")

    def close(self) -> None:
        self._sock.close(0)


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
                        band=args.band, max_age=args.max_age, robot=robot,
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
