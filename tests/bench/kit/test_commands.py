"""`bench.kit.commands.command_line`: the command that reproduces a run, for its record."""

import argparse

from nudge.bench.kit.commands import command_line
from nudge.bench.sphere.cli import Bench


def test_command_line_lists_only_what_differs_from_the_defaults():
    p = argparse.ArgumentParser()
    Bench.add_arguments(p)
    assert command_line(p.parse_args([]), Bench.add_arguments, "nudge bench sphere") == "nudge bench sphere"
    args = p.parse_args(["--quick", "--out", "o/x", "--seed", "3", "--no-figures"])
    assert command_line(args, Bench.add_arguments, "nudge bench sphere") == \
        "nudge bench sphere --out o/x --seed 3 --quick --no-figures"
    args.extra = "not a flag of the command"  # attributes the command does not define are left out
    assert command_line(args, Bench.add_arguments, "prog") == "prog --out o/x --seed 3 --quick --no-figures"
