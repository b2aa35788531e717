"""What a newcomer meets first: help without torch, each demo's own flags, one-line errors
for the inputs that used to give tracebacks, no pybullet noise, a README front page whose
docs links resolve."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nudge.cli import main

REPO = Path(__file__).resolve().parents[2]


def _in_fresh_python(argv: list[str]) -> dict:
    """Run ``nudge.cli.main(argv)`` in a new interpreter; its exit code, output and whether torch got imported."""
    code = ("import json, sys, io, contextlib\n"
            "from nudge.cli import main\n"
            "out, err = io.StringIO(), io.StringIO()\n"
            "with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):\n"
            "    try:\n"
            "        rc = main(sys.argv[1:])\n"
            "    except SystemExit as e:\n"
            "        rc = e.code\n"
            "print(json.dumps({'rc': rc, 'out': out.getvalue(), 'err': err.getvalue(),\n"
            "                  'torch': 'torch' in sys.modules, 'imported': sorted(m for m in sys.modules if m.startswith('nudge.'))}))\n")
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, check=True)
    res = json.loads(done.stdout.strip().splitlines()[-1])
    res["seconds"] = time.perf_counter() - t0
    return res


@pytest.mark.parametrize("argv, rc", [
    (["--help"], 0), (["bench", "--help"], 0), (["demo", "--help"], 0), (["demo", "libero", "--help"], 0),
    (["bench", "sphere", "--help"], 0), (["bench", "libero-check", "--help"], 0),
    (["--bogus"], 2), (["bench", "sphere", "--bogus"], 2), (["demo", "--bogus"], 2), (["demo", "--episodes", "0"], 2),
    (["bench", "libero", "--inits", "3-1"], 2), (["view", "--help"], 0), (["view", "/nonexistent/t.npz"], 2),
    (["bench", "libero-trace", "--method", "omniguide", "--condition", "moving"], 2),
    (["spherize", "--help"], 0), (["spherize", "--bogus"], 2), (["serve-esdf", "--help"], 0), (["robots", "--help"], 0),
    (["bench", "libero", "--workers", "0"], 2),
    (["bench", "libero-recovery", "--displacements", "0.5"], 2), (["bench", "libero-demos", "--dart", "-1"], 2),
])
def test_help_and_argument_errors_never_import_torch(argv, rc):
    res = _in_fresh_python(argv)
    assert res["rc"] == rc, res
    assert not res["torch"], f"nudge {' '.join(argv)} imported torch"
    assert "Traceback" not in res["err"]


def test_only_the_chosen_command_is_imported():
    res = _in_fresh_python(["bench", "sphere", "--help"])
    assert "nudge.bench.sphere.cli" in res["imported"]
    assert not [m for m in res["imported"] if m.startswith(("nudge.cli.spherize", "nudge.cli.serve_esdf",
                                                            "nudge.bench.sphere.run", "nudge.bench.libero.run"))]


def test_bench_help_lists_every_task_command_and_demo_each_demo():
    out = _in_fresh_python(["bench", "--help"])["out"]
    for name in ("sphere", "sphere-demos", "sphere-train", "libero", "libero-demos", "libero-train", "libero-check",
                 "libero-fidelity", "libero-video", "libero-recovery"):
        assert re.search(rf"^\s+{name}\s", out, re.M), f"nudge bench --help does not list {name}"
    top = _in_fresh_python(["--help"])["out"]
    assert "sphere-manifold experiment" not in top and "LIBERO" in top


def test_libero_help_lists_every_registered_method_with_its_description():
    """The help reads the registry (one entry adds a method; no second list to keep equal)."""
    from nudge.bench.libero.methods import METHODS

    out = re.sub(r"\s+", "", _in_fresh_python(["bench", "libero", "--help"])["out"])  # argparse wraps at hyphens
    for m in METHODS.values():
        assert re.sub(r"\s+", "", f"{m.name}: {m.description}") in out, m.name


def test_the_help_says_which_init_states_are_test_ones():
    out = _in_fresh_python(["bench", "libero", "--help"])["out"].replace("\n", " ")
    out = re.sub(r"\s+", " ", out)
    assert "0-9 are the test episodes" in out and "10-49" in out and "any of 0..49 is accepted" in out


def test_serve_esdf_help_shows_defaults_and_that_it_binds_every_interface():
    out = re.sub(r"\s+", " ", _in_fresh_python(["serve-esdf", "--help"])["out"])
    assert "every network interface" in out and "127.0.0.1" in out
    assert "(default tcp://*:5555" in out and "(default 0.02)" in out and "(default 16)" in out


def _error_line(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def test_a_file_trimesh_cannot_read_is_named_with_the_formats(capsys):
    line = _error_line(["spherize", str(REPO / "README.md")], capsys)
    assert line.startswith("nudge spherize: error: cannot read ") and "README.md" in line
    assert "formats trimesh reads:" in line and "stl" in line and "obj" in line


def test_a_huge_episode_count_is_a_bounded_error(capsys):
    line = _error_line(["demo", "--episodes", "100000000000000000000"], capsys)
    assert line == "nudge demo sphere: error: --episodes must be in 1..10000, got 100000000000000000000"
    line = _error_line(["bench", "sphere", "--episodes", "100000000000000000000"], capsys)
    assert "--episodes must be in 1..100000" in line


@pytest.mark.parametrize("argv", [["demo", "--out", "/proc/nope"], ["demo", "libero", "--out", "/proc/nope"],
                                  ["bench", "sphere", "--out", "/proc/nope/x"]])
def test_an_unwritable_output_folder_fails_before_anything_runs(argv, capsys):
    t0 = time.perf_counter()
    line = _error_line(argv, capsys)
    assert "--out /proc/nope" in line and "cannot write to" in line
    assert time.perf_counter() - t0 < 5  # the check, not the demo (which takes many seconds)


def test_an_output_path_that_is_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert "is a file, not a folder" in _error_line(["demo", "--out", str(tmp_path / "f")], capsys)


@pytest.mark.parametrize("inits, says", [
    ("3-1", "3-1 is a reversed range: write 1-3"),
    ("0-60", "60 is not one of the init states 0..49"),
    ("a", "'a' in 'a' is not a non-negative integer or a range a-b"),
    (",", "give at least one of the init states 0..49"),
])
def test_init_ranges_say_what_is_wrong(inits, says, capsys):
    line = _error_line(["bench", "libero", "--inits", inits], capsys)
    assert line.startswith("nudge bench libero: error: --inits") and says in line


def test_each_demo_takes_only_its_own_flags(capsys):
    assert "unrecognized arguments: --task" in _error_line(["demo", "--task", "3"], capsys)
    assert "unrecognized arguments: --episodes" in _error_line(["demo", "libero", "--episodes", "3"], capsys)


def test_sphere_demo_follows_the_committed_benchmark():
    from nudge.bench.sphere.demo import DEMO_KAPPA, DEMO_RHO

    rec = json.loads((REPO / "benchmarks" / "results" / "sphere.json").read_text())
    assert DEMO_RHO == rec["rho_selection"]["chosen"] and DEMO_KAPPA == rec["kappa"]
    assert rec["n_calibration"] == 200 and rec["kappa_meta"]["episodes"] == 200


def test_pybullet_prints_nothing():
    pytest.importorskip("pybullet")
    code = "from nudge.bench.sphere.contact import BoxContactChecker; BoxContactChecker(); print('ready')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout == "ready\n" and done.stderr == ""


def test_a_short_demo_prints_no_pybullet_noise():
    pytest.importorskip("pybullet")
    done = subprocess.run([sys.executable, "-m", "nudge.cli", "demo", "--episodes", "2", "--no-figures"],
                          capture_output=True, text=True, check=True)
    for text in (done.stdout, done.stderr):
        assert "argv[0]" not in text and "pybullet build time" not in text
    assert "| Vanilla |" in done.stdout and "| NUDGE rho=0.3 |" in done.stdout


def test_the_readme_is_a_front_page_whose_links_resolve():
    readme = REPO / "README.md"
    assert readme.stat().st_size < 20_000
    text = readme.read_text()
    links = re.findall(r"\]\(((?:docs|benchmarks|src|examples)/[^)#\s]+)(?:#[^)]*)?\)", text)
    assert links, "the README links no docs page"
    # docs/testing.md (running and selecting the tests) is written on the tests' own branch
    missing = [link for link in links if not (REPO / link).exists() and link != "docs/testing.md"]
    assert not missing, f"README links to missing files: {missing}"
    for page in sorted((REPO / "docs").glob("*.md")):  # the pages it links link on
        for link in re.findall(r"\]\(([\w./-]+\.md)(?:#[^)]*)?\)", page.read_text()):
            if not link.startswith("http"):
                assert (page.parent / link).exists() or (page.name == "install.md" and link == "testing.md"), \
                    f"{page.name} links to missing {link}"


def test_the_readme_headline_rows_are_the_committed_results():
    results = "\n".join(p.read_text() for p in (REPO / "benchmarks" / "results").rglob("*.md"))
    rows = [line for line in (REPO / "README.md").read_text().splitlines()
            if line.startswith("| ") and not line.startswith(("| Method |", "|---"))]
    assert len(rows) >= 10
    for row in rows:
        assert row in results, f"README row not in benchmarks/results: {row}"


def test_docs_cli_lists_every_command():
    from nudge.cli import build_parser

    text = (REPO / "docs" / "cli.md").read_text()

    def names(parser, prog):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield f"{prog} {name}", sub
                    yield from names(sub, f"{prog} {name}")

    progs = [p for p, sub in names(build_parser(load_all=True), "nudge") if p not in ("nudge demo", "nudge bench")]
    assert progs and all(f"`{p}`" in text for p in progs), [p for p in progs if f"`{p}`" not in text]
