"""Bad robot files and arguments: non-finite numbers, broken bytes, huge files (issue 13)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
import torch

import nudge
from nudge.robot.description import parse_urdf
from nudge.robot.spheres import CollisionSphere, Payload, load_spheres

PANDA = Path(nudge.__file__).parent / "robot" / "assets" / "panda" / "panda.urdf"


def _sphere_file(tmp_path, entry: str, name: str = "s.yml") -> Path:
    path = tmp_path / name
    path.write_text(f"collision_spheres:\n  panda_link1:\n    - {{center: [0, 0, 0], radius: 0.05}}\n"
                    f"    - {entry}\n")
    return path


@pytest.mark.parametrize("entry, what", [
    ("{center: [0, 0, 0], radius: .inf}", "radius"),
    ("{center: [0, 0, 0], radius: .nan}", "radius"),
    ("{center: [.nan, 0, 0], radius: 0.1}", "center"),
    ("{center: [0, -.inf, 0], radius: 0.1}", "center"),
    ("{center: [0, 1e39, 0], radius: 0.1}", "center"),
    ("{center: [0, 0], radius: 0.1}", "center"),
])
def test_non_finite_sphere_entries_name_file_link_and_entry(tmp_path, entry, what):
    path = _sphere_file(tmp_path, entry)
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}.*panda_link1.*\[1\].*{what}"):
        load_spheres(path)
    with pytest.raises(ValueError, match=what):
        nudge.load_robot("panda", spheres=path)


def test_sphere_dataclasses_reject_non_finite_values():
    for bad in (dict(center=(0, 0, float("nan")), radius=0.1), dict(center=(0, 0, 0), radius=float("inf"))):
        with pytest.raises(ValueError, match="finite"):
            CollisionSphere("l", **bad)
    with pytest.raises(ValueError, match="offset"):
        Payload("panda_hand", offset=(0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="radius"):
        Payload("panda_hand", radius=float("inf"))


@pytest.mark.parametrize("content", [b"collision_spheres:\n  panda_link1:\x00\n", b"\xff\xfe\x00garbage",
                                     b"collision_spheres: [unclosed\n", b"- just\n- a list\n"])
def test_unreadable_sphere_files_name_the_file(tmp_path, content):
    path = tmp_path / "broken.yml"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_spheres(path)


def test_unknown_subset_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"wrist_only.*arm.*arm_hand"):
        nudge.load_robot("panda", spheres="wrist_only")
    with pytest.raises(ValueError, match=r"wrist_only.*arm"):
        nudge.load_robot("panda").with_spheres("wrist_only")
    with pytest.raises(FileNotFoundError):  # a path stays a path
        nudge.load_robot("panda", spheres="absent/spheres.yml")


def _panda_with(old: str, new: str, tmp_path: Path) -> Path:
    text = PANDA.read_text()
    assert old in text, old
    path = tmp_path / "bad.urdf"
    path.write_text(text.replace(old, new, 1))
    return path


def _joint_block(name: str) -> str:
    text = PANDA.read_text()
    start = text.index(f'<joint name="{name}"')
    return text[start:text.index("</joint>", start)]


@pytest.mark.parametrize("attr, value", [("xyz", "nan 0 0"), ("rpy", "inf 0 0"), ("xyz", "0 0"),
                                         ("rpy", "a b c")])
def test_urdf_origin_must_be_finite(tmp_path, attr, value):
    block = _joint_block("panda_joint2")
    old = re.search(rf'{attr}="[^"]*"', block.split("<origin", 1)[1]).group(0)
    path = _panda_with(block, block.replace(old, f'{attr}="{value}"', 1), tmp_path)
    with pytest.raises(ValueError, match=rf"panda_joint2.*origin.*{attr}"):
        parse_urdf(path)


@pytest.mark.parametrize("tag, attr, value", [("axis", "xyz", "0 nan 1"), ("limit", "lower", "nan"),
                                              ("limit", "upper", "inf"), ("limit", "velocity", "nan")])
def test_urdf_axis_and_limits_must_be_finite(tmp_path, tag, attr, value):
    block = _joint_block("panda_joint3")
    old = re.search(rf'<{tag}[^>]*{attr}="[^"]*"', block).group(0)
    new = re.sub(rf'{attr}="[^"]*"', f'{attr}="{value}"', old)
    path = _panda_with(block, block.replace(old, new, 1), tmp_path)
    with pytest.raises(ValueError, match=rf"panda_joint3.*{tag}.*{attr}"):
        parse_urdf(path)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "open"])
def test_locked_joint_values_must_be_finite_numbers(value):
    with pytest.raises(ValueError, match="panda_finger_joint1"):
        nudge.load_robot("panda", locked_joints={"panda_finger_joint1": value})


def _big_urdf(tmp_path: Path, comment_bytes: int) -> Path:
    text = PANDA.read_text()
    head = text.index(">", text.index("<robot")) + 1
    path = tmp_path / "big.urdf"
    with open(path, "w") as f:
        f.write(text[:head] + "<!-- ")
        chunk = "x" * 1_000_000
        for _ in range(comment_bytes // len(chunk)):
            f.write(chunk)
        f.write(" -->" + text[head:])
    return path


def test_a_huge_urdf_is_refused_at_once_and_the_cap_is_configurable(tmp_path):
    path = _big_urdf(tmp_path, 40_000_000)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"big\.urdf.*MB.*max_bytes"):
        parse_urdf(path)
    with pytest.raises(ValueError, match="max_bytes"):
        parse_urdf(path, max_bytes=1_000_000)
    assert time.perf_counter() - t0 < 1.0


def test_a_big_urdf_under_a_raised_cap_parses_in_linear_time(tmp_path):
    path = _big_urdf(tmp_path, 24_000_000)
    t0 = time.perf_counter()
    tree = parse_urdf(path, max_bytes=64_000_000)
    assert time.perf_counter() - t0 < 8.0  # quadratic parsing took about 5 s here at 24 MB
    ref = parse_urdf(PANDA)
    assert [j.name for j in tree.joints] == [j.name for j in ref.joints]
    assert (tree.T_parent_joint == ref.T_parent_joint).all()


def test_valid_robots_load_exactly_as_before():
    robot = nudge.load_robot("panda")
    q = torch.zeros(1, 7, dtype=torch.float64)
    assert robot.n_spheres == 61 and torch.isfinite(robot.sphere_centers(q)).all()
