"""cuRobo-format sphere files, payloads and named subsets."""

from __future__ import annotations

import pytest

import nudge
from nudge.robot.spheres import Payload, CollisionSphere, load_spheres, parse_spheres, save_spheres
from tests.conftest import REFERENCE


@pytest.mark.skipif(not (REFERENCE / "franka.yml").is_file(), reason="shared reference absent")
def test_curobo_robot_config_loads_as_is():
    spheres = load_spheres(REFERENCE / "franka.yml")
    assert len(spheres) == 61
    robot = nudge.load_robot("panda", spheres=REFERENCE / "franka.yml")
    assert robot.n_spheres == 61 and set(robot.sphere_links) <= set(robot.link_names)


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
def test_named_subsets(name):
    robot = nudge.load_robot(name)
    assert robot.subsets, f"{name} defines no sphere subsets"
    for subset, links in robot.subsets.items():
        assert set(links) <= set(robot.link_names), subset
        sub = robot.with_spheres(subset)
        assert 0 < sub.n_spheres <= robot.n_spheres
        assert set(sub.sphere_links) <= set(links)
    with pytest.raises(ValueError, match="available"):
        robot.sphere_subset("no_such_subset")
