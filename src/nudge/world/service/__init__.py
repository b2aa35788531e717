"""The live ESDF service over ZMQ: depth frames in, ESDF snapshots out.

Processes and sockets (single-part messages, see :mod:`nudge.world.service.wire`)::

    camera process --PUSH-->  [frames address]  EsdfServer  --PUB-->  [snapshots address]
      DepthSender                               (nudge serve-esdf)     EsdfClient (SUB, CONFLATE)
                                                                        in the policy process

- :mod:`~nudge.world.service.server`: ``DepthSender`` (never blocks) and ``EsdfServer``
  (fuses the newest frame of every camera, publishes immutable snapshots).
- :mod:`~nudge.world.service.client`: ``EsdfClient.snapshot()`` returns within its
  timeout the newest valid map, or an :class:`~nudge.world.base.EmptyWorld` with the
  reason (server down, stalled, clock skew, malformed data).
- :mod:`~nudge.world.service.live`: ``LiveWorld``, an SDF pinning one snapshot per
  control step.
- :mod:`~nudge.world.service.snapshot`: the ``Snapshot`` record.

The ``nudge serve-esdf`` command (:mod:`nudge.cli.serve_esdf`) runs an ``EsdfServer``.
"""

from nudge.world.service.client import EsdfClient
from nudge.world.service.live import LiveWorld
from nudge.world.service.server import DepthSender, EsdfServer
from nudge.world.service.snapshot import Snapshot

__all__ = ["DepthSender", "EsdfClient", "EsdfServer", "LiveWorld", "Snapshot"]
