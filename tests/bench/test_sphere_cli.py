"""`nudge bench sphere --quick` and `nudge demo`: files, fields, and reproducibility."""

import json

import pytest

from nudge.bench.kit.commands import MAX_SEED, check_seed
from nudge.cli import main

pytest.importorskip("pybullet")
pytest.importorskip("matplotlib")

METHODS = ["Vanilla", "Post-Projection", "OmniGuide-style", "RAIL-style", "RAIL-style, relative margin",
           "NUDGE rho=0.01", "NUDGE rho=0.04", "NUDGE rho=0.07"]


@pytest.mark.slow  # the quick benchmark twice; test_demo_prints_a_table_and_writes_figures is the fast path
def test_quick_benchmark_writes_everything_and_reproduces(tmp_path, capsys):
    assert main(["bench", "sphere", "--quick", "--out", str(tmp_path / "a")]) == 0
    rec = json.loads((tmp_path / "a" / "sphere.json").read_text())
    names = list(rec["methods"])
    assert names[:8] == METHODS and names[8] == f"NUDGE rho={rec['rho_selection']['chosen']:g} (chosen on calibration)"
    gn = rec["gauss_newton_selection"]
    assert len(gn["candidates"]) == 5 and set(gn["chosen"]) == {"gain", "iters", "rho"}
    assert names[9].startswith("NUDGE GN (gain ") and names[10] == names[9] + " + verifier" and len(names) == 11
    assert rec["velocity_limit"]["control_period_s"] == 0.1
    assert rec["velocity_limit"]["max_joint_step_rad"] == pytest.approx([0.2175] * 4 + [0.261] * 3)
    assert rec["methods"][names[10]]["summary"]["coll_ep"] == 0.0
    assert set(rec["rho_selection"]["success_by_rho"]) == {"0.005", "0.01", "0.02", "0.04", "0.07", "0.1", "0.15",
                                                          "0.2", "0.3", "0.5"}
    assert rec["seeds"] == {"episodes": 1, "calibration": 2, "noise": 0} and rec["kappa"] > 0
    for m in rec["methods"].values():
        assert set(m["summary"]) == {"success", "reach", "coll_ep", "coll_rate", "on_sphere", "sphere_err_cm"}
        assert len(m["per_episode"]["success"]) == rec["n_episodes"] == 8
    assert rec["methods"]["RAIL-style"]["summary"]["coll_ep"] == 0.0
    for name in ("sphere_paths.png", "sphere_metrics.png", "sphere_denoising.png"):
        assert (tmp_path / "a" / name).stat().st_size > 10_000
    md = (tmp_path / "a" / "sphere.md").read_text()
    assert "`nudge bench sphere --out " in md and "--quick" in md and "| NUDGE rho=0.07 |" in md
    assert main(["bench", "sphere", "--quick", "--no-figures", "--out", str(tmp_path / "b")]) == 0
    again = json.loads((tmp_path / "b" / "sphere.json").read_text())
    assert {k: v["summary"] for k, v in again["methods"].items()} == {k: v["summary"] for k, v in rec["methods"].items()}
    out = capsys.readouterr().out
    assert "| Vanilla |" in out and "smoke test of the pipeline, not a result" in out  # quick mode says what it is


def test_demo_prints_a_table_and_writes_figures(tmp_path, capsys):
    assert main(["demo", "--episodes", "4", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "(episodes, table and figures, after loading)" in captured.err
    assert "| Vanilla |" in out and "| NUDGE rho=0.3 |" in out
    assert (tmp_path / "demo_paths.png").stat().st_size > 10_000
    assert (tmp_path / "demo_denoising.png").stat().st_size > 10_000


def test_demo_without_figures_says_so_and_writes_none(tmp_path, capsys):
    assert main(["demo", "--episodes", "2", "--no-figures", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "| Vanilla |" in captured.out and "(episodes and table, after loading)" in captured.err
    assert "figures" not in captured.err.splitlines()[-1] and not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize("command", ["sphere", "sphere-demos", "sphere-train"])
@pytest.mark.parametrize("seed", ["100000000000000000000", str(2**63), "-1"])
def test_a_seed_out_of_range_is_an_error_naming_the_flag(command, seed, tmp_path, capsys):
    out = tmp_path / ("o" if command == "sphere" else "o.npz")
    with pytest.raises(SystemExit) as exc:
        main(["bench", command, "--seed", seed, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "Overflow" not in err
    assert err.strip().splitlines()[-1].endswith(f"error: --seed must be an integer in 0..{MAX_SEED} (2**63 - 1), got {seed}")
    assert not out.exists()  # refused before anything was written


def test_check_seed_takes_exactly_0_to_2_63_minus_1():
    for ok in (0, 1, MAX_SEED):
        check_seed("--seed", ok)
    for bad in (-1, MAX_SEED + 1, True, 1.0, "3"):
        with pytest.raises(ValueError, match="--noise-seed must be an integer in 0.."):
            check_seed("--noise-seed", bad)
