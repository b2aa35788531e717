"""``nudge serve-esdf``: its flags parse, and every bad argument is one ValueError line that
names the flag and says what to give (never a traceback, never a bound socket)."""

from __future__ import annotations

import argparse
import socket

import pytest

from nudge.cli import serve_esdf


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nudge serve-esdf")
    serve_esdf.add_arguments(p)
    return p


def test_arguments_parse():
    p = parser()
    a = p.parse_args(["--frames", "tcp://127.0.0.1:7000", "--voxel-size", "0.05", "--extent", "1", "1", "1"])
    assert a.voxel_size == 0.05 and a.extent == [1.0, 1.0, 1.0] and a.snapshots == "tcp://*:5556"
    assert a.nonfinite == "drop" and p.parse_args(["--nonfinite", "raise"]).nonfinite == "raise"
    serve_esdf.check_arguments(p.parse_args([]))  # the defaults are good


def test_every_option_has_help_without_markup():
    for action in parser()._actions:
        assert action.help and "``" not in action.help, action.option_strings


@pytest.mark.parametrize("argv, says", [
    (["--robot", "kuka"], "--robot kuka: unknown robot; built-in robots: panda, ur5e (or give a URDF path)"),
    (["--robot", "missing/arm.urdf"], "--robot missing/arm.urdf: no such URDF file"),
    (["--origin", "0", "nan", "0"], "--origin 0.0 nan 0.0: give 3 finite numbers"),
    (["--extent", "1", "0", "1"], "--extent 1.0 0.0 1.0: give 3 finite lengths > 0"),
    (["--extent", "1", "inf", "1"], "--extent 1.0 inf 1.0: give 3 finite lengths > 0"),
    (["--voxel-size", "0"], "--voxel-size 0.0: give a finite voxel edge >= 1e-05 m"),
    (["--voxel-size", "nan"], "--voxel-size nan: give a finite voxel edge"),
    (["--voxel-size", "0.0001"], "--extent / --voxel-size: grid of shape"),
    (["--band", "-0.1"], "--band -0.1: give a finite number > 0"),
    (["--max-age", "inf"], "--max-age inf: give a finite number > 0"),
    (["--max-future", "-1"], "--max-future -1.0: give a finite number >= 0"),
    (["--min-depth", "-1"], "--min-depth -1.0: give a finite number >= 0"),
    (["--max-depth", "0.05"], "--max-depth 0.05: give a finite number > 0.1"),
    (["--depth-scale", "0"], "--depth-scale 0.0: give a finite number > 0"),
    (["--threads", "0"], "--threads 0: give at least 1"),
    (["--frames", "tcp://*:99999"], "--frames 'tcp://*:99999': give a ZMQ address such as tcp://*:5555"),
    (["--frames", "tcp://*"], "--frames 'tcp://*': give a ZMQ address"),
    (["--snapshots", "udp://*:5556"], "--snapshots 'udp://*:5556': give a ZMQ address"),
    (["--frames", "tcp://*:5556"], "--frames and --snapshots are both 'tcp://*:5556': give two different"),
])
def test_bad_arguments_are_one_line_saying_what_to_do(argv, says):
    with pytest.raises(ValueError) as err:
        serve_esdf.run(parser().parse_args(argv))
    message = str(err.value)
    assert message.startswith(says) and "\n" not in message


def test_a_port_in_use_is_one_line():
    pytest.importorskip("zmq")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        args = parser().parse_args(["--frames", f"tcp://127.0.0.1:{port}", "--snapshots", "tcp://127.0.0.1:*",
                                    "--extent", "0.2", "0.2", "0.2"])
        with pytest.raises(ValueError, match=r"^--frames .* cannot bind .*give free ports") as err:
            serve_esdf.run(args)
    assert "\n" not in str(err.value)


def test_main_prints_the_error_under_the_command_usage(capsys):
    from nudge.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["serve-esdf", "--robot", "kuka"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "usage: nudge serve-esdf" in err and "--robot kuka: unknown robot" in err and "Traceback" not in err


def test_nan_origin_on_the_command_line_is_one_error_line():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "nudge.cli", "serve-esdf", "--origin", "nan", "0", "0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    last = out.stderr.strip().splitlines()[-1]
    assert "--origin nan 0.0 0.0: give 3 finite numbers" in last and "Traceback" not in out.stderr


@pytest.mark.parametrize("argv, says", [
    (["--max-cameras", "0"], "--max-cameras 0: give at least 1"),
    (["--max-queued", "0"], "--max-queued 0: give at least 1"),
    (["--max-message-mb", "nan"], "--max-message-mb nan: give a size in MiB"),
])
def test_load_caps_are_checked(argv, says):
    with pytest.raises(ValueError, match=says.replace("(", r"\(")):
        serve_esdf.run(parser().parse_args(argv))
