"""The sphere task: start/goal sampling, geodesics, TCP poses, IK paths, episodes, demos."""

import math

import numpy as np
import pytest
import torch

import nudge
from nudge.bench.sphere.contact import BoxContactChecker
from nudge.bench.sphere.demos import Demos, generate_demos
from nudge.bench.sphere.task import SphereTask, geodesic, make_episodes, sample_directions, solve_paths, tcp_poses

TASK = SphereTask()


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda")


def test_directions_respect_band_and_angles(gen):
    d0, d1 = sample_directions(TASK, 500, gen)
    assert d0.shape == d1.shape == (500, 3)
    torch.testing.assert_close(d0.norm(dim=1), torch.ones(500, dtype=torch.float64))
    ang = torch.rad2deg(torch.acos((d0 * d1).sum(1).clamp(-1, 1)))
    assert float(ang.min()) >= 60.0 and float(ang.max()) <= 170.0
    for d in (d0, d1):
        assert float(d[:, 2].min()) >= -0.7 and float(d[:, 2].max()) <= -0.1


def test_geodesic_is_a_constant_speed_great_circle(gen):
    d0, d1 = sample_directions(TASK, 64, gen)
    dirs, steps = geodesic(TASK, d0, d1, TASK.max_path_steps())
    torch.testing.assert_close(dirs[:, 0], d0)
    torch.testing.assert_close(dirs[torch.arange(64), steps], d1)
    torch.testing.assert_close(dirs[:, -1], d1)                       # held at the goal
    normal = torch.cross(d0, d1, dim=1)
    assert float((dirs * normal[:, None]).sum(-1).abs().max()) < 1e-12  # in the great circle's plane
    step_ang = torch.acos((dirs[:, 1:] * dirs[:, :-1]).sum(-1).clamp(-1, 1))
    for i in range(64):
        n = int(steps[i])
        a = step_ang[i, :n]
        torch.testing.assert_close(a, a[0].expand(n), atol=1e-9, rtol=0)
        assert float(a[0]) <= TASK.step_angle + 1e-12
        assert float(step_ang[i, n:].sum()) < 1e-6
    with pytest.raises(ValueError, match="shorter"):
        geodesic(TASK, d0, d1, 3)


def test_paths_reach_every_pose_pointing_down(robot, gen):
    d0, d1 = sample_directions(TASK, 32, gen)
    q, steps, ok = solve_paths(robot, TASK, d0, d1)
    assert bool(ok.all())
    dirs, _ = geodesic(TASK, d0, d1, TASK.max_path_steps())
    T = robot.ee_pose(q)
    target = tcp_poses(TASK, dirs)
    assert float((T[..., :3, 3] - target[..., :3, 3]).norm(dim=-1).max()) < 1e-3
    assert float((T[..., :3, 2] - torch.tensor([0, 0, -1.0], dtype=torch.float64)).norm(dim=-1).max()) < 1e-2
    err = TASK.sphere_error(T[..., :3, 3])
    assert float(err.max()) < 1e-3
    # warm-started IK gives smooth joint paths
    assert float((q[:, 1:] - q[:, :-1]).abs().max()) < 0.15


def test_episodes_are_reproducible_and_start_collision_free(robot):
    checker = BoxContactChecker()
    a = make_episodes(robot, TASK, 12, seed=3, checker=checker)
    b = make_episodes(robot, TASK, 12, seed=3, checker=checker)
    for x, y in zip((a.q_start, a.q_goal, a.box_center, a.box_half), (b.q_start, b.q_goal, b.box_center, b.box_half)):
        assert torch.equal(x, y)
    assert not bool(checker.in_contact(a.q_start[:, None], a.box_center, a.box_half).any())
    assert not bool(checker.in_contact(a.q_goal[:, None], a.box_center, a.box_half).any())
    sides = 2 * a.box_half
    assert float(sides.min()) >= 0.06 and float(sides.max()) <= 0.12
    assert float((a.box_center - TASK.center_t()).abs().max()) <= 0.08
    c = make_episodes(robot, TASK, 12, seed=4, checker=checker)
    assert not torch.equal(a.q_start, c.q_start)
    free = make_episodes(robot, TASK, 4, seed=3, boxes=False)
    assert float(free.box_center[:, 2].max()) < -5


def test_demos_generate_save_load(robot, tmp_path):
    demos = generate_demos(robot, TASK, n=24, seed=7, chunk=10, progress=False)
    assert len(demos) == 24 and demos.q.dtype == np.float32
    n = np.diff(demos.offsets) - 1
    assert n.min() >= math.ceil(math.radians(60) / TASK.step_angle)
    p = robot.ee_pose(torch.as_tensor(demos.path(5), dtype=torch.float64))[..., :3, 3]
    torch.testing.assert_close(p[-1].float(), torch.as_tensor(demos.p_goal[5]), atol=1e-3, rtol=0)
    demos.save(tmp_path / "d.npz")
    back = Demos.load(tmp_path / "d.npz")
    assert np.array_equal(back.q, demos.q) and np.array_equal(back.offsets, demos.offsets)
    assert back.task == TASK and back.seed == 7
    again = generate_demos(robot, TASK, n=24, seed=7, chunk=10, progress=False)
    assert np.array_equal(again.q, demos.q)


def test_missing_demo_file_says_how_to_make_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="nudge bench sphere-demos"):
        Demos.load(tmp_path / "nope.npz")
