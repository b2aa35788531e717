"""Named poses (menagerie-style keyframes): ``robot.pose(name)`` from each built-in's robot.yml."""

from __future__ import annotations

import pickle

import pytest
import torch

import nudge
from nudge.robot import Robot
from nudge.robot.description import parse_urdf

from tests.conftest import ASSETS, READY


@pytest.mark.parametrize("name", nudge.builtin_robots())
def test_every_builtin_pose_is_a_q_within_the_limits(name):
    robot = nudge.load_robot(name)
    assert robot.poses, f"{name} has no named poses"
    for pose in robot.poses:
        q = robot.pose(pose)
        assert q.shape == (robot.n_q,) and q.dtype == torch.float64
        assert bool(((q >= robot.lower_limits) & (q <= robot.upper_limits)).all()), pose
        assert torch.isfinite(robot.ee_pose(q)).all()


def test_panda_ready_is_the_tests_pose_hand_down_in_front_of_the_base():
    robot = nudge.load_robot("panda")
    q = robot.pose("ready")
    assert q.tolist() == list(READY)
    T = robot.ee_pose(q)
    torch.testing.assert_close(T[:3, 3], torch.tensor([0.484, 0.0, 0.413], dtype=torch.float64), atol=1e-3, rtol=0)
    assert float(T[2, 2]) < -0.99  # the TCP's z axis (the approach direction) points down
    assert robot.pose("ready", dtype=torch.float32).dtype == torch.float32


def test_the_poses_survive_the_robot_variants_and_unlocked_joints():
    robot = nudge.load_robot("panda")
    for variant in (robot.with_spheres("arm"), robot.with_tool("panda_hand", torch.eye(4, dtype=torch.float64)),
                    nudge.load_robot("panda", spheres="arm_hand")):
        assert torch.equal(variant.pose("ready"), robot.pose("ready"))
    assert torch.equal(pickle.loads(pickle.dumps(robot)).pose("ready"), robot.pose("ready"))
    robot.poses["ready"]["panda_joint1"] = 1.0  # a copy: the robot is immutable
    assert robot.pose("ready")[0] == 0.0
    unlocked = nudge.load_robot("panda", locked_joints={})
    assert unlocked.n_q == 8
    assert torch.equal(unlocked.pose("ready"), torch.tensor([*READY, 0.04], dtype=torch.float64))


def test_an_unknown_pose_lists_the_available_names():
    with pytest.raises(ValueError, match=r"unknown pose 'sleep' for 'panda'; poses: \['home', 'ready'\]"):
        nudge.load_robot("panda").pose("sleep")
    plain = nudge.load_robot(ASSETS / "panda" / "panda.urdf")
    with pytest.raises(ValueError, match="it has no named poses"):
        plain.pose("ready")


def test_a_pose_outside_the_joint_limits_is_refused_at_load():
    tree = parse_urdf(ASSETS / "panda" / "panda.urdf", {"panda_finger_joint1": 0.04})
    ready = dict(zip(("panda_joint%d" % i for i in range(1, 8)), READY))
    Robot(tree, poses={"ready": ready})  # within the limits
    with pytest.raises(ValueError, match=r"pose 'bent' of 'panda': joint 'panda_joint4' = 0.5 is outside "
                                         r"its limits \[-3.0718, -0.0698\]"):
        Robot(tree, poses={"bent": {**ready, "panda_joint4": 0.5}})
    with pytest.raises(ValueError, match="'panda_joint2' = nan is not a finite number"):
        Robot(tree, poses={"bad": {**ready, "panda_joint2": float("nan")}})
    partial = Robot(tree, poses={"arm_only": {"panda_joint1": 0.0}})
    with pytest.raises(ValueError, match=r"pose 'arm_only' of 'panda' gives no value for joints \['panda_joint2'"):
        partial.pose("arm_only")


def test_a_robot_yml_pose_must_give_one_value_per_joint():
    from nudge.robot.model import _builtin_poses

    joints = nudge.load_robot("panda").joints
    assert _builtin_poses("panda", joints, {"poses": {"ready": list(READY)}})["ready"]["panda_joint7"] == READY[6]
    with pytest.raises(ValueError, match=r"pose 'short' in 'panda''s robot.yml must list 7 values"):
        _builtin_poses("panda", joints, {"poses": {"short": [0.0, 0.1]}})
