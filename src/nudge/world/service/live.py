"""``LiveWorld``: an SDF over an ESDF client's snapshots, pinned once per control step."""

from __future__ import annotations

import time

import torch

from nudge.world.base import distance_kernel
from nudge.world.service.snapshot import Snapshot, no_map

__all__ = ["LiveWorld"]


class LiveWorld:
    """An SDF over a client's snapshots: ``refresh()`` pins the newest one (once per
    control step); ``distance`` / ``is_empty`` use only the pinned snapshot, so every
    query until the next refresh sees that one consistent map while updates keep
    arriving. Before the first refresh it is an empty world ("not refreshed yet").

    Guidance reads a missing map as an empty world (no guidance). A safety check must not:
    :meth:`map_status` says whether the pinned map may be used now ('' when it may), and
    :mod:`nudge.safety` refuses every chunk while it says why not.

    Args:
        client: anything with ``snapshot() -> Snapshot`` (an
            :class:`~nudge.world.service.client.EsdfClient`); its ``max_age_s``, when it
            has one, bounds the pinned map's age in :meth:`map_status`.

    ``distance(points [..., 3]) -> (dist [...], grad [..., 3])`` is the pinned world's.
    """

    def __init__(self, client) -> None:
        self.client = client
        self._pin: tuple[Snapshot, float] = (no_map("not refreshed yet"), time.monotonic())

    @property
    def current(self) -> Snapshot:
        """The pinned snapshot."""
        return self._pin[0]

    def refresh(self) -> Snapshot:
        """Pin the client's newest snapshot and return it."""
        snap = self.client.snapshot()
        self._pin = (snap, time.monotonic())  # one reference swap: atomic for readers
        return snap

    def map_status(self) -> str:
        """Why the pinned map may not be used now, or '' when it may: the snapshot's own
        reason (no map received, server down or stalled, clock skew, malformed data), or
        its age now (its age when pinned plus the time since) past the client's
        ``max_age_s`` (a loop that stopped refreshing)."""
        snap, pinned_at = self._pin
        if snap.reason:
            return snap.reason
        max_age = getattr(self.client, "max_age_s", None)
        age = snap.age_s + (time.monotonic() - pinned_at)
        if max_age is not None and not age <= max_age:
            return (f"stale ESDF: the pinned snapshot #{snap.seq} is {age:.3f} s old (> max_age_s={max_age}); "
                    f"refresh() once per control step")
        return ""

    @property
    def is_empty(self) -> bool:
        return self.current.world.is_empty

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.current.world.distance(points)

    def distance_unchecked(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The pinned world's kernel (see :class:`~nudge.world.SDF`)."""
        return distance_kernel(self.current.world)(points)
