"""The one planner protocol of the closed-loop benchmarks.

A *planner* is a method under test: it turns an observation and the initial noise of a
replan into an action chunk. Its lifecycle is the same in every task::

    planner.begin(episode)                 # before an episode (or a batch run together)
    every replan:
        chunk = planner.plan(observation, noise)
        (the task executes part of the chunk)
    record.extra = planner.stats()         # after it

What ``episode``, ``observation`` and ``chunk`` are is the task's own and is documented in
its rollout module:

* sphere (:mod:`nudge.bench.sphere.rollout`): ``begin(episodes)`` with the whole batch of
  :class:`~nudge.bench.sphere.task.Episodes` (every episode steps together),
  ``plan((q [E, 7], p_goal [E, 3]), noise [E, H, 7]) -> deltas [E, H, 7]``;
* LIBERO (:mod:`nudge.bench.libero.planners`, :mod:`nudge.bench.libero.rollout`): ``begin(task)`` with the
  :class:`~nudge.bench.libero.env.LiberoTask` reset to the episode (the planner keeps the
  task to render views and read joints), ``plan(state [S], noise [1, H, 7]) -> actions [H, 7]``.

Optional members (:class:`PlannerBase` gives the defaults): ``stop`` (True ends the episode,
``end = "frozen"``: a filter that rejected too many chunks in a row), ``last_fallback``
(the last chunk is a fallback, not the method's own plan) and ``timing`` (seconds summed
over replans per stage, ``n`` the number of replans).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

__all__ = ["Planner", "PlannerBase"]


@runtime_checkable
class Planner(Protocol):
    """A method under test (module doc): ``begin``, ``plan`` at every replan, ``stats``."""

    name: str

    def begin(self, episode: Any) -> None:
        """Before an episode: reset per-episode state (the task's ``episode`` object)."""
        ...

    def plan(self, observation: Any, noise: torch.Tensor) -> Any:
        """One replan: the chunk to execute from ``observation`` with initial ``noise``."""
        ...

    def stats(self) -> dict:
        """After an episode: per-episode counts stored with its record (``{}`` if none)."""
        ...


class PlannerBase:
    """Defaults of the optional :class:`Planner` members; subclasses write ``plan``.

    ``timing`` holds seconds per stage summed over the episode's replans (``view_s``,
    ``esdf_s``, ``sample_s``, ``check_s``) and ``n`` the replans; :meth:`begin` zeroes it.
    """

    name = "planner"
    stop = False
    last_fallback = False

    def __init__(self) -> None:
        self.timing: dict = {"view_s": 0.0, "esdf_s": 0.0, "sample_s": 0.0, "check_s": 0.0, "n": 0}

    def begin(self, episode: Any) -> None:
        self.timing = {k: 0 if k == "n" else 0.0 for k in self.timing}

    def plan(self, observation: Any, noise: torch.Tensor) -> Any:  # pragma: no cover - the contract
        raise NotImplementedError(f"{type(self).__name__} must implement plan(observation, noise)")

    def stats(self) -> dict:
        return {}
