"""The scene format: a world of analytic primitives in a YAML file (docs/scenes.md).

One file, one world, in metres and the robot's base frame::

    obstacles:
      - {type: box, center: [0.45, 0.0, 0.30], half_extents: [0.05, 0.05, 0.05]}
      - {type: box, name: shelf, center: [0.5, 0.2, 0.2], half_extents: [0.1, 0.02, 0.2], rotation: [1, 0, 0, 0]}
      - {type: sphere, center: [0.4, -0.2, 0.5], radius: 0.06}
      - {type: capsule, a: [0.3, 0.3, 0.0], b: [0.3, 0.3, 0.6], radius: 0.03}
      - {type: cylinder, center: [0.6, 0.0, 0.1], radius: 0.05, half_height: 0.1, axis: [0, 0, 1]}
      - {type: halfspace, normal: [0, 0, 1], offset: 0.0}   # free where normal . p > offset

Each entry is one primitive: its ``type`` (a key of :data:`PRIMITIVE_TYPES`), an optional
``name`` (used in error messages) and its constructor's fields. A box's ``rotation`` is its
``R_world_box`` as a wxyz quaternion or a 3x3 matrix.

The file is read strictly, because it comes from outside the program: at most
``max_bytes`` (1 MB) and ``max_obstacles`` (1000 entries); no YAML anchors or aliases
(``&a`` / ``*a``: an alias bomb would expand a few hundred bytes into millions of nodes),
no merge keys (``<<``), no key given twice, nesting at most :data:`MAX_DEPTH` levels; the
values of primitive fields are numbers or lists of numbers (never booleans or strings:
``radius: true`` is not 1 m). ``1e-3`` reads as a number (YAML 1.1 alone would read it
as a string). Every error is a ``ValueError`` that names the file and, for an entry, its
index, name and key.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

from nudge._yaml import MAX_DEPTH, load_strict, read_capped
from nudge.world.base import SDF
from nudge.world.compose import Union
from nudge.world.primitives import Box, Capsule, Cylinder, HalfSpace, Sphere

__all__ = ["load_world", "PRIMITIVE_TYPES", "MAX_SCENE_BYTES", "MAX_OBSTACLES", "NODES_PER_OBSTACLE", "MAX_DEPTH"]

#: The ``type`` names of the scene format and their classes. To read a type of your own,
#: pass ``load_world(path, types={**PRIMITIVE_TYPES, "cone": Cone})``: its constructor's
#: keyword arguments are the entry's fields.
PRIMITIVE_TYPES: Mapping[str, type[SDF]] = MappingProxyType(
    {"box": Box, "sphere": Sphere, "capsule": Capsule, "cylinder": Cylinder, "halfspace": HalfSpace})
#: Default size cap of a scene file (bytes): a scene of primitives is a few kB.
MAX_SCENE_BYTES = 1_000_000
#: Default cap on the number of obstacles in one file.
MAX_OBSTACLES = 1000
#: The most YAML values (scalars, lists, mappings) one entry may take: the parse stops past
#: ``NODES_PER_OBSTACLE * (max_obstacles + 1)``, so a long file is refused before it is all read.
NODES_PER_OBSTACLE = 64

def _numeric(v: object) -> bool:
    """A number that converts to a float (not a bool), or a non-empty list (of lists) of them."""
    if isinstance(v, list):
        return bool(v) and all(_numeric(x) for x in v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        float(v)  # an int of 400 digits does not
    except OverflowError:
        return False
    return True


def _fields_of(cls: type) -> tuple[set[str], set[str]]:
    """``(accepted, required)`` keyword names of ``cls``'s constructor."""
    params = [p for p in inspect.signature(cls).parameters.values()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    return {p.name for p in params}, {p.name for p in params if p.default is p.empty}


def _primitive(item: object, where: str, types: Mapping[str, type]) -> SDF:
    """One obstacle entry -> its primitive; ``where`` is ``FILE: obstacles[i]``."""
    if not isinstance(item, dict):
        raise ValueError(f"{where} must be a mapping with a 'type' (one of {sorted(types)}), got {item!r}")
    name = item.get("name")
    if name is not None and not isinstance(name, str):
        raise ValueError(f"{where}: name must be a string, got {name!r}")
    label = f"{where}" + (f" ({name!r})" if name is not None else "")
    kind = item.get("type")
    if not isinstance(kind, str) or kind.lower() not in types:
        what = "has no 'type'" if kind is None else f"has unknown type {kind!r}"
        raise ValueError(f"{label} {what}; known: {sorted(types)}")
    cls = types[kind.lower()]
    label = f"{where} ({kind.lower()}" + (f" {name!r})" if name is not None else ")")
    fields = {k: v for k, v in item.items() if k not in ("type", "name")}
    accepted, required = _fields_of(cls)
    unknown = [k for k in fields if k not in accepted]
    if unknown:
        raise ValueError(f"{label}: unknown field(s) {unknown}; a {kind.lower()} takes {sorted(accepted)}")
    missing = sorted(required - set(fields))
    if missing:
        raise ValueError(f"{label}: missing field(s) {missing}; a {kind.lower()} takes {sorted(accepted)}")
    for key, value in fields.items():
        if not _numeric(value):
            shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
            raise ValueError(f"{label}: {key} must be a number or a list of numbers (each within float64's "
                             f"range), got {shown}")
    try:
        return cls(**fields)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{label}: {exc}") from exc


def load_world(path: str | Path, *, types: Mapping[str, type] = PRIMITIVE_TYPES,
               max_bytes: int = MAX_SCENE_BYTES, max_obstacles: int = MAX_OBSTACLES) -> SDF:
    """The world of a scene file: its one primitive, or the :class:`~nudge.world.Union` of them.

    Args:
        path: a YAML scene file (module doc; docs/scenes.md).
        types: ``type`` name -> primitive class (default :data:`PRIMITIVE_TYPES`).
        max_bytes: refuse a larger file, before reading it.
        max_obstacles: refuse a file with more entries.

    Raises:
        ValueError: naming the file, for: a file that is missing, unreadable, too large, not
            UTF-8 or not YAML; anchors, aliases, merge keys, a key given twice or nesting
            deeper than :data:`MAX_DEPTH`; no non-empty ``obstacles`` list, other top-level
            keys, or more than ``max_obstacles`` entries; and, naming the entry (index, name)
            and the key, an unknown ``type`` (lists the known ones), unknown or missing
            fields (lists the accepted ones), a value that is not a number or a list of
            numbers (booleans and strings included), or one the primitive refuses.
    """
    p = Path(path)
    text = read_capped(p, max_bytes, "scene file", "a scene of primitives is a few kB")
    data = load_strict(text, str(p), NODES_PER_OBSTACLE * (max_obstacles + 1), "scene file", "a readable scene",
                       f"more than max_obstacles entries hold (at most {NODES_PER_OBSTACLE} each)")
    example = "obstacles: [{type: box, center: [0.45, 0, 0.3], half_extents: [0.05, 0.05, 0.05]}]"
    if not isinstance(data, dict) or not isinstance(data.get("obstacles"), list) or not data["obstacles"]:
        raise ValueError(f"scene file {str(p)!r} must hold a non-empty list 'obstacles' of primitives, e.g. "
                         f"{example}")
    other = [k for k in data if k != "obstacles"]
    if other:
        raise ValueError(f"scene file {str(p)!r}: unknown top-level key(s) {other}; a scene holds 'obstacles' only")
    items = data["obstacles"]
    if len(items) > max_obstacles:
        raise ValueError(f"scene file {str(p)!r} has {len(items):,} obstacles, over the limit of {max_obstacles:,} "
                         f"(max_obstacles)")
    prims = [_primitive(item, f"{p}: obstacles[{i}]", types) for i, item in enumerate(items)]
    return prims[0] if len(prims) == 1 else Union(prims)
