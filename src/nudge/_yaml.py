"""Strict YAML for files that come from outside the program (scene files, sphere files).

:func:`read_capped` reads at most ``max_bytes`` (checked before reading and while reading,
for files whose size the file system does not report, such as ``/dev/zero``);
:func:`load_strict` parses one document with PyYAML's safe loader, refusing what lets a
small file become a large or ambiguous one: anchors and aliases (``&a`` / ``*a``: an alias
bomb expands a few hundred bytes into millions of nodes), merge keys (``<<``), a key given
twice (plain YAML keeps the last silently), collections as keys, more than ``max_nodes``
values and nesting deeper than :data:`MAX_DEPTH`. ``1e-3`` reads as a number, as in YAML
1.2 (YAML 1.1 alone reads it as a string). Every refusal is a ``ValueError`` naming the
file, with its line where YAML gives one.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

__all__ = ["MAX_DEPTH", "read_capped", "load_strict"]

#: Deepest nesting of YAML collections accepted (a scene needs 4: file, list, entry, matrix).
MAX_DEPTH = 8

_NUMBER = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader without anchors or aliases, with bounded nesting and node count,
    and YAML 1.2's exponent floats; :func:`_check_keys` refuses merge and duplicate keys."""

    def __init__(self, text: str, name: str, max_nodes: int, what: str, too_many: str):
        super().__init__(text)
        self.name = name  # the file, in the marks of YAML errors
        self._depth = 0
        self._nodes, self._max_nodes = 0, max_nodes
        self._what, self._too_many = what, too_many

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise yaml.composer.ComposerError(
                None, None, f"YAML anchors and aliases (&name, *name) are not allowed in a {self._what}: "
                "write each entry out", event.start_mark)
        self._nodes += 1
        if self._nodes > self._max_nodes:
            raise yaml.composer.ComposerError(
                None, None, f"more than {self._max_nodes:,} YAML values, {self._too_many}", event.start_mark)
        if isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nesting deeper than {MAX_DEPTH} levels", event.start_mark)
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)


_StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _NUMBER, list("-+0123456789."))


def _check_keys(node: yaml.Node | None, file: str, what: str, path: str = "") -> None:
    """Refuse merge keys, non-scalar keys and keys given twice anywhere under ``node``;
    ``path`` is the node's place (``obstacles[2].center``) for the message."""
    if isinstance(node, yaml.SequenceNode):
        for i, child in enumerate(node.value):
            _check_keys(child, file, what, f"{path}[{i}]")
    elif isinstance(node, yaml.MappingNode):
        seen: set[tuple[str, str]] = set()
        for key_node, value_node in node.value:
            where = f"{file}: {path or 'top level'}"
            line = f"(line {key_node.start_mark.line + 1})"
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise ValueError(f"{where}: merge keys (<<) are not allowed in a {what} {line}")
            if not isinstance(key_node, yaml.ScalarNode):
                raise ValueError(f"{where}: a key must be a name, not a collection {line}")
            key = (key_node.tag, key_node.value)
            if key in seen:
                raise ValueError(f"{where}: key {key_node.value!r} is given twice {line}")
            seen.add(key)
            _check_keys(value_node, file, what, f"{path}.{key_node.value}" if path else key_node.value)


def read_capped(p: Path, max_bytes: int, what: str, hint: str) -> str:
    """The UTF-8 text of file ``p``, refused above ``max_bytes``.

    ``what`` names the kind of file in messages ("scene file"), ``hint`` says how large one
    usually is ("a scene of primitives is a few kB").

    Raises:
        ValueError: the file is missing or unreadable, over ``max_bytes``, or not UTF-8.
    """
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise ValueError(f"{what} {str(p)!r} is {size:,} bytes, over the {max_bytes:,}-byte limit "
                             f"(max_bytes): {hint}")
        with p.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise ValueError(f"cannot read the {what} {str(p)!r}: {exc}") from exc
    if len(data) > max_bytes:
        raise ValueError(f"{what} {str(p)!r} holds more than {max_bytes:,} bytes, the limit (max_bytes): {hint}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {str(p)!r} is not UTF-8 text: {exc}") from exc


def load_strict(text: str, file: str, max_nodes: int, what: str, readable: str, too_many: str) -> object:
    """The one YAML document of ``text`` (``None`` for an empty one), read strictly (module doc).

    Args:
        text: the file's text; ``file``: its name, for messages.
        max_nodes: the most YAML values (scalars, lists, mappings) accepted.
        what: the kind of file ("scene file"); ``readable``: what a good one is ("a readable
            scene"), for the message of a file that is not; ``too_many``: why ``max_nodes`` is
            the limit, for the message of a file over it.

    Raises:
        ValueError: naming the file: not YAML, several documents, NUL bytes, anchors,
            aliases, merge keys, a key given twice, too many values or nesting too deep.
    """
    errors = (yaml.YAMLError, ValueError, TypeError, OverflowError)  # ValueError: e.g. a 5000-digit int
    try:
        loader = _StrictLoader(text, file, max_nodes, what, too_many)  # NUL bytes raise here
        node = loader.get_single_node()
    except errors as exc:
        raise ValueError(f"{what} {file!r} is not {readable}: {exc}") from None
    _check_keys(node, file, what)
    try:
        return loader.construct_document(node) if node is not None else None
    except errors as exc:
        raise ValueError(f"{what} {file!r} is not {readable}: {exc}") from None
