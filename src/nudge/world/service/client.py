"""The policy side of the live ESDF service: a client holding the newest snapshot.

    [snapshots address]  --PUB-->  EsdfClient (SUB, CONFLATE) in the policy process

``EsdfClient.snapshot()`` returns within ``timeout_s`` (keep it below one control
period) a :class:`~nudge.world.service.snapshot.Snapshot`: the newest valid ESDF and
its age, or -- when nothing arrived, the server is down or stalled (age >
``max_age_s``), the stamp lies in the future (clock skew), or the data were malformed
-- an :class:`~nudge.world.base.EmptyWorld` (``is_empty`` True, so the guide returns
the identity and reports "empty world") with the reason. A receiver thread owns the
socket, so any thread may call it. Clocks: stamps are ``time.time()`` seconds; sender
and client must share a clock (same host or NTP/PTP).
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
from nudge.world.wire import parse_snapshot

__all__ = ["EsdfClient"]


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
        zmq = require_zmq()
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
                    esdf.prepare(self.dtype, self.device)  # pad the grid here, not in the control loop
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
        zmq = require_zmq()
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
        """The newest valid snapshot, or an :class:`EmptyWorld` with the reason (module doc)."""
        rx = self._rx
        if os.getpid() != self._pid:  # checked before any lock: a fork may have copied one held
            return no_map("EsdfClient used in a forked child process: create a new client there")
        if rx.stop.is_set():
            return no_map("EsdfClient is closed")
        current = rx.current
        if not self._fresh(current) and self.timeout_s > 0 and not rx.dead:
            with rx.arrived:  # wait for a new arrival, at most timeout_s
                rx.arrived.wait_for(lambda: rx.current is not current or rx.stop.is_set() or rx.dead,
                                    self.timeout_s)
            current = rx.current
        last_error = rx.dead or rx.last_error
        if current is None:
            return no_map(last_error or "no ESDF snapshot received (server down or not started?)")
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
        return Snapshot(EmptyWorld(reason), age, seq, reason, ready - esdf.stamp)

    def close(self) -> None:
        """Stop the receiver thread (it closes the socket); later snapshots say "closed"."""
        self._finalizer()
        if threading.current_thread() is not self._thread:
            self._thread.join(2.0)
