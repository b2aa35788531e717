"""The policy side of the live ESDF service: a client holding the newest snapshot.

    [snapshots address]  --PUB-->  EsdfClient (SUB, CONFLATE) in the policy process

``EsdfClient.snapshot()`` returns within ``timeout_s`` (keep it below one control
period) a :class:`~nudge.world.service.snapshot.Snapshot`: the newest valid ESDF and
its age, or -- when nothing arrived, the server is down or stalled (age >
``max_age_s``), the stamp lay in the future when it arrived (clock skew), or the data
were malformed or over the size cap -- an :class:`~nudge.world.base.EmptyWorld`
(``is_empty`` True, so the guide returns the identity and reports "empty world") with
the reason. A receiver thread owns the socket, so any thread may call it.

Clock model. Stamps are the sender's ``time.time()`` seconds at capture; a map is as
old as its *oldest* fused camera frame (``oldest_stamp``). The client trusts a
sender's stamp only as far as its own clocks confirm it:

- on arrival (wall time ``t_recv``): a map stamped more than ``max_future_s`` ahead of
  ``t_recv`` is rejected for good (clocks differ), never kept until its stamp "comes
  due"; otherwise its age at arrival is ``a0 = max(0, t_recv - oldest_stamp)``;
- afterwards: ``age = max(now - oldest_stamp, a0 + (monotonic now - monotonic at
  arrival))``. The second term grows with the client's own monotonic clock from the
  moment of receipt, so a map received ``x`` seconds ago is never younger than ``x``
  whatever its stamp says (a stamp within ``max_future_s`` ahead, or a wall clock
  stepped back, cannot keep a dead server's map fresh); the first term keeps a sender
  stamp that is already old (a slow pipeline, a dead camera) counting against it.

Sender and client still need clocks that agree to within ``max_future_s`` (same host, or
NTP/PTP) for ``age`` to include the capture-to-arrival time.

Large maps. The receiver thread takes each message without copying it
(``recv(copy=False)``), reads the values in place and does every bulk step (finiteness
check, clamp copy, padding, emptiness) as torch ops, which release the GIL: the control
loop's :meth:`EsdfClient.snapshot` is never held up behind a parse, whatever the map size.
Messages over ``max_message_bytes`` are dropped by ZMQ (``MAXMSGSIZE``) before they are
buffered; each drop also drops the connection, which is counted (``disconnects``) and
made again at once, so the next valid map gets through.
"""

from __future__ import annotations

import math
import os
import threading
import time
import weakref

import torch

from nudge.world.base import EmptyWorld
from nudge.world.service.snapshot import Snapshot, no_map, require_zmq
from nudge.world.voxel import VoxelESDF
from nudge.world.service.wire import max_snapshot_bytes, parse_snapshot

__all__ = ["EsdfClient", "map_age"]


def map_age(oldest_stamp: float, age_at_receipt: float, received_mono: float, now: float, now_mono: float) -> float:
    """The clock model's age of a map (module doc): ``max(now - oldest_stamp,
    age_at_receipt + now_mono - received_mono)``; never below the time since receipt."""
    return max(now - oldest_stamp, age_at_receipt + (now_mono - received_mono))


class _Receiver:
    """What the client's receiver thread shares with it. The thread holds only this
    (never the client), so a client that is dropped without ``close()`` is collected
    and its finalizer stops the thread."""

    def __init__(self, sock, monitor, device: torch.device, dtype: torch.dtype, max_future_s: float,
                 address: str = "") -> None:
        self.sock, self.monitor, self.device, self.dtype = sock, monitor, device, dtype
        self.address = address
        self.max_future_s = max_future_s
        # map, seq, ready wall time, arrival monotonic time, age at arrival
        self.current: tuple[VoxelESDF, int, float, float, float] | None = None
        self.errors, self.last_error, self.dead = 0, "", ""
        self.last_seq, self.disconnects = -1, 0
        self.arrived = threading.Condition()
        self.stop = threading.Event()

    def accept(self, frame) -> tuple[tuple | None, str]:
        """Parse one message on this thread -> (new current, error)."""
        t_recv, mono = time.time(), time.monotonic()
        esdf, seq = parse_snapshot(frame, self.device)
        self.last_seq = seq
        ahead = esdf.stamp - t_recv
        if ahead > self.max_future_s:
            return self.current, (f"ESDF snapshot #{seq} stamped {ahead:.3f} s in the future on arrival "
                                  f"(> max_future_s={self.max_future_s}): server and client clocks differ; rejected")
        esdf.prepare(self.dtype, self.device)  # pad the grid here, not in the control loop
        esdf.is_empty  # noqa: B018 - computed once here (a reduction over the grid), not in the control loop
        return (esdf, seq, time.time(), mono, max(0.0, t_recv - esdf.oldest_stamp)), ""

    def run(self) -> None:
        zmq = require_zmq()
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        if self.monitor is not None:
            poller.register(self.monitor, zmq.POLLIN)
        try:
            while not self.stop.is_set():
                ready = dict(poller.poll(20))
                if self.monitor is not None and self.monitor in ready:
                    self._count_events(zmq)
                if self.sock not in ready:
                    continue
                try:
                    frame = self.sock.recv(zmq.NOBLOCK, copy=False)
                except zmq.Again:
                    continue
                try:
                    current, error = self.accept(frame)
                except Exception as exc:  # noqa: BLE001 - any bad message means "no new map"
                    current, error = self.current, f"malformed snapshot: {exc}"
                del frame  # the message's memory goes now, not with the next one
                with self.arrived:
                    self.errors += bool(error)
                    self.current, self.last_error = current, error
                    self.arrived.notify_all()
        except Exception as exc:  # noqa: BLE001 - e.g. the ZMQ context was terminated
            self.dead = f"ESDF receiver thread stopped: {type(exc).__name__}: {exc}"
        finally:
            if self.monitor is not None:
                try:
                    self.sock.disable_monitor()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
                self.monitor.close(0)
            self.sock.close(0)
            with self.arrived:
                self.arrived.notify_all()

    def _count_events(self, zmq) -> None:
        from zmq.utils.monitor import recv_monitor_message

        while True:
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            if event["event"] == zmq.EVENT_DISCONNECTED:
                self.disconnects += 1
                # ZMQ does not reconnect a session it ended for a protocol error (an
                # oversize message): connect again, so the next valid map gets through.
                try:
                    self.sock.disconnect(self.address)
                except zmq.ZMQError:  # already gone
                    pass
                self.sock.connect(self.address)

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
        max_age_s: a snapshot older than this (clock model in the module doc: by its
            oldest fused camera frame, and never younger than the time since it
            arrived) is stale -> fallback. The server's ``max_age`` has the same default.
        max_future_s: a snapshot stamped further ahead of this host's clock on arrival
            is rejected (clock skew).
        device, dtype: where snapshots' values live and the floating dtype the policy
            queries in.
        max_message_bytes: larger snapshot messages are dropped unread (ZMQ
            ``MAXMSGSIZE``); default: the largest grid within the voxel memory budget.
    """

    def __init__(self, address: str, timeout_s: float = 0.005, max_age_s: float = 0.5, device=None,
                 max_future_s: float = 0.1, dtype: torch.dtype = torch.float32,
                 max_message_bytes: int | None = None) -> None:
        zmq = require_zmq()
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in (timeout_s, max_age_s, max_future_s))
        if not (ok and 0 <= timeout_s <= 10 and max_age_s > 0 and max_future_s >= 0):
            raise ValueError(f"need finite 0 <= timeout_s <= 10, max_age_s > 0, max_future_s >= 0 (seconds), "
                             f"got {timeout_s}, {max_age_s}, {max_future_s}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype must be a floating torch dtype (the policy's query dtype), got {dtype!r}")
        cap = max_snapshot_bytes() if max_message_bytes is None else max_message_bytes
        if isinstance(cap, bool) or not isinstance(cap, int) or cap < 1024:
            raise ValueError(f"max_message_bytes must be an integer >= 1024 (bytes), got {max_message_bytes!r}")
        self.timeout_s, self.max_age_s, self.max_future_s = timeout_s, max_age_s, max_future_s
        self.max_message_bytes = cap
        self.device, self.dtype = torch.device(device or "cpu"), dtype
        sock = zmq.Context.instance().socket(zmq.SUB)
        sock.setsockopt(zmq.CONFLATE, 1)  # keep only the newest message
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, cap)  # oversize: dropped before it is buffered
        sock.setsockopt(zmq.SUBSCRIBE, b"")
        monitor = sock.get_monitor_socket(zmq.EVENT_DISCONNECTED)
        sock.connect(address)
        self._rx = _Receiver(sock, monitor, self.device, dtype, max_future_s, address)
        self._pid = os.getpid()
        self._thread = threading.Thread(target=self._rx.run, name="EsdfClient", daemon=True)
        self._thread.start()  # the sockets belong to this thread from here on
        self._finalizer = weakref.finalize(self, self._rx.shutdown)

    @property
    def errors(self) -> int:
        """Malformed or rejected snapshots received so far (assignable, e.g. reset to 0)."""
        return self._rx.errors

    @errors.setter
    def errors(self, n: int) -> None:
        self._rx.errors = n

    @property
    def last_error(self) -> str:
        """Why the last message was rejected ('' after a valid one)."""
        return self._rx.last_error

    @property
    def disconnects(self) -> int:
        """Times the connection to the server dropped (a snapshot over
        ``max_message_bytes`` drops it; so does a server that stops)."""
        return self._rx.disconnects

    def _age(self, current) -> float:
        if current is None:
            return float("inf")
        return map_age(current[0].oldest_stamp, current[4], current[3], time.time(), time.monotonic())

    def _fresh(self, current) -> bool:
        return current is not None and self._age(current) <= self.max_age_s

    def snapshot(self) -> Snapshot:
        """The newest valid snapshot, or an :class:`EmptyWorld` with the reason (module doc)."""
        rx = self._rx
        if os.getpid() != self._pid:  # checked before any lock: a fork may have copied one held
            return no_map("EsdfClient used in a forked child process: create a new client there")
        if rx.stop.is_set():
            return no_map("EsdfClient is closed")
        current = rx.current
        if not self._fresh(current) and self.timeout_s > 0 and not rx.dead:
            with rx.arrived:  # wait for a new arrival, at most timeout_s
                rx.arrived.wait_for(lambda: rx.current is not current or rx.stop.is_set() or rx.dead
                                    , self.timeout_s)
            current = rx.current
        last_error = rx.dead or rx.last_error
        if current is None:
            reason = last_error or "no ESDF snapshot received (server down or not started?)"
            if rx.disconnects:
                reason += (f"; the connection to the server dropped {rx.disconnects} time(s) (a snapshot over "
                           f"max_message_bytes={self.max_message_bytes} is dropped with it)")
            return Snapshot(EmptyWorld(reason), float("inf"), rx.last_seq, reason)
        esdf, seq, ready = current[:3]
        age = self._age(current)
        if age <= self.max_age_s:
            return Snapshot(esdf, age, seq, "", ready - esdf.stamp)
        reason = f"stale ESDF: newest snapshot is {age:.3f} s old (> max_age_s={self.max_age_s})"
        if esdf.oldest_stamp < esdf.stamp:
            reason += (f", counted from its oldest fused camera frame "
                       f"({esdf.stamp - esdf.oldest_stamp:.3f} s older than its newest)")
        if last_error:
            reason += f"; {last_error}"
        return Snapshot(EmptyWorld(reason), age, seq, reason, ready - esdf.stamp)

    def close(self) -> None:
        """Stop the receiver thread (it closes the socket); later snapshots say "closed"."""
        self._finalizer()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)
