"""Integer ranges as the command line and the records write them: ``"0-4,7"`` <-> ``[0, 1, 2, 3, 4, 7]``.

:func:`parse_ints` reads comma-separated non-negative integers and inclusive ranges
``a-b`` (spaces around the parts are allowed); :func:`format_ints` writes the shortest
such text of a set of integers. Task indices, init states and episode lists use them.
Torch-free (the ``nudge`` command parses arguments with it before importing torch).
"""

from __future__ import annotations

import re
from typing import Iterable

__all__ = ["parse_ints", "parse_flag", "format_ints"]

_PART = re.compile(r"^(\d+)(?:\s*-\s*(\d+))?$")


def parse_ints(text: str) -> list[int]:
    """``"0-4,7"`` -> ``[0, 1, 2, 3, 4, 7]``, in the order written (duplicates kept; ``""`` -> ``[]``).

    Raises:
        ValueError: a part that is not a non-negative integer or a range ``a-b``, naming it
            and the text; a reversed range (``"3-1 is a reversed range: write 1-3"``).
    """
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        m = _PART.match(part)
        if m is None:
            raise ValueError(f"{part!r} in {str(text)!r} is not a non-negative integer or a range a-b "
                             f"(write e.g. 0-4,7)")
        a, b = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if b < a:
            raise ValueError(f"{a}-{b} is a reversed range: write {b}-{a}")
        out.extend(range(a, b + 1))
    return out


def parse_flag(flag: str, text: str, low: int | None = None, high: int | None = None,
               what: str = "values") -> list[int]:
    """:func:`parse_ints` for a command-line flag: errors name ``flag`` and the text, every
    value must lie in ``low..high`` (``what`` names them in the message) and at least one
    value must be given.

    Raises:
        ValueError: ``"--inits '3-1': 3-1 is a reversed range: write 1-3"``,
            ``"--inits '0-60': 60 is not one of the init states 0..49"``, ``"--tasks '': give at
            least one of the task indices 0..9"``.
    """
    span = f" {low}..{high}" if low is not None and high is not None else ""
    try:
        out = parse_ints(text)
    except ValueError as exc:
        raise ValueError(f"{flag} {str(text)!r}: {exc}") from None
    below = [v for v in out if low is not None and v < low]
    above = [v for v in out if high is not None and v > high]
    if below or above:  # the value furthest out: the one typed, for a range like 0-60
        raise ValueError(f"{flag} {str(text)!r}: {min(below) if below else max(above)} is not one of {what}{span}")
    if not out:
        raise ValueError(f"{flag} {str(text)!r}: give at least one of {what}{span}")
    return out


def format_ints(xs: Iterable[int], sep: str = ",") -> str:
    """``[0, 1, 2, 3, 4, 7]`` -> ``"0-4,7"``: sorted, duplicates dropped, runs as ``a-b``
    (``sep`` between parts; ``[]`` -> ``""``). :func:`parse_ints` reads it back."""
    v = sorted({int(x) for x in xs})
    parts: list[str] = []
    start = 0
    for i in range(1, len(v) + 1):
        if i == len(v) or v[i] != v[i - 1] + 1:
            parts.append(str(v[start]) if start == i - 1 else f"{v[start]}-{v[i - 1]}")
            start = i
    return sep.join(parts)
