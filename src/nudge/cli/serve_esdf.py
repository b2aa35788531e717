"""``nudge serve-esdf``: fuse depth frames received over ZMQ into ESDF snapshots.

Runs an :class:`~nudge.world.service.EsdfServer` until interrupted. Both sockets bind
``tcp://*`` by default, every network interface of the host (give ``tcp://127.0.0.1:PORT``
for local senders only). :func:`run` checks
every argument first and raises ``ValueError`` with one line naming the flag and what
to give instead (the CLI prints it with this command's usage); nothing binds a socket
before the arguments are known to be good.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

__all__ = ["add_arguments", "run"]

_ADDRESS = re.compile(r"^(tcp://(?P<host>[^:/]+|\[[0-9a-fA-F:.]+\]):(?P<port>[^:/]+)|(ipc|inproc)://.+)$")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``nudge serve-esdf``."""
    parser.add_argument("--frames", default="tcp://*:5555",
                        help="ZMQ address to bind for depth frames (PULL) (default tcp://*:5555: port 5555 on every interface; "
                             "tcp://127.0.0.1:5555 for this host only, ipc://PATH, inproc://NAME)")
    parser.add_argument("--snapshots", default="tcp://*:5556",
                        help="ZMQ address to bind for ESDF snapshots (PUB) (default tcp://*:5556: port 5556 on every interface)")
    parser.add_argument("--origin", type=float, nargs=3, default=(-0.3, -0.8, -0.1), metavar=("X", "Y", "Z"),
                        help="grid minimum corner in the world frame, m (default -0.3 -0.8 -0.1)")
    parser.add_argument("--extent", type=float, nargs=3, default=(1.6, 1.6, 1.2), metavar=("EX", "EY", "EZ"),
                        help="grid size, m, rounded up to whole voxels (default 1.6 1.6 1.2)")
    parser.add_argument("--voxel-size", type=float, default=0.02, help="voxel edge, m (default 0.02)")
    parser.add_argument("--band", type=float, default=0.10,
                        help="truncation band, m: distances beyond it read as the band (default 0.10)")
    parser.add_argument("--max-age", type=float, default=0.5,
                        help="drop frames older than this behind the newest frame, s (default 0.5, the client's "
                             "max_age_s default too)")
    parser.add_argument("--max-cameras", type=int, default=16,
                        help="fuse at most this many camera ids; frames of more are dropped and counted (default 16)")
    parser.add_argument("--max-message-mb", type=float, default=32.0,
                        help="drop frame messages larger than this, MiB, before they are buffered (default 32)")
    parser.add_argument("--max-queued", type=int, default=8,
                        help="frame messages queued per sender connection; older ones wait at the sender (default 8)")
    parser.add_argument("--max-future", type=float, default=0.1,
                        help="reject frames stamped further ahead of this host's clock, s (default 0.1)")
    parser.add_argument("--min-depth", type=float, default=0.1, help="nearest valid depth, m; nearer pixels are dropped (default 0.1)")
    parser.add_argument("--max-depth", type=float, default=3.0, help="farthest valid depth, m; farther pixels are dropped (default 3.0)")
    parser.add_argument("--depth-scale", type=float, default=1.0, help="metres per depth unit (default 1.0; 0.001 for mm)")
    parser.add_argument("--nonfinite", choices=("drop", "raise"), default="drop",
                        help="NaN/inf depth pixels: drop as no return (default), or reject the frame")
    parser.add_argument("--robot", default=None,
                        help="robot for the self-filter, a built-in name or a URDF path (frames carry q; default: none)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads of the server (default 1)")


def _check_number(flag: str, value: float, low: float, strict: bool = True, unit: str = "") -> None:
    ok = math.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ValueError(f"{flag} {value!r}: give a finite number {bound}{unit}")


def _check_address(flag: str, address: str) -> None:
    m = _ADDRESS.match(address)
    port = m.group("port") if m else None
    if m is None or (port is not None and port != "*" and not (port.isdigit() and 1 <= int(port) <= 65535)):
        raise ValueError(f"{flag} {address!r}: give a ZMQ address such as tcp://*:5555 "
                         f"(port 1-65535 or *), ipc://PATH or inproc://NAME")


def _load_robot(name: str):
    from nudge.robot.model import builtin_robots, load_robot

    builtins = builtin_robots()
    if name not in builtins and not name.endswith(".urdf") and not Path(name).exists():
        raise ValueError(f"--robot {name}: unknown robot; built-in robots: {', '.join(builtins)} (or give a URDF path)")
    if name not in builtins and not Path(name).is_file():
        raise ValueError(f"--robot {name}: no such URDF file")
    try:
        return load_robot(name)
    except (ValueError, OSError) as exc:
        raise ValueError(f"--robot {name}: {exc}") from exc


def check_arguments(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` (one line naming the flag) unless every argument is usable."""
    from nudge.world.voxel import MIN_VOXEL_SIZE, grid_shape

    _check_address("--frames", args.frames)
    _check_address("--snapshots", args.snapshots)
    if args.frames == args.snapshots and not args.frames.endswith(":*"):  # two "any free port" binds differ
        raise ValueError(f"--frames and --snapshots are both {args.frames!r}: give two different addresses")
    if not all(math.isfinite(v) for v in args.origin):
        raise ValueError(f"--origin {' '.join(map(str, args.origin))}: give 3 finite numbers (m)")
    if not all(math.isfinite(v) and v > 0 for v in args.extent):
        raise ValueError(f"--extent {' '.join(map(str, args.extent))}: give 3 finite lengths > 0 (m)")
    if not (math.isfinite(args.voxel_size) and args.voxel_size >= MIN_VOXEL_SIZE):
        raise ValueError(f"--voxel-size {args.voxel_size!r}: give a finite voxel edge >= {MIN_VOXEL_SIZE:g} m")
    try:
        grid_shape(None, args.extent, args.voxel_size)
    except ValueError as exc:
        raise ValueError(f"--extent / --voxel-size: {exc}; give a smaller extent or a larger voxel size") from exc
    _check_number("--band", args.band, 0.0, unit=" (m)")
    _check_number("--max-age", args.max_age, 0.0, unit=" (s)")
    _check_number("--max-future", args.max_future, 0.0, strict=False, unit=" (s)")
    _check_number("--min-depth", args.min_depth, 0.0, strict=False, unit=" (m)")
    _check_number("--max-depth", args.max_depth, args.min_depth, unit=" (m, above --min-depth)")
    _check_number("--depth-scale", args.depth_scale, 0.0, unit=" (m per depth unit)")
    if args.max_cameras < 1:
        raise ValueError(f"--max-cameras {args.max_cameras}: give at least 1")
    if args.max_queued < 1:
        raise ValueError(f"--max-queued {args.max_queued}: give at least 1")
    if not (math.isfinite(args.max_message_mb) and 0.001 <= args.max_message_mb <= 4096):
        raise ValueError(f"--max-message-mb {args.max_message_mb!r}: give a size in MiB in [0.001, 4096]")
    if args.threads < 1:
        raise ValueError(f"--threads {args.threads}: give at least 1")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``nudge serve-esdf``: check the arguments, then serve until interrupted."""
    check_arguments(args)
    robot = _load_robot(args.robot) if args.robot else None

    import torch

    from nudge.perception import DepthFilter
    from nudge.world.service import EsdfServer
    from nudge.world.service.snapshot import require_zmq

    zmq = require_zmq()
    torch.set_num_threads(args.threads)
    depth_filter = DepthFilter(args.min_depth, args.max_depth, depth_scale=args.depth_scale, nonfinite=args.nonfinite)
    try:
        server = EsdfServer(args.frames, args.snapshots, args.origin, extent=args.extent, voxel_size=args.voxel_size,
                            band=args.band, max_age=args.max_age, max_future=args.max_future, robot=robot,
                            depth_filter=depth_filter, max_cameras=args.max_cameras,
                            max_message_bytes=int(args.max_message_mb * 2**20), max_queued=args.max_queued)
    except zmq.ZMQError as exc:
        raise ValueError(f"--frames {args.frames} / --snapshots {args.snapshots}: cannot bind ({exc}); "
                         f"give free ports or other addresses") from exc
    print(f"serve-esdf: frames on {server.frames_address}, snapshots on {server.snapshots_address}, "
          f"grid {server.shape} at {args.voxel_size} m", flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
