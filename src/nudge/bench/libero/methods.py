"""The LIBERO methods: one registry, one :class:`Method` record per method.

A method is a name (the ``--methods`` key and the records' ``method_key``), a description,
the obstacle conditions it runs in by default, the :class:`~.config.RunConfig` fields its
episodes depend on, and a factory ``factory(config, policy, robot) -> Planner`` (a
:class:`~nudge.bench.kit.planner.Planner`; the planners are in :mod:`.planners`).
Everything the benchmark does with methods reads this table:

* which (condition, method) cells run by default (:func:`default_methods`);
* what a record was run with (:func:`settings`: the method's fields plus
  :data:`GLOBAL_SETTINGS`; a resumed run reuses only the records whose settings equal the
  current ones);
* whether the run needs ``kappa`` (a method whose settings include ``"kappa"``) or the rho
  calibration (``"rho_cal"``), see :mod:`.calibration`;
* the planner of a cell (:func:`make_planner`);
* which method's episodes stand for another's when their planners coincide under the
  run's config (:attr:`Method.same_as`, :func:`same_as`: ``nudge-cal`` at a calibrated rho
  equal to ``--rho`` is ``nudge``);
* the order of the tables (the table's order).

**Adding a method** is one :func:`register` call (docs/libero.md, "Adding a method")::

    from nudge.bench.libero.methods import Method, register
    from nudge.bench.libero.planners import Nudge

    register(Method(
        "nudge-last3", "NUDGE at --rho, guiding only the last 3 denoising steps",
        conditions=(), settings=("rho", "kappa", "d_safe"),
        factory=lambda c, policy, robot: Nudge(policy, c.rho, c.kappa, d_safe=c.d_safe,
                                               action_scale=c.action_scale, robot=robot,
                                               schedule=("last", 3))))

Worker processes (``--workers N``, ``--ray``) import this module afresh: a method
registered at run time in the calling script exists there only if the module that
registers it is imported by them too (put the ``register`` call in a module the factory
lives in, or run with ``--workers 1``, which runs in the calling process).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

__all__ = ["Method", "SameAs", "METHODS", "GLOBAL_SETTINGS", "register", "get_method", "default_methods",
           "make_planner", "same_as", "settings"]

#: the RunConfig fields every record depends on, whatever its method
GLOBAL_SETTINGS = ("policy", "max_steps", "exec_steps", "noise_seed", "episode_seed", "action_scale")
_ROUNDED = ("kappa", "rho", "rho_cal", "d_safe", "verifier_margin")


@dataclass(frozen=True)
class SameAs:
    """When ``config.<field> == config.<equals>``, a method's planner is ``method``'s: its
    episodes are not run again but are ``method``'s, relabelled (``"<name> (<note>)"``).

    Attributes:
        method: the registered method whose episodes stand for this one's (``"nudge"``).
        field: this method's :class:`~.config.RunConfig` field (``"rho_cal"``).
        equals: the field of ``method`` it is compared with (``"rho"``).
        note: what the relabelled records say (``"calibrated: the same rho"``).
    """

    method: str
    field: str
    equals: str
    note: str


@dataclass(frozen=True)
class Method:
    """One method of the benchmark (module doc).

    Attributes:
        name: the key (``--methods``, the records' ``method_key``).
        description: one line for ``--help`` and the docs.
        conditions: the obstacle conditions (:data:`~.obstacles.CONDITIONS`) it runs in
            when ``--methods`` is ``default``.
        settings: the :class:`~.config.RunConfig` fields its episodes depend on beyond
            :data:`GLOBAL_SETTINGS` (e.g. ``("rho", "kappa", "d_safe")``).
        factory: ``factory(config, policy, robot) -> Planner``: the planner from the run's
            :class:`~.config.RunConfig`, the :class:`~.policy.LiberoPolicy` and the task's
            robot (``task.robot``).
        same_as: a :class:`SameAs`, or None (default): the method always runs its own episodes.
    """

    name: str
    description: str
    conditions: tuple[str, ...]
    settings: tuple[str, ...]
    factory: Callable
    same_as: SameAs | None = None

    @property
    def needs_kappa(self) -> bool:
        """True for a guided method (its settings include ``kappa``)."""
        return "kappa" in self.settings


def _unguided(c, policy, robot):
    from .planners import Unguided

    return Unguided(policy)


def _omniguide(c, policy, robot):
    from .planners import OmniGuideStyle

    return OmniGuideStyle(policy, action_scale=c.action_scale, robot=robot)


def _rail(c, policy, robot):
    from .planners import RailStyle

    return RailStyle(policy, c.verifier_margin, action_scale=c.action_scale, robot=robot, exec_steps=c.exec_steps)


def _nudge(c, policy, robot):
    from .planners import Nudge

    return Nudge(policy, c.rho, c.kappa, d_safe=c.d_safe, action_scale=c.action_scale, robot=robot)


def _nudge_cal(c, policy, robot):
    from .planners import Nudge

    return Nudge(policy, c.rho_cal, c.kappa, d_safe=c.d_safe, action_scale=c.action_scale, robot=robot)


def _verified(check: str):
    def factory(c, policy, robot):
        from .planners import NudgeVerified

        return NudgeVerified(policy, c.rho, c.kappa, check=check, margin=c.verifier_margin, exec_steps=c.exec_steps,
                             d_safe=c.d_safe, action_scale=c.action_scale, robot=robot)

    return factory


def _nudge_held(c, policy, robot):
    from .held import HeldObject
    from .planners import Nudge
    from .robot import libero_robot

    return Nudge(policy, c.rho, c.kappa, d_safe=c.d_safe, action_scale=c.action_scale,
                 robot=libero_robot(payload=False), held=HeldObject())


_ALL = ("none", "one", "three", "moving")
_GUIDED = ("rho", "kappa", "d_safe")

#: the registry, in the tables' order: name -> :class:`Method`
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("unguided", "the policy alone", _ALL, (), _unguided),
    Method("omniguide", "OmniGuide-style: five probes near the EEF, scale 0.4, thresholds 0.2 / 0.1 m, on the same "
                        "ESDF", ("one", "three"), (), _omniguide),
    Method("rail", "RAIL-style filter on the simulator's ground-truth obstacles (the unguided chunk, checked)",
           ("one", "three"), ("verifier_margin",), _rail),
    Method("nudge", "NUDGE at --rho (default 0.85, the paper's)", _ALL, _GUIDED, _nudge),
    Method("nudge-cal", "NUDGE at the rho chosen on calibration episodes (--calib-rhos)", ("one", "three"),
           ("rho_cal", "kappa", "d_safe"), _nudge_cal,
           same_as=SameAs("nudge", "rho_cal", "rho", "calibrated: the same rho")),
    Method("nudge-verifier", "NUDGE at --rho, then the RAIL-style check on the ground truth", ("one", "three", "moving"),
           _GUIDED + ("verifier_margin",), _verified("truth")),
    Method("nudge-verifier-esdf", "NUDGE at --rho, then the RAIL-style check on the replan's ESDF", ("one",),
           _GUIDED + ("verifier_margin",), _verified("esdf")),
    Method("nudge-held", "NUDGE at --rho with the held object's fitted spheres instead of the payload sphere", ("one",),
           _GUIDED, _nudge_held),
)}


def register(method: Method, *, replace: bool = False) -> Method:
    """Add ``method`` to :data:`METHODS` (after the others). Its name must be new (or
    ``replace=True``), its conditions known and its settings :class:`~.config.RunConfig`
    fields; else a ``ValueError`` naming the value."""
    from dataclasses import fields

    from .config import RunConfig
    from .obstacles import CONDITIONS

    if not isinstance(method, Method):
        raise ValueError(f"register takes a Method, got {type(method).__name__}")
    if not method.name or "," in method.name:
        raise ValueError(f"a method's name must be non-empty and without commas, got {method.name!r}")
    if method.name in METHODS and not replace:
        raise ValueError(f"method {method.name!r} is already registered (pass replace=True to replace it)")
    bad = [c for c in method.conditions if c not in CONDITIONS]
    if bad:
        raise ValueError(f"method {method.name!r}: unknown conditions {bad}; valid: {', '.join(CONDITIONS)}")
    known = {f.name for f in fields(RunConfig)}
    bad = [s for s in method.settings if s not in known]
    if bad:
        raise ValueError(f"method {method.name!r}: settings {bad} are not RunConfig fields; valid: "
                         f"{', '.join(sorted(known))}")
    if method.same_as is not None:
        same = method.same_as
        if not isinstance(same, SameAs):
            raise ValueError(f"method {method.name!r}: same_as must be a SameAs or None, got {type(same).__name__}")
        if same.method not in METHODS or same.method == method.name:
            raise ValueError(f"method {method.name!r}: same_as names {same.method!r}, not another registered method; "
                             f"valid: {', '.join(m for m in METHODS if m != method.name)}")
        bad = [f for f in (same.field, same.equals) if f not in known]
        if bad:
            raise ValueError(f"method {method.name!r}: same_as fields {bad} are not RunConfig fields")
    if not callable(method.factory):
        raise ValueError(f"method {method.name!r}: factory must be callable (config, policy, robot) -> Planner")
    METHODS[method.name] = method
    return method


def get_method(name: str) -> Method:
    """The registered method ``name``; else a ``ValueError`` listing the valid ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}") from None


def default_methods(condition: str) -> tuple[str, ...]:
    """The methods ``condition`` runs when ``--methods`` is ``default`` (in the table's order)."""
    return tuple(m.name for m in METHODS.values() if condition in m.conditions)


def make_planner(name: str, config, policy, robot):
    """The planner of method ``name`` for a run's :class:`~.config.RunConfig`."""
    return get_method(name).factory(config, policy, robot)


def same_as(name: str, config) -> str | None:
    """The method whose episodes are method ``name``'s under ``config`` (its
    :attr:`Method.same_as` when the two fields are equal), else None."""
    same = get_method(name).same_as
    if same is None or getattr(config, same.field) != getattr(config, same.equals):
        return None
    return same.method


def settings(name: str, config) -> dict:
    """What the records of method ``name`` run with ``config`` depend on (module doc), in
    the records' form (floats rounded; a resumed run compares these dicts)."""
    out = {k: getattr(config, k) for k in GLOBAL_SETTINGS + get_method(name).settings}
    out["episode_seed"] = config.obstacle_seed
    out["action_scale"] = [round(float(v), 6) for v in out["action_scale"]]
    for k in _ROUNDED:
        if k in out and out[k] is not None:
            out[k] = round(float(out[k]), 8)
    return out
