"""``LiveWorld``: an SDF over an ESDF client's snapshots, pinned once per control step."""

from __future__ import annotations

import torch

from nudge.world.base import distance_kernel
from nudge.world.service.snapshot import Snapshot, no_map

__all__ = ["LiveWorld"]


class LiveWorld:
    """An SDF over a client's snapshots: ``refresh()`` pins the newest one (once per
    control step); ``distance`` / ``is_empty`` use only the pinned snapshot, so every
    query until the next refresh sees that one consistent map while updates keep
    arriving. Before the first refresh it is an empty world ("not refreshed yet").

    Args:
        client: anything with ``snapshot() -> Snapshot`` (an
            :class:`~nudge.world.service.client.EsdfClient`).

    ``distance(points [..., 3]) -> (dist [...], grad [..., 3])`` is the pinned world's.
    """

    def __init__(self, client) -> None:
        self.client = client
        self.current: Snapshot = no_map("not refreshed yet")

    def refresh(self) -> Snapshot:
        """Pin the client's newest snapshot and return it."""
        self.current = self.client.snapshot()  # one reference swap: atomic for readers
        return self.current

    @property
    def is_empty(self) -> bool:
        return self.current.world.is_empty

    def distance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.current.world.distance(points)

    def distance_unchecked(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The pinned world's kernel (see :class:`~nudge.world.SDF`)."""
        return distance_kernel(self.current.world)(points)
