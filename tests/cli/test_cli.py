"""The `nudge` command line: every error is one line under the sub-command's usage, every
option has help, and the package has no import cycle."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from nudge.cli import build_parser, main


def _parsers(parser: argparse.ArgumentParser, prog: str = "nudge"):
    """``(prog, parser)`` for the parser and every sub-command below it."""
    yield prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{prog} {name}")


def test_every_option_has_help_and_no_markup():
    seen = set()
    for prog, parser in _parsers(build_parser(load_all=True)):
        seen.add(prog)
        texts = [parser.description or "", parser.format_help()]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            assert action.help, f"{prog}: {action.option_strings or action.dest} has no help"
            texts.append(action.help)
        for text in texts:
            assert "``" not in text and ":func:" not in text, f"{prog}: reStructuredText in help: {text!r}"
    assert {"nudge spherize", "nudge serve-esdf", "nudge robots", "nudge demo", "nudge bench sphere",
            "nudge bench sphere-demos", "nudge bench sphere-train", "nudge demo sphere", "nudge demo libero",
            "nudge bench libero", "nudge bench libero-check", "nudge bench libero-fidelity", "nudge bench libero-video",
            "nudge view", "nudge bench libero-trace", "nudge bench libero-recovery"} <= seen


@pytest.mark.parametrize("argv, prog, says", [
    (["demo", "--bogus"], "nudge demo sphere", "unrecognized arguments: --bogus"),
    (["demo", "--episodes", "0"], "nudge demo sphere", "--episodes must be in 1..10000, got 0"),
    (["demo", "--episodes", "x"], "nudge demo sphere", "invalid int value"),
    (["demo", "--rho", "nan"], "nudge demo sphere", "--rho must be"),
    (["bench", "sphere", "--robot", "ur5e"], "nudge bench sphere", "Panda-only: use --robot panda"),
    (["bench", "sphere", "--episodes", "0"], "nudge bench sphere", "--episodes must be in 1..100000"),
    (["bench", "sphere", "--quick", "--episodes", "3"], "nudge bench sphere", "give either --quick"),
    (["bench", "sphere", "--policy", "/nonexistent/p.safetensors"], "nudge bench sphere", "no policy checkpoint"),
    (["bench", "sphere-demos", "--n", "0"], "nudge bench sphere-demos", "--n must be in 1..10000000"),
    (["bench", "sphere-train", "--noise-frac", "2"], "nudge bench sphere-train", "--noise-frac must be in [0, 1]"),
    (["bench", "sphere-train", "--demos", "/nonexistent/d.npz"], "nudge bench sphere-train", "sphere-demos --out"),
    (["bench", "sphere-train", "--bogus"], "nudge bench sphere-train", "unrecognized arguments"),
    (["spherize"], "nudge spherize", "give exactly one of MESH or --urdf"),
    (["spherize", "/nonexistent/part.stl"], "nudge spherize", "not found"),
    (["spherize", "--urdf", "r.urdf", "--link", "a"], "nudge spherize", "apply to MESH only"),
    (["serve-esdf", "--robot", "kuka"], "nudge serve-esdf", "kuka"),
    (["view", "/nonexistent/t.npz"], "nudge view", "/nonexistent/t.npz: no such trace file"),
    (["view", "demo", "--port", "0"], "nudge view", "--port must be in 1..65535, got 0"),
    (["view", "demo", "--set", "chunk step"], "nudge view", "expected NAME=NUMBER"),
    (["view", "t.npz", "--save", "x.npz"], "nudge view", "--save writes the trace of 'demo'"),
    (["bench", "libero-trace", "--init", "3", "--condition", "moving", "--method", "omniguide"],
     "nudge bench libero-trace", "no episode of method 'omniguide', init 3, condition 'moving'"),
    (["bench", "libero-trace", "--record", "/nonexistent"], "nudge bench libero-trace", "no /nonexistent/episodes"),
    (["bench", "libero-trace", "--max-distance", "1"], "nudge bench libero-trace", "--max-distance must be in"),
])
def test_errors_are_one_line_under_the_subcommand_usage(argv, prog, says, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"usage: {prog} "), err
    assert lines[-1].startswith(f"{prog}: error: ") and says in lines[-1], err
    assert sum(line.startswith(prog + ":") for line in lines) == 1 and "Traceback" not in err


def test_module_entry_point_and_no_import_cycle():
    out = subprocess.run([sys.executable, "-m", "nudge.cli", "demo", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert out.startswith("usage: nudge demo")
    check = ("import sys, nudge.bench.sphere.run, nudge.bench.sphere.demo, nudge.bench.kit.speed; "
             "assert not [m for m in sys.modules if m.startswith('nudge.cli')], 'the benchmarks import the CLI'")
    subprocess.run([sys.executable, "-c", check], check=True)


@pytest.mark.parametrize("argv, says", [
    (["bench", "sphere-demos", "--n", "2", "--out", "{tmp}/file/x.npz"], "File exists"),
    (["bench", "sphere", "--quick", "--policy", "{tmp}/file", "--out", "{tmp}/o"], "is not a sphere-policy checkpoint"),
    (["bench", "sphere-train", "--steps", "1", "--demos", "{tmp}/file", "--out", "{tmp}/p.safetensors"],
     "is not a sphere-demos file"),
])
def test_bad_files_are_one_line_errors_not_tracebacks(argv, says, tmp_path, capsys):
    (tmp_path / "file").write_text("not a checkpoint, not an npz, not a folder\n")
    with pytest.raises(SystemExit) as exc:
        main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(f"nudge {argv[0]} {argv[1]}: error:")
