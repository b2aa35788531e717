"""How a benchmark task exposes its ``nudge bench`` sub-commands.

Each task has a torch-free module ``nudge.bench.<task>.cli`` with ``COMMANDS``, a tuple of
:class:`Command`. The ``nudge`` command lists them without importing them (so ``nudge
--help`` and ``nudge bench --help`` never import torch); only the command that runs, or
whose ``--help`` is asked for, imports its ``module``, which provides
``add_arguments(parser)`` (argparse only, no heavy imports) and ``run(args) -> int``
(imports what it needs). ``run`` raises ``ValueError`` / ``FileNotFoundError`` with a
one-line message for bad arguments, printed under the command's usage.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["Command"]


@dataclass(frozen=True)
class Command:
    """One sub-command.

    Attributes:
        name: the word after ``nudge bench`` (``"libero"``, ``"libero-check"``).
        help: one line for the command list.
        module: dotted path of the module with ``add_arguments`` and ``run``.
        description: the command's own ``--help`` text (default: ``help``).
    """

    name: str
    help: str
    module: str
    description: str | None = None

    def __post_init__(self) -> None:
        if not self.name or " " in self.name:
            raise ValueError(f"a command name is one word, got {self.name!r}")

    def load(self):
        """The command's module (imported now)."""
        return importlib.import_module(self.module)
