"""How a command module is wired into the `nudge` parser (shared by the command groups)."""

from __future__ import annotations

import argparse

__all__ = ["add_command"]


def add_command(sub, name: str, help: str, module, description: str | None = None) -> argparse.ArgumentParser:
    """A sub-command of ``sub`` whose ``module`` provides ``add_arguments(parser)`` and ``run(args)``.

    The parser is stored in the parsed arguments (``command_parser``), so errors found after
    parsing (an unknown flag, a value that ``run`` rejects) are reported with this command's
    usage rather than the top-level one.
    """
    p = sub.add_parser(name, help=help, description=description or help[:1].upper() + help[1:] + ".")
    module.add_arguments(p)
    p.set_defaults(func=module.run, command_parser=p)
    return p
