"""The settings of one ``nudge bench libero`` run: :class:`RunConfig`, frozen and checked once.

Everything a run, its workers and its method factories read comes from one
:class:`RunConfig`. It is built once from the command line (:meth:`RunConfig.from_args`),
validated in ``__post_init__`` (a one-line ``ValueError`` naming the flag and the value),
and never changed in place: what calibration finds (``kappa``, ``rho_cal``) and what a
calibration pass runs with (its obstacle seed) are new configs made with
:func:`dataclasses.replace`, so every function says in its signature which config it uses.

Example::

    import dataclasses
    from nudge.bench.libero.config import RunConfig

    config = RunConfig(tasks=(0,), inits=(0, 1), conditions=("one",))
    config = dataclasses.replace(config, kappa=0.0066)      # what calibration found
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..kit.ranges import parse_flag

__all__ = ["RunConfig", "parse_ints", "parse_floats", "parse_scale", "QUICK"]

# What --quick runs (a smoke test of the pipeline, not a result).
QUICK = {"tasks": (0,), "inits": (0, 1), "conditions": ("one",), "methods": ("unguided", "nudge", "nudge-verifier"),
         "calib_inits": (10,), "calib_max_steps": 200}


def parse_ints(text: str, flag: str, low: int | None = None, high: int | None = None,
               what: str = "values") -> tuple[int, ...]:
    """``"0-3,7"`` -> ``(0, 1, 2, 3, 7)``; a one-line ``ValueError`` naming ``flag`` for text
    that is not integers and ranges, a reversed range such as ``3-1``, or a value outside
    ``low..high`` (:func:`nudge.bench.kit.ranges.parse_flag`)."""
    return tuple(parse_flag(flag, text, low, high, what))


def parse_floats(text: str, flag: str) -> tuple[float, ...]:
    """``"0.5,0.7"`` -> ``(0.5, 0.7)``: finite numbers, else a ``ValueError`` naming ``flag``."""
    try:
        vals = tuple(float(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(vals)):
        raise ValueError(f"{flag} must be finite, got {text!r}")
    return vals


def parse_scale(text: str) -> tuple[float, ...]:
    """``--action-scale``: ``"fitted"``, ``"nominal"`` or six positive numbers (m x3, rad x3)."""
    from .env import FITTED_SCALE, NOMINAL_SCALE

    if text == "nominal":
        return tuple(NOMINAL_SCALE)
    if text == "fitted":
        return tuple(FITTED_SCALE)
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != 6 or not all(np.isfinite(vals)) or any(v <= 0 for v in vals):
        raise ValueError(f"--action-scale must be 'fitted', 'nominal' or six positive numbers, got {text!r}")
    return vals


def _fitted() -> tuple[float, ...]:
    from .env import FITTED_SCALE

    return tuple(FITTED_SCALE)


@dataclass(frozen=True)
class RunConfig:
    """One run's settings (module doc). Defaults are the benchmark's (``nudge bench libero``)."""

    #: output folder: ``episodes/task<k>.jsonl``, ``kappa.json``, ``rho.json``, ``libero.json``, ``libero.md``
    out: Path = Path("out/libero")
    #: policy checkpoint: a file or a shipped policy's short name (:data:`~.policy.SHIPPED`); ``None`` is ``default``
    policy: str | None = None
    #: LIBERO-Object task indices (0-9)
    tasks: tuple[int, ...] = tuple(range(10))
    #: the episodes' init states (0-9 are the test ones; 0..49 accepted)
    inits: tuple[int, ...] = tuple(range(10))
    #: obstacle conditions (:data:`~.obstacles.CONDITIONS`)
    conditions: tuple[str, ...] = ("none", "one", "three", "moving")
    #: methods run in every condition (:data:`~.methods.METHODS` keys), or ``None``: each
    #: condition's default methods (:func:`~.methods.default_methods`)
    methods: tuple[str, ...] | None = None
    #: NUDGE's normalized weight for ``nudge`` and the verifier methods, in [0, 1)
    rho: float = 0.85
    #: ``nudge-cal``'s rho; ``None`` until the rho calibration (:mod:`.calibration`) sets it
    rho_cal: float | None = None
    #: the rho values the calibration tries for ``nudge-cal``, each in (0, 1)
    calib_rhos: tuple[float, ...] = (0.5, 0.7, 0.85)
    #: the guides' gradient scale; ``None`` until calibrated (or given with ``--kappa``), > 0
    kappa: float | None = None
    #: the collision cost's margin (m), >= 0
    d_safe: float = 0.02
    #: the chunk filter's sphere clearance (m), >= 0 (RAIL-style and the verifiers)
    verifier_margin: float = 0.02
    #: non-test init states (10-49) of the calibration episodes (kappa and rho)
    calib_inits: tuple[int, ...] = (10, 11)
    #: control steps of a calibration episode; ``None`` is ``max_steps``
    calib_max_steps: int | None = None
    #: the EEF decoder's m and rad per unit action (x3, x3)
    action_scale: tuple[float, ...] = field(default_factory=_fitted)
    #: obstacle-draw seed of the test episodes (the rho calibration draws with ``seed + 1``)
    seed: int = 0
    #: obstacle-draw seed of the episodes this config runs: ``seed`` for the test episodes,
    #: ``seed + 1`` for the rho calibration's; ``None`` is ``seed``
    episode_seed: int | None = None
    #: sampler-noise seed (:func:`~.rollout.noise_seed`)
    noise_seed: int = 0
    #: control steps per episode, >= 1 (280: LIBERO's budget)
    max_steps: int = 280
    #: actions executed per chunk of 10, in 1..10
    exec_steps: int = 5
    #: local worker processes, >= 1, each running whole tasks (unused with ``ray``)
    workers: int = 1
    #: torch CPU threads per worker, >= 1
    threads: int = 1
    #: ``None`` (local processes), ``"auto"`` (a running Ray cluster, else a local Ray instance)
    #: or a Ray address (``ray://host:10001``, ``host:6379``)
    ray: str | None = None
    #: the smoke test (:data:`QUICK`): recorded in the results and their header
    quick: bool = False

    def __post_init__(self) -> None:
        from .env import N_INITS, TASKS, is_test_init
        from .methods import METHODS
        from .obstacles import CONDITIONS

        for name in ("workers", "threads", "max_steps"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {v}")
        if self.calib_max_steps is not None and self.calib_max_steps < 1:
            raise ValueError(f"calib_max_steps must be >= 1, got {self.calib_max_steps}")
        if not 1 <= self.exec_steps <= 10:
            raise ValueError(f"--exec-steps must be in 1..10, got {self.exec_steps}")
        if not (0.0 <= self.rho < 1.0):
            raise ValueError(f"--rho must be in [0, 1), got {self.rho}")
        if self.rho_cal is not None and not (0.0 <= self.rho_cal < 1.0):
            raise ValueError(f"rho_cal must be in [0, 1), got {self.rho_cal}")
        if not self.tasks or any(not 0 <= t < len(TASKS) for t in self.tasks):
            raise ValueError(f"--tasks must be indices 0..{len(TASKS) - 1}, got {','.join(map(str, self.tasks))!r}")
        if not self.inits or any(not 0 <= i < N_INITS for i in self.inits):
            raise ValueError(f"--inits must be init states 0..{N_INITS - 1} (0-9 are the test episodes), "
                             f"got {','.join(map(str, self.inits))!r}")
        bad = [c for c in self.conditions if c not in CONDITIONS]
        if bad or not self.conditions:
            raise ValueError(f"unknown --conditions {bad}; valid: {', '.join(CONDITIONS)}")
        bad = [m for m in self.methods if m not in METHODS] if self.methods is not None else []
        if bad or self.methods == ():
            raise ValueError(f"unknown --methods {bad}; valid: {', '.join(METHODS)} or 'default'")
        if not self.calib_rhos or any(not 0.0 < r < 1.0 for r in self.calib_rhos):
            raise ValueError(f"--calib-rhos must be values in (0, 1), got {','.join(map(str, self.calib_rhos))!r}")
        if not (np.isfinite(self.verifier_margin) and self.verifier_margin >= 0):
            raise ValueError(f"--verifier-margin must be >= 0 m, got {self.verifier_margin}")
        if not (np.isfinite(self.d_safe) and self.d_safe >= 0):
            raise ValueError(f"--d-safe must be >= 0 m, got {self.d_safe}")
        if self.kappa is not None and not (np.isfinite(self.kappa) and self.kappa > 0):
            raise ValueError(f"--kappa must be a positive number, got {self.kappa}")
        if not self.calib_inits or any(is_test_init(i) or not 0 <= i < N_INITS for i in self.calib_inits):
            raise ValueError(f"--calib-inits must be non-test init states 10..{N_INITS - 1} (0-9 are the test "
                             f"episodes), got {','.join(map(str, self.calib_inits))!r}")
        if len(self.action_scale) != 6 or not all(np.isfinite(self.action_scale)) or min(self.action_scale) <= 0:
            raise ValueError(f"--action-scale must be six positive numbers, got {self.action_scale}")
        if self.ray is not None and not str(self.ray).strip():
            raise ValueError("--ray must be 'auto' or a Ray address, got an empty string")

    # ---------------------------------------------------------------- derived
    @property
    def obstacle_seed(self) -> int:
        """The obstacle-draw seed of the episodes this config runs (``episode_seed``, else ``seed``)."""
        return self.seed if self.episode_seed is None else self.episode_seed

    @property
    def calibration_steps(self) -> int:
        """Control steps of a calibration episode (``calib_max_steps``, else ``max_steps``)."""
        return self.max_steps if self.calib_max_steps is None else self.calib_max_steps

    def cells(self) -> list[tuple[str, str]]:
        """The (condition, method) pairs to run: :attr:`methods` in every condition, or each
        condition's default methods."""
        from .methods import default_methods

        return [(c, m) for c in self.conditions for m in (default_methods(c) if self.methods is None else self.methods)]

    # ---------------------------------------------------------------- the command line
    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "RunConfig":
        """The config of parsed ``nudge bench libero`` arguments (:meth:`.cli.Bench.add_arguments`);
        ``--quick`` replaces tasks, init states, conditions, methods and the calibration
        episodes by :data:`QUICK`. Raises a one-line ``ValueError`` naming a bad flag."""
        from .env import N_INITS, TASKS

        methods = None if args.methods == "default" else tuple(m.strip() for m in str(args.methods).split(","))
        kw = dict(out=Path(args.out), policy=str(args.policy) if args.policy else None,
                  tasks=parse_ints(args.tasks, "--tasks", 0, len(TASKS) - 1, "the task indices"),
                  inits=parse_ints(args.inits, "--inits", 0, N_INITS - 1, "the init states"),
                  conditions=tuple(c.strip() for c in str(args.conditions).split(",")), methods=methods,
                  rho=float(args.rho), calib_rhos=parse_floats(args.calib_rhos, "--calib-rhos"),
                  kappa=None if args.kappa is None else float(args.kappa), d_safe=float(args.d_safe),
                  verifier_margin=float(args.verifier_margin), calib_inits=parse_ints(args.calib_inits, "--calib-inits", 0, N_INITS - 1, "the init states"),
                  action_scale=parse_scale(args.action_scale), seed=int(args.seed), noise_seed=int(args.noise_seed),
                  max_steps=int(args.max_steps), exec_steps=int(args.exec_steps), workers=int(args.workers),
                  threads=int(args.threads), ray=getattr(args, "ray", None), quick=bool(args.quick))
        if args.quick:
            kw.update(QUICK)
        return cls(**kw)
