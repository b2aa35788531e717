"""How a benchmark task exposes its ``nudge bench`` sub-commands, and the argument checks they share.

Each task has a torch-free module ``nudge.bench.<task>.cli`` with ``COMMANDS``, a tuple of
:class:`Command`. The ``nudge`` command lists them without importing them (so ``nudge
--help`` and ``nudge bench --help`` never import torch); only the command that runs, or
whose ``--help`` is asked for, imports its ``module``, which provides
``add_arguments(parser)`` (argparse only, no heavy imports) and ``run(args) -> int``
(imports what it needs). ``module`` names a module (``"nudge.cli.robots"``) or an object
in one (``"nudge.bench.sphere.cli:Bench"``, a class with those two static methods), so one
torch-free ``cli.py`` can hold all of a task's argument definitions. ``run`` raises
``ValueError`` / ``FileNotFoundError`` with a one-line message for bad arguments, printed
under the command's usage; the checks below raise such messages, naming the flag.
:func:`command_line` writes the command that reproduces a run, for its record.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["Command", "add_training_arguments", "check_count", "check_fraction", "check_seed", "check_writable",
           "command_line", "MAX_SEED"]

MAX_SEED = 2**63 - 1  # the largest seed every generator takes (torch.manual_seed, numpy, random)


@dataclass(frozen=True)
class Command:
    """One sub-command.

    Attributes:
        name: the word after ``nudge bench`` (``"libero"``, ``"libero-check"``).
        help: one line for the command list.
        module: dotted path of the module with ``add_arguments`` and ``run``, or
            ``"module:attribute"`` for an object in that module that has them.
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
        """The object with ``add_arguments`` and ``run`` (its module imported now)."""
        module, _, attribute = self.module.partition(":")
        loaded = importlib.import_module(module)
        return getattr(loaded, attribute) if attribute else loaded


def add_training_arguments(p: argparse.ArgumentParser, *, steps: int, batch: int, hidden: int, depth: int = 4,
                           lr: float | None = None, threads: int = 1) -> None:
    """The flags every task's ``*-train`` command shares, with the task's defaults: ``--steps``,
    ``--batch``, ``--hidden`` and ``--depth`` (the kit's denoiser), ``--lr`` (only where
    ``lr`` is given), ``--seed`` and ``--threads``."""
    p.add_argument("--steps", type=int, default=steps, help=f"optimizer steps (default {steps:,})")
    p.add_argument("--batch", type=int, default=batch, help=f"batch size (default {batch})")
    p.add_argument("--hidden", type=int, default=hidden, help=f"hidden width of the denoiser (default {hidden})")
    p.add_argument("--depth", type=int, default=depth, help=f"residual blocks of the denoiser (default {depth})")
    if lr is not None:
        p.add_argument("--lr", type=float, default=lr, help=f"peak learning rate (default {lr:g})")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--threads", type=int, default=threads, help=f"torch CPU threads (default {threads})")


def check_count(flag: str, value, minimum=1, maximum=None) -> None:
    """Raise ``ValueError`` naming ``flag`` unless ``minimum <= value`` (``<= maximum``) and finite.

    A bound on counts keeps a huge value (``--episodes 10**20``) a one-line error instead
    of an overflow deep inside torch.
    """
    ok = math.isfinite(value) and value >= minimum and (maximum is None or value <= maximum)
    if not ok:
        bound = f">= {_number(minimum)}" if maximum is None else f"in {_number(minimum)}..{_number(maximum)}"
        raise ValueError(f"{flag} must be {bound}, got {value!r}")


def _number(v) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def check_seed(flag: str, value: int) -> None:
    """Raise ``ValueError`` naming ``flag`` unless ``value`` is an int in ``0..MAX_SEED``
    (``--seed 10**20`` is an overflow inside torch otherwise, one that names no flag)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ValueError(f"{flag} must be an integer in 0..{MAX_SEED} (2**63 - 1), got {value!r}")


def check_fraction(flag: str, value: float) -> None:
    """Raise ``ValueError`` naming ``flag`` unless ``0 <= value <= 1``."""
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{flag} must be in [0, 1], got {value!r}")


def check_writable(flag: str, path, folder: bool = True) -> Path:
    """Make sure ``path`` can be written before a long run starts; returns it as a ``Path``.

    ``folder=True``: ``path`` is an output folder, made now if missing (as the run would);
    ``folder=False``: ``path`` is an output file, whose folder is made and checked. Raises
    ``ValueError`` naming ``flag`` and the reason (``/proc/nope``: "cannot write to ...").
    """
    path = Path(path)
    where = path if folder else path.parent
    if folder and path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path}: is a file, not a folder")
    if not folder and path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; give a file name")
    try:
        where.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=where, prefix=".write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write to {where} ({exc.strerror or exc})") from None
    return path


def command_line(args: argparse.Namespace, add_arguments: Callable[[argparse.ArgumentParser], None],
                 prog: str) -> str:
    """The command line that reproduces a run: ``prog`` and every option of ``args`` that
    differs from its default under ``add_arguments`` (the command's own definitions), in
    ``args``' order; a switch that is on is written as its flag alone.

    ``command_line(args, Bench.add_arguments, "nudge bench sphere")`` ->
    ``"nudge bench sphere --episodes 20 --quick"``.
    """
    p = argparse.ArgumentParser()
    add_arguments(p)
    default = vars(p.parse_args([]))
    parts = [prog]
    for k, v in vars(args).items():
        if k in default and v != default[k]:
            flag = "--" + k.replace("_", "-")
            parts.append(flag if v is True else f"{flag} {v}")
    return " ".join(parts)
