"""Which cameras' frames a live map fuses: stamps, order, expiry and the camera cap.

One policy for :class:`~nudge.world.service.EsdfServer` and
:class:`~nudge.world.IncrementalESDF`, so a map built in-process and one served over the
wire keep and drop the same frames:

- *Stamps.* A frame's ``stamp`` is capture time in seconds: a finite real number
  (:func:`check_stamp`). NaN, ``+-inf``, a bool or a string is a ``ValueError`` naming the
  camera (a NaN stamp once emptied the fused set: every comparison with it is false).
- *Order.* A frame older than its camera's fused frame is out of order (``ValueError``).
- *Expiry.* Frames more than ``max_age`` seconds behind the newest fused frame are dropped
  (their obstacles would be served as if current); ``max_age=None`` keeps every frame.
- *Cap.* At most ``max_cameras`` cameras hold a slot. When a frame of a new camera finds
  every slot taken, the slots of expired cameras free first; if none expired and the
  camera was fused before (one of the last ``known`` cameras to be fused), it takes the
  slot of the camera with the stalest frame, so a burst of one-shot camera ids can never
  lock a real camera out; otherwise its frame is refused (``ValueError`` naming the cap).

Shapes: none; stamps are Python floats, camera ids strings.
"""

from __future__ import annotations

import math
import numbers
from collections import OrderedDict
from collections.abc import Iterable, Mapping

__all__ = ["CameraSlots", "check_stamp"]


def check_stamp(stamp: object, camera_id: str) -> float:
    """``stamp`` as a float: a real number (not a bool), finite; else ``ValueError`` naming
    the camera (module doc)."""
    if isinstance(stamp, bool) or not isinstance(stamp, numbers.Real):
        raise ValueError(f"frame from camera {camera_id!r} has stamp {stamp!r}: it must be a finite number "
                         f"of seconds (capture time)")
    v = float(stamp)
    if not math.isfinite(v):
        raise ValueError(f"frame from camera {camera_id!r} is stamped {v!r}: the stamp must be a finite "
                         f"number of seconds (capture time)")
    return v


class CameraSlots:
    """The camera cap and expiry of a live map (module doc).

    Args:
        max_cameras: slots, an int ``>= 1``.
        max_age: seconds behind the newest fused frame after which a camera's frame
            expires (finite ``> 0``), or None (never).
        known: how many recently fused camera ids are remembered as "fused before"
            (default ``4 * max_cameras``, at least 64): bounded memory under any number
            of ids.

    The only state is that memory of fused ids (:meth:`fused` adds to it); every other
    answer is a function of the slots passed in.
    """

    def __init__(self, max_cameras: int, max_age: float | None = None, known: int | None = None) -> None:
        if isinstance(max_cameras, bool) or not isinstance(max_cameras, int) or max_cameras < 1:
            raise ValueError(f"max_cameras must be an integer >= 1, got {max_cameras!r}")
        if max_age is not None and (isinstance(max_age, bool) or not isinstance(max_age, numbers.Real)
                                    or not (math.isfinite(max_age) and max_age > 0)):
            raise ValueError(f"max_age must be a finite number of seconds > 0 or None, got {max_age!r}")
        self.max_cameras, self.max_age = max_cameras, None if max_age is None else float(max_age)
        self.known = max(64, 4 * max_cameras) if known is None else int(known)
        self._known: OrderedDict[str, None] = OrderedDict()

    def was_fused(self, camera_id: str) -> bool:
        """True if ``camera_id`` is one of the last :attr:`known` cameras fused."""
        return camera_id in self._known

    def fused(self, camera_ids: Iterable[str]) -> None:
        """Remember that these cameras' frames built a map."""
        for cam in camera_ids:
            self._known[cam] = None
            self._known.move_to_end(cam)
        while len(self._known) > self.known:
            self._known.popitem(last=False)

    def expired(self, held: Mapping[str, float | None], newest: float | None = None) -> list[str]:
        """Cameras of ``held`` (id -> stamp of its frame) more than ``max_age`` behind
        ``newest`` (default: the newest of ``held``); unstamped frames never expire."""
        stamps = [s for s in held.values() if s is not None]
        if self.max_age is None or not stamps:
            return []
        top = max(stamps) if newest is None else max(newest, max(stamps))
        return [k for k, s in held.items() if s is not None and top - s > self.max_age]

    def admit(self, camera_id: str, stamp: float | None, held: Mapping[str, float | None]) -> list[str]:
        """The cameras of ``held`` (id -> stamp of the frame holding its slot) to drop so
        that ``camera_id``'s frame stamped ``stamp`` gets a slot: ``[]`` when it holds one or
        one is free, the expired cameras, or the stalest camera for a camera fused before;
        ``ValueError`` naming the cap when the frame is refused (module doc)."""
        if camera_id in held or len(held) < self.max_cameras:
            return []
        gone = self.expired(held, stamp)
        if gone:
            return gone
        if self.was_fused(camera_id):
            return [min(held, key=lambda k: -math.inf if held[k] is None else held[k])]
        raise ValueError(f"frame from camera {camera_id!r} dropped: {self.max_cameras} cameras are already "
                         f"fused, none expired (max_cameras={self.max_cameras}, max_age={self.max_age})")
