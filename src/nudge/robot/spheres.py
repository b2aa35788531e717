"""Collision spheres: cuRobo-compatible YAML files, payloads and named subsets.

A sphere set maps link names to lists of spheres given in that link's frame
(metres)::

    collision_spheres:
      panda_link1:
        - center: [0.0, -0.08, 0.0]
          radius: 0.06

This is cuRobo's format: ``load_spheres`` accepts such a file, a full cuRobo robot
config (``robot_cfg: kinematics: collision_spheres:``) or a bare ``{link: [...]}``
mapping. Spheres with a negative radius (cuRobo's placeholder for unused slots) are
dropped on load; a zero radius is kept only for payload slots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import yaml

from .._checks import MAX_LENGTH
from .._yaml import load_strict, read_capped

__all__ = ["CollisionSphere", "Payload", "load_spheres", "save_spheres", "parse_spheres", "spheres_to_dict",
           "MAX_SPHERE_FILE_BYTES", "MAX_SPHERE_FILE_NODES"]

#: Size cap of a sphere file (bytes): a robot's spheres take a few kB (cuRobo's Panda: 4 kB).
MAX_SPHERE_FILE_BYTES = 10_000_000
#: The most YAML values a sphere file may hold (a sphere is about 6: its mapping, centre and radius).
MAX_SPHERE_FILE_NODES = 1_000_000


@dataclass(frozen=True)
class CollisionSphere:
    """One collision sphere in the frame of ``link``.

    Attributes:
        link: name of the link the sphere rides on.
        center: ``(x, y, z)`` in the link frame, metres.
        radius: metres, > 0.
    """

    link: str
    center: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        if len(self.center) != 3:
            raise ValueError(f"sphere on {self.link!r}: center must have 3 entries, got {self.center!r}")
        if not all(_finite(v) for v in self.center):
            raise ValueError(f"sphere on {self.link!r}: center must be 3 finite numbers with |x| <= "
                             f"{MAX_LENGTH:g} (metres), got {self.center!r}")
        if not self.radius > 0:
            raise ValueError(f"sphere on {self.link!r}: radius must be > 0, got {self.radius!r}")
        if not _finite(self.radius):
            raise ValueError(f"sphere on {self.link!r}: radius must be finite and <= {MAX_LENGTH:g} (metres), "
                             f"got {self.radius!r}")


@dataclass(frozen=True)
class Payload:
    """A held object approximated by spheres rigidly attached to ``link``.

    Attributes:
        link: the link holding the object (e.g. ``"panda_hand"``).
        offset: ``(x, y, z)`` of the object's reference point in the link frame, metres.
        radius: radius of the single sphere when ``spheres`` is not given, metres.
        spheres: optional ``((x, y, z), r)`` pairs relative to ``offset`` for
            objects that need more than one sphere.
        name: label used in diagnostics (the spheres are reported on this name).
    """

    link: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.035
    spheres: tuple[tuple[tuple[float, float, float], float], ...] | None = None
    name: str = "payload"

    def __post_init__(self) -> None:
        if len(self.offset) != 3 or not all(_finite(v) for v in self.offset):
            raise ValueError(f"payload offset must be 3 finite numbers (metres), got {self.offset!r}")
        if self.spheres is None and not (self.radius > 0 and _finite(self.radius)):
            raise ValueError(f"payload radius must be finite and > 0, got {self.radius!r}")

    def to_spheres(self) -> list[CollisionSphere]:
        """The payload as spheres on ``self.link``."""
        parts = self.spheres if self.spheres is not None else (((0.0, 0.0, 0.0), self.radius),)
        out = []
        for c, r in parts:
            center = tuple(float(o + x) for o, x in zip(self.offset, c))
            out.append(CollisionSphere(self.link, center, float(r)))  # type: ignore[arg-type]
        return out


def _finite(v: object) -> bool:
    """A real number, finite and within +-MAX_LENGTH metres (so it stays finite in float32)."""
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return math.isfinite(x) and abs(x) <= MAX_LENGTH


def _number(v, where: str, what: str) -> float:
    """``v`` as a float; a bool (``radius: true`` would read as 1 m) or a string (``"0.05"``)
    is a ``ValueError`` naming the entry (``where``) and ``what``, as scene files refuse them."""
    if isinstance(v, (bool, str)):
        raise ValueError(f"{where}: {what} (metres), got {v!r}")
    return float(v)


def parse_spheres(data: Mapping) -> list[CollisionSphere]:
    """Spheres from a parsed YAML mapping (any of the accepted layouts, see module doc)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"sphere data must be a mapping, got {type(data).__name__}")
    if "robot_cfg" in data:
        data = data["robot_cfg"].get("kinematics", {})
    if "collision_spheres" in data:
        data = data["collision_spheres"]
    if not isinstance(data, Mapping):
        raise ValueError("collision_spheres must map link names to lists of spheres")
    out: list[CollisionSphere] = []
    for link, items in data.items():
        if not isinstance(items, Sequence) or isinstance(items, str):
            raise ValueError(f"collision_spheres[{link!r}] must be a list of {{center, radius}}, got {items!r}")
        for k, item in enumerate(items):
            try:
                raw_center, raw_radius = item["center"], item["radius"]
                where = f"collision_spheres[{link!r}][{k}]"
                center = tuple(_number(v, where, "center entries must be numbers") for v in raw_center)
                radius = _number(raw_radius, where, "radius must be a number")
            except (KeyError, TypeError) as exc:
                raise ValueError(
                    f"collision_spheres[{link!r}][{k}] must be {{center: [x, y, z], radius: r}}, got {item!r}"
                ) from exc
            if radius < 0 and math.isfinite(radius):  # cuRobo's placeholder for an unused slot
                continue
            try:
                out.append(CollisionSphere(str(link), center, radius))  # type: ignore[arg-type]
            except ValueError as exc:
                raise ValueError(f"collision_spheres[{link!r}][{k}]: {exc}") from None
    return out


def load_spheres(path: str | Path) -> list[CollisionSphere]:
    """Load spheres from a cuRobo-style YAML file (see module doc).

    Raises:
        FileNotFoundError: no such file.
        ValueError: unreadable bytes or YAML (NUL bytes, bad UTF-8, syntax), a file over
            :data:`MAX_SPHERE_FILE_BYTES`, YAML anchors or aliases (an alias bomb), merge keys
            or a key given twice (read strictly, as scene files are: ``nudge._yaml``), a layout
            that is not a sphere file, or an entry whose centre or radius is not a
            finite number (``.inf``, ``.nan``): the message names the file, the link and
            the entry index.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sphere file not found: {path}")
    text = read_capped(path, MAX_SPHERE_FILE_BYTES, "sphere file", "a robot's spheres take a few kB")
    data = load_strict(text, str(path), MAX_SPHERE_FILE_NODES, "sphere file", "a readable YAML sphere file",
                       f"more than a sphere file needs (at most {MAX_SPHERE_FILE_NODES:,})")
    try:
        return parse_spheres(data or {})
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def spheres_to_dict(spheres: Iterable[CollisionSphere]) -> dict[str, list[dict]]:
    """``{link: [{center, radius}, ...]}`` in first-seen link order."""
    out: dict[str, list[dict]] = {}
    for s in spheres:
        out.setdefault(s.link, []).append(
            {"center": [round(float(v), 6) for v in s.center], "radius": round(float(s.radius), 6)}
        )
    return out


def save_spheres(path: str | Path, spheres: Iterable[CollisionSphere], header: str | None = None) -> None:
    """Write spheres as a cuRobo-compatible ``collision_spheres:`` YAML file.

    ``header`` is written as leading ``#`` comment lines (provenance).
    """
    text = yaml.safe_dump({"collision_spheres": spheres_to_dict(spheres)}, sort_keys=False,
                          default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    Path(path).write_text(text)
