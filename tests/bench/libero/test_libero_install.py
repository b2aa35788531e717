"""The libero extra: a missing install is a one-line error naming the pip command (runs in
every environment: without LIBERO for real, with it by hiding the module)."""

from __future__ import annotations

import sys

import pytest

from nudge.bench.libero import INSTALL_HINT, LiberoTask, task_index


def test_missing_extra_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "libero.libero", None)
    with pytest.raises(ImportError) as e:
        LiberoTask(0)
    msg = str(e.value)
    assert "\n" not in msg and INSTALL_HINT in msg and ".[libero]" in msg


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(ValueError) as e:
        task_index("pick_up_the_pizza")
    msg = str(e.value)
    assert "\n" not in msg and "pick_up_the_milk_and_place_it_in_the_basket" in msg
    with pytest.raises(ValueError):
        task_index(10)
    assert task_index(3) == 3 and task_index("pick_up_the_butter_and_place_it_in_the_basket") == 6


@pytest.mark.parametrize("argv", [["demo", "libero"], ["bench", "libero", "--quick"]])
def test_the_commands_say_what_to_install(monkeypatch, capsys, argv, tmp_path):
    """Without the extra, ``nudge demo libero`` and ``nudge bench libero`` end with one usage error line."""
    from nudge.cli import main

    monkeypatch.setitem(sys.modules, "libero.libero", None)
    monkeypatch.setitem(sys.modules, "libero", None)
    with pytest.raises(SystemExit) as e:
        main(argv + ["--out", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert ".[libero]" in err[-1] and err[-1].startswith(f"nudge {argv[0]}")
