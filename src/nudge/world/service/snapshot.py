"""What the ESDF client hands the control loop, and the service's one optional import.

:class:`Snapshot` is the record :meth:`EsdfClient.snapshot
<nudge.world.service.client.EsdfClient.snapshot>` returns and :class:`LiveWorld
<nudge.world.service.live.LiveWorld>` pins; :func:`no_map` is the snapshot without a
map (an :class:`~nudge.world.base.EmptyWorld` carrying the reason).
"""

from __future__ import annotations

from dataclasses import dataclass

from nudge.world.base import SDF, EmptyWorld

__all__ = ["Snapshot", "no_map", "require_zmq"]


@dataclass(frozen=True)
class Snapshot:
    """One map as the control loop sees it.

    Attributes:
        world: the map, a :class:`~nudge.world.voxel.VoxelESDF`, or an
            :class:`~nudge.world.base.EmptyWorld` when there is none to use.
        age_s: now minus the map's capture stamp (seconds; ``inf`` if none).
        seq: the server's sequence number of the map (-1 if none).
        reason: why there is no usable map ('' when ``world`` is the map).
        latency_s: capture stamp to the moment the map was ready for queries in this
            process (depth transfer, build, publish, parse), seconds; ``inf`` if none.
    """

    world: SDF
    age_s: float
    seq: int
    reason: str
    latency_s: float = float("inf")

    @property
    def ok(self) -> bool:
        """True when ``world`` is a map (``reason`` is empty)."""
        return not self.reason


def no_map(reason: str) -> Snapshot:
    """The snapshot of "no map at all": an :class:`EmptyWorld` with ``reason``."""
    return Snapshot(EmptyWorld(reason), float("inf"), -1, reason)


def require_zmq():
    """The ``zmq`` module (pyzmq), or ImportError saying how to install it."""
    try:
        import zmq
    except ImportError as exc:  # pragma: no cover - dependency missing
        raise ImportError("the ESDF service needs pyzmq: pip install -e '.[service]'") from exc
    return zmq
