"""The README quick start and the examples run as written."""

from __future__ import annotations

import re
import runpy
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_readme_quick_start_runs_and_lowers_the_cost():
    text = (REPO / "README.md").read_text()
    block = re.search(r"## Quick start\n\n```python\n(.*?)```", text, re.S).group(1)
    assert len(block.strip().splitlines()) <= 12
    env: dict = {}
    exec(compile(block, "README quick start", "exec"), env)
    info = env["info"]
    after = env["guide"].evaluate(env["A0_tilde"], env["q_t"]).cost
    assert float(info.cost_before) > 0 and float(after) < float(info.cost_before)
    assert env["A0_tilde"].shape == (1, 16, 7)


def test_quickstart_example(tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "q.png"
    monkeypatch.setattr(sys, "argv", ["quickstart.py", "--out", str(out)])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(REPO / "examples" / "quickstart.py"), run_name="__main__")
    assert exc.value.code == 0
    assert out.stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "after gradient" in text and " 0 / 16" in text


def test_custom_sampler_example(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["custom_sampler.py"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(REPO / "examples" / "custom_sampler.py"), run_name="__main__")
    assert exc.value.code == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith(("ddim", "flow"))]
    contact = {(r[0], r[1]): int(r[2]) for r in rows}
    assert contact[("ddim", "off")] == 8 and contact[("flow", "off")] == 8
    assert contact[("ddim", "NUDGE")] == 0 and contact[("flow", "NUDGE")] == 0


def test_pretrained_policy_example(monkeypatch, capsys):
    pytest.importorskip("safetensors")
    monkeypatch.setattr(sys, "argv", ["pretrained_policy.py"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(REPO / "examples" / "pretrained_policy.py"), run_name="__main__")
    assert exc.value.code == 0
    rows = {line.split()[0]: line.split() for line in capsys.readouterr().out.splitlines()[2:]}
    assert int(rows["unguided"][1]) > 0 and rows["NUDGE"][1] == "0"


def test_live_esdf_example(monkeypatch, capsys):
    pytest.importorskip("safetensors")
    pytest.importorskip("zmq")
    monkeypatch.setattr(sys, "argv", ["live_esdf.py"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(REPO / "examples" / "live_esdf.py"), run_name="__main__")
    assert exc.value.code == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: int(line.split("/")[0].split()[-1]) for line in out.splitlines()
            if "chunks touch the box" in line}
    assert rows["unguided"] > 0 and rows["NUDGE,"] == 0
    assert "stale ESDF" in out and "equals the unguided chunk: True" in out


def _run_example(name: str, monkeypatch, capsys) -> str:
    monkeypatch.setattr(sys, "argv", [name])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(REPO / "examples" / name), run_name="__main__")
    out = capsys.readouterr().out
    assert exc.value.code == 0, out
    return out


def test_custom_primitive_example(monkeypatch, capsys):
    out = _run_example("custom_primitive.py", monkeypatch, capsys)
    assert "FAILED" not in out and out.rstrip().endswith("all checks passed")
    assert out.count("[ok]") == 12
    # The user's torus batches in a Union like a built-in: one K-stacked pass for both tori.
    from nudge.world import Box, Union
    from nudge.world.batched import Batch

    Torus = runpy.run_path(str(REPO / "examples" / "custom_primitive.py"))["Torus"]
    union = Union([Torus((0, 0, 0), 0.1, 0.02), Box((1, 0, 0), (0.1,) * 3), Torus((0, 1, 0), 0.1, 0.02)])
    batches = {id(s): s for s, _, _ in union._entries if isinstance(s, Batch)}
    assert [(b.kind.__name__, b.k) for b in batches.values()] == [("Torus", 2)]


def test_custom_decoder_example(monkeypatch, capsys):
    out = _run_example("custom_decoder.py", monkeypatch, capsys)
    assert "FAILED" not in out and out.rstrip().endswith("all checks passed")
    assert out.count("[ok]") == 5 and "ValueError: Forgetful must set native_dim" in out
