"""Calibrating ``kappa``, the gradient scale that turns a normalized weight ``rho`` into ``w``.

``kappa`` is the median non-zero ``l_inf`` norm of ``dC/dA`` over a calibration set of the
policy's own unguided chunks (SPEC section 3): :func:`calibrate_kappa` computes it (each
chunk in every scene, or each chunk in its own map with ``worlds=``), :func:`gradient_norms`
the per-chunk norms several processes can pool with :meth:`KappaCalibration.from_norms`.
:class:`~nudge.guidance.Guide` takes the result as ``kappa=``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Sequence

import torch

from .cost import CollisionCost
from .decoders.base import Decoder
from .guidance import Guide

if TYPE_CHECKING:
    from .world import SDF

__all__ = ["KappaCalibration", "calibrate_kappa", "gradient_norms"]


@dataclass(frozen=True)
class KappaCalibration:
    """The gradient scale ``kappa`` and how it was measured.

    Attributes:
        kappa: median non-zero ``l_inf`` norm of ``dC/dA`` (the decoder's input units per cost
            unit: normalized units for a normalized policy, raw ones otherwise).
        n_chunks: chunks evaluated; ``n_nonzero``: chunks with a non-zero gradient.
        d_safe: the cost's margin; ``meta``: free-form provenance (robot, decoder, scenes, seed).
    """

    kappa: float
    n_chunks: int
    n_nonzero: int
    d_safe: float
    meta: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def from_norms(cls, norms, d_safe: float, meta: dict | None = None) -> "KappaCalibration":
        """The calibration of gradient norms ``[N]`` (:func:`gradient_norms`, possibly pooled
        from several scenes or processes): their conventional median over the non-zero ones
        (the mean of the two middle values for an even count), computed in float64.

        Raises:
            ValueError: no norm is non-zero (no chunk came within ``d_safe`` of an obstacle).
        """
        allv = torch.as_tensor(norms).reshape(-1).double()
        nz = allv[allv > 0]
        if nz.numel() == 0:
            raise ValueError(f"no calibration chunk has a non-zero collision gradient ({allv.numel()} evaluated); "
                             f"kappa needs chunks that come within d_safe of an obstacle")
        v, n = nz.sort().values, nz.numel()
        median = 0.5 * (float(v[(n - 1) // 2]) + float(v[n // 2]))  # the middle one, or the mean of the two
        return cls(median, int(allv.numel()), int(n), float(d_safe), dict(meta or {}))

    @classmethod
    def load(cls, path: str | Path) -> "KappaCalibration":
        data = json.loads(Path(path).read_text())
        try:
            return cls(**data)
        except TypeError as exc:
            raise ValueError(f"{path} is not a kappa calibration file: {exc}") from exc


def gradient_norms(
    cost: CollisionCost | Iterable[CollisionCost],
    decoder: Decoder,
    chunks: torch.Tensor,
    q_t: torch.Tensor,
    *,
    worlds: Sequence[SDF] | None = None,
) -> torch.Tensor:
    """The ``l_inf`` norm of ``dC/dA`` of every chunk: what :func:`calibrate_kappa` takes the median of.

    Args:
        cost: one cost or several (one per calibration scene, same robot); with ``worlds``,
            one cost whose robot, ``d_safe`` and ``substeps`` score every chunk.
        decoder: the policy's decoder.
        chunks: ``[N, H, d]`` normalized clean chunks.
        q_t: ``[N, n_q]`` the joints each chunk starts from.
        worlds: one :class:`~nudge.world.SDF` per chunk (``len(worlds) == N``): chunk ``i``
            is scored in ``worlds[i]`` alone (a closed loop that builds a map per replan);
            ``cost``'s own world is then not used.

    Returns:
        ``[S * N]`` (every chunk in each of ``S`` costs, cost by cost) or, with ``worlds``, ``[N]``.
    """
    if worlds is None:
        costs = [cost] if isinstance(cost, CollisionCost) else list(cost)
        pairs = [(c, chunks, q_t) for c in costs]
    else:
        if not isinstance(cost, CollisionCost):
            raise ValueError(f"with worlds, cost must be one CollisionCost (its robot and margin score every "
                             f"chunk), got {type(cost).__name__}")
        worlds = list(worlds)
        if len(worlds) != chunks.shape[0] or q_t.shape[0] != chunks.shape[0]:
            raise ValueError(f"worlds must hold one SDF per chunk: {len(worlds)} worlds, chunks "
                             f"{tuple(chunks.shape)}, q_t {tuple(q_t.shape)}")
        pairs = [(CollisionCost(cost.robot, w, cost.d_safe, cost.substeps), chunks[i:i + 1], q_t[i:i + 1])
                 for i, w in enumerate(worlds)]
    norms = []
    with torch.inference_mode():
        for c, A, q in pairs:
            _, grad_A = Guide(c, decoder, w=1.0).gradient(A, q)
            norms.append(grad_A.reshape(grad_A.shape[0], -1).abs().amax(-1))
    return torch.cat(norms) if norms else torch.zeros(0)


def calibrate_kappa(
    cost: CollisionCost | Iterable[CollisionCost],
    decoder: Decoder,
    chunks: torch.Tensor,
    q_t: torch.Tensor,
    meta: dict | None = None,
    *,
    worlds: Sequence[SDF] | None = None,
) -> KappaCalibration:
    """Median non-zero ``l_inf`` norm of ``dC/dA`` over chunks and scenes (SPEC section 3).

    The median is the conventional one: the middle value of the sorted non-zero norms,
    the mean of the two middle values when their number is even (``torch.median`` would
    return the lower of the two).

    Units: ``kappa`` is in the decoder's input units per unit cost, whatever they are.
    For a policy with normalized actions (a decoder with a normalizer) that is normalized
    units; for raw actions (radians for joint deltas, metres for EEF deltas) it is raw
    units, and nothing is rescaled: ``rho`` then bounds a typical step in radians (or
    metres), see :class:`Guide`. Calibrate on the same decoder the guide uses, so that
    ``kappa`` and the guide's gradient are in the same units.

    Args:
        cost: one cost or several (one per calibration scene, same robot): every chunk is
            scored in every scene. With ``worlds``: one cost (its robot and margin).
        decoder: the policy's decoder.
        chunks: ``[N, H, d]`` normalized clean chunks (e.g. the policy's unguided outputs).
        q_t: ``[N, n_q]`` the joints each chunk starts from.
        meta: provenance to store with the value.
        worlds: one SDF per chunk, pairing each chunk with the map it was planned in (a
            closed loop that builds a map per replan: chunk ``i`` is scored in
            ``worlds[i]`` only), see :func:`gradient_norms`.

    Norms computed elsewhere (several processes, each scoring its own episodes with
    :func:`gradient_norms`) pool into one value with :meth:`KappaCalibration.from_norms`.

    Example (a map per replan)::

        cost = nudge.CollisionCost(robot, maps[0], d_safe=0.02)
        cal = nudge.calibrate_kappa(cost, decoder, chunks, q_t, worlds=maps)

    Raises:
        ValueError: no chunk has a non-zero gradient in any scene (nothing to calibrate on:
            use scenes where the policy's chunks come near obstacles); ``worlds`` not one
            per chunk.
    """
    costs = [cost] if isinstance(cost, CollisionCost) else list(cost)
    norms = gradient_norms(cost if worlds is not None else costs, decoder, chunks, q_t, worlds=worlds)
    return KappaCalibration.from_norms(norms, costs[0].d_safe, meta)
