"""Sub-commands whose modules are imported only when one is chosen (shared by the command groups).

:func:`add_commands` adds a :class:`CommandGroup` to a parser: each
:class:`~nudge.bench.kit.commands.Command` gets its sub-parser (name, one help line) at
once, and its arguments only when the command is parsed, so ``nudge --help`` and ``nudge
bench --help`` import no command at all.
"""

from __future__ import annotations

import argparse
from typing import Iterable

from nudge.bench.kit.commands import Command

__all__ = ["CommandGroup", "add_commands"]


class CommandGroup(argparse._SubParsersAction):
    """An argparse sub-parsers action that fills a sub-parser from its command on first use.

    Each sub-parser stores itself in the parsed arguments (``command_parser``), so errors
    found after parsing (an unknown flag, a value that ``run`` rejects) are reported with
    that command's usage rather than the top-level one.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._pending: dict[str, Command] = {}

    def add_command(self, command: Command) -> argparse.ArgumentParser:
        """The sub-parser of ``command``, its arguments not added yet."""
        if command.name in self._name_parser_map:
            raise ValueError(f"two commands are named {command.name!r}")
        description = command.description or command.help[:1].upper() + command.help[1:] + "."
        parser = self.add_parser(command.name, help=command.help, description=description)
        self._pending[command.name] = command
        return parser

    def load(self, name: str) -> argparse.ArgumentParser:
        """The sub-parser of ``name`` with its command's arguments (imports the command's module once)."""
        parser = self._name_parser_map[name]
        command = self._pending.pop(name, None)
        if command is not None:
            target = command.load()
            if command.description is None and getattr(target, "DESCRIPTION", None):
                parser.description = target.DESCRIPTION  # the module's own, where it has one
            target.add_arguments(parser)
            parser.set_defaults(func=target.run, command_parser=parser)
        return parser

    def load_all(self) -> None:
        """Fill every sub-parser (for tools that walk the whole tree: tests, docs)."""
        for name in list(self._pending):
            self.load(name)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if values and values[0] in self._pending:
            self.load(values[0])
        super().__call__(parser, namespace, values, option_string)


def add_commands(parser: argparse.ArgumentParser, commands: Iterable[Command], dest: str,
                 metavar: str) -> CommandGroup:
    """A required :class:`CommandGroup` on ``parser`` with ``commands``."""
    group = parser.add_subparsers(dest=dest, metavar=metavar, required=True, action=CommandGroup)
    for command in commands:
        group.add_command(command)
    return group
