"""cuRobo-format sphere files, payloads and named subsets."""

from __future__ import annotations

import pytest
import torch
import yaml

import nudge
from nudge.robot.spheres import Payload, CollisionSphere, load_spheres, parse_spheres, save_spheres
from tests._reference import ASSETS, ReferenceRobot, needs_reference, read_spheres, reference_file
from tests.conftest import random_q


@needs_reference("curobo_franka", "franka.yml")
def test_curobo_robot_config_loads_as_is(gen):
    """cuRobo's franka.yml (robot_cfg/kinematics/collision_spheres) read as the file says."""
    franka = reference_file("curobo_franka", "franka.yml")
    links, centres, radii = read_spheres(franka)
    assert len(links) == 61
    spheres = load_spheres(franka)
    assert [s.link for s in spheres] == links
    torch.testing.assert_close(torch.tensor([s.center for s in spheres], dtype=torch.float64), centres, rtol=0, atol=0)
    torch.testing.assert_close(torch.tensor([s.radius for s in spheres], dtype=torch.float64), radii, rtol=0, atol=0)
    robot = nudge.load_robot("panda", spheres=franka)
    assert robot.n_spheres == 61 and robot.sphere_links == links
    # Placed on the arm: against the reference chain carrying the same file's spheres.
    ref = ReferenceRobot(ASSETS / "panda" / "panda.urdf", franka, {"panda_finger_joint1": 0.04})
    q = random_q(robot, 16, gen)
    torch.testing.assert_close(robot.sphere_centers(q), ref.sphere_centers(q), rtol=0, atol=1e-12)


def test_save_load_roundtrip_and_layouts(tmp_path):
    spheres = [CollisionSphere("panda_link1", (0.0, -0.08, 0.0), 0.06), CollisionSphere("panda_link1", (0.0, 0.0, -0.1), 0.06),
               CollisionSphere("panda_hand", (0.0, 0.02, 0.04), 0.03)]
    path = tmp_path / "s.yml"
    save_spheres(path, spheres, header="made in a test\nsecond line")
    assert path.read_text().startswith("# made in a test\n# second line\ncollision_spheres:")
    assert load_spheres(path) == spheres
    bare = {"panda_link1": [{"center": [0, 0, 0], "radius": 0.05}, {"center": [0, 0, 0], "radius": -1.0}]}
    assert parse_spheres(bare) == [CollisionSphere("panda_link1", (0.0, 0.0, 0.0), 0.05)]  # negative = unused slot


def test_malformed_sphere_files_raise(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("collision_spheres:\n  panda_link1:\n    - {centre: [0, 0, 0], radius: 0.05}\n")
    with pytest.raises(ValueError, match=r"panda_link1.*center"):
        load_spheres(bad)
    with pytest.raises(ValueError, match="radius must be > 0"):
        CollisionSphere("a", (0, 0, 0), 0.0)
    with pytest.raises(FileNotFoundError):
        load_spheres(tmp_path / "absent.yml")


@pytest.mark.parametrize("entry, match", [
    ("{center: [0, 0, 0], radius: true}", r"\['panda_link1'\]\[1\]: radius must be a number \(metres\), got True"),
    ("{center: [0, 0, 0], radius: '0.05'}", r"\['panda_link1'\]\[1\]: radius must be a number \(metres\), got '0.05'"),
    ("{center: [0, false, 0], radius: 0.05}", r"\['panda_link1'\]\[1\]: center entries must be numbers \(metres\), got False"),
    ("{center: '123', radius: 0.05}", r"\['panda_link1'\]\[1\]: center entries must be numbers \(metres\), got '1'"),
])
def test_booleans_and_strings_are_not_numbers(tmp_path, entry, match):
    """``radius: true`` was read as 1 m and ``center: '123'`` as (1, 2, 3): refused, naming the
    file, the link and the entry, as scene files do."""
    f = tmp_path / "s.yml"
    f.write_text(f"collision_spheres:\n  panda_link1:\n    - {{center: [0, 0, 0], radius: 0.05}}\n    - {entry}\n")
    with pytest.raises(ValueError, match=r"s\.yml: collision_spheres" + match):
        load_spheres(f)


def test_sphere_files_are_read_strictly(tmp_path):
    """Sphere files come from elsewhere (cuRobo configs, other projects): an alias bomb, a key
    given twice or a huge file is a ValueError naming the file, at once (was: yaml.safe_load
    expanded the aliases and kept the last of two keys)."""
    import time

    bomb = tmp_path / "bomb.yml"
    lines = ["a0: &a0 [{center: [0, 0, 0], radius: 0.05}]"]
    lines += [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]"
              for i in range(1, 12)]
    bomb.write_text("\n".join(lines + ["collision_spheres: {panda_link1: *a11}"]) + "\n")
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"bomb\.yml.*anchors and aliases"):
        load_spheres(bomb)
    assert time.perf_counter() - t0 < 2.0
    twice = tmp_path / "twice.yml"
    twice.write_text("collision_spheres:\n  panda_link1:\n    - {center: [0, 0, 0], radius: 0.05, radius: 0.5}\n")
    with pytest.raises(ValueError, match=r"twice\.yml.*'radius' is given twice"):
        load_spheres(twice)
    huge = tmp_path / "huge.yml"
    with open(huge, "wb") as f:
        f.truncate(nudge.robot.spheres.MAX_SPHERE_FILE_BYTES + 1)
    with pytest.raises(ValueError, match=r"huge\.yml.*over the"):
        load_spheres(huge)


def test_payload_attaches_at_an_offset():
    robot = nudge.load_robot("panda")
    held = robot.with_payload(Payload(link="panda_hand", offset=(0.0, 0.0, 0.1034), radius=0.07))
    assert held.n_spheres == robot.n_spheres + 1
    q = robot.lower_limits.clamp(-1, 1)
    centre = held.sphere_centers(q)[-1]
    tcp = robot.ee_pose(q)[:3, 3]
    assert float((centre - tcp).norm()) < 1e-9  # the TCP is 0.1034 m along the hand's z
    with pytest.raises(ValueError, match="payload link"):
        robot.with_payload(Payload(link="gripper", radius=0.05))


@pytest.mark.parametrize("name", nudge.builtin_robots())
def test_named_subsets(name, gen):
    """Subsets are the links subsets.yml lists, carrying exactly those links' spheres."""
    robot = nudge.load_robot(name)
    cfg = yaml.safe_load((ASSETS / name / "robot.yml").read_text())
    listed = yaml.safe_load((ASSETS / name / cfg["subsets"]).read_text())["subsets"]
    assert robot.subsets, f"{name} defines no sphere subsets"
    assert {k: list(v) for k, v in robot.subsets.items()} == listed
    ref = ReferenceRobot.builtin(name)
    q = random_q(robot, 4, gen)
    all_centres = ref.sphere_centers(q)
    for subset, links in robot.subsets.items():
        assert set(links) <= set(robot.link_names), subset
        sub = robot.with_spheres(subset)
        keep = [i for i, link in enumerate(ref.sphere_links) if link in links]
        assert 0 < sub.n_spheres == len(keep) <= robot.n_spheres, subset
        assert sub.sphere_links == [ref.sphere_links[i] for i in keep]
        torch.testing.assert_close(sub.sphere_radii.double(), ref.sphere_radii[keep], rtol=0, atol=0)
        torch.testing.assert_close(sub.sphere_centers(q), all_centres[:, keep], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="available"):
        robot.sphere_subset("no_such_subset")
