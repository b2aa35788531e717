"""LIBERO part 2 on the real simulator: the ground-truth world, the action-space filter, the
guided planners' weight-0 twins, the moving obstacle and the held object's spheres."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero")
pytest.importorskip("mujoco")
import torch  # noqa: E402

from nudge.bench.libero import LiberoTask  # noqa: E402
from nudge.bench.libero.expert import NOOP, SETTLE_STEPS, run_expert  # noqa: E402
from nudge.bench.libero.held import HeldObject, fit_object_spheres, object_mesh  # noqa: E402
from nudge.bench.libero.obstacles import MOVING_AMPLITUDE, MOVING_PERIOD  # noqa: E402
from nudge.bench.libero.policy import FITTED_SCALE, load_pretrained, pretrained_path, state_vector  # noqa: E402
from nudge.bench.libero.robot import GRIP_SITE  # noqa: E402
from nudge.bench.libero.planners import (HOLD_LIMIT, ChunkFilter, Nudge, OmniGuideStyle, Unguided,  # noqa: E402
                                         finish_chunk, obstacle_world)


@pytest.fixture(scope="module")
def task():
    t = LiberoTask(7)  # milk: the tall carton the payload sphere does not cover
    yield t
    t.close()


@pytest.fixture(scope="module")
def policy():
    if not pretrained_path().exists():
        pytest.skip("no shipped LIBERO policy")
    return load_pretrained()


def _settle(task, init, condition, seed=0):
    obs = task.reset(init, n_obstacles=condition, seed=seed)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = task.step(np.asarray(NOOP))
    return obs


def _grip(task):
    return task.data.site_xpos[task.model.site(GRIP_SITE).id].copy()


def test_obstacle_world_is_the_simulators_spheres_in_the_base_frame(task):
    task.reset(0, n_obstacles="three", seed=0)
    w = obstacle_world(task)
    rng = np.random.default_rng(0)
    p_world = rng.uniform(-0.4, 0.4, (200, 3)) + np.array([0.0, 0.1, 0.3])
    exact = np.min([np.linalg.norm(p_world - np.asarray(o.center), axis=1) - o.radius for o in task.obstacles], axis=0)
    p_base = p_world - task.T_world_base[:3, 3]  # LIBERO-Object's base is a translation of the world
    d = w.distance(torch.as_tensor(p_base))[0].numpy()
    np.testing.assert_allclose(d, exact, atol=1e-9)
    task.reset(0, n_obstacles="none")
    assert obstacle_world(task).is_empty


def _plan(planner, task, state, noise):
    planner.begin(task)
    return planner.plan(state, noise)


def _toward(task, target_world, policy, scale=1.0):
    """A chunk of LIBERO actions [10, 7] moving the grip site toward ``target_world``."""
    d = np.asarray(target_world) - _grip(task)
    a = np.zeros((10, 7))
    a[:, :3] = np.clip(scale * d / np.linalg.norm(d), -1, 1)
    a[:, 6] = -1.0
    A = policy.normalizer.normalize(torch.as_tensor(a, dtype=torch.float32))[None]
    return A, finish_chunk(policy, A)


def test_chunk_filter_rejects_into_the_obstacle_and_falls_back_to_the_checked_tail_then_holds(task, policy):
    _settle(task, 0, "one")
    robot = task.robot
    f = ChunkFilter(robot, policy.decoder(robot, action_scale=FITTED_SCALE), "truth", margin=0.02)
    f.begin(task)
    o = np.asarray(task.obstacles[0].center)
    A_bad, a_bad = _toward(task, o, policy)
    out, ok = f(task, A_bad, a_bad)
    assert not ok and np.all(out[:, :6] == 0) and np.all(out[:, 6] == -1)  # no plan yet: hold
    away = _grip(task) + (_grip(task) - o)
    A_ok, a_ok = _toward(task, away, policy, scale=0.3)
    out, ok = f(task, A_ok, a_ok)
    assert ok and np.array_equal(out, a_ok)
    out, ok = f(task, A_bad, a_bad)  # the checked tail of the accepted chunk, then hold
    assert not ok and np.array_equal(out[:5], a_ok[5:]) and np.all(out[5:, :6] == 0)
    out, ok = f(task, A_bad, a_bad)  # the tail is used up
    assert not ok and np.all(out[:, :6] == 0)
    for _ in range(HOLD_LIMIT - 3):  # HOLD_LIMIT rejections in a row end the episode
        f(task, A_bad, a_bad)
    assert not f.stop
    f(task, A_bad, a_bad)
    assert f.stop and f.stats() == {"rejected_replans": HOLD_LIMIT + 1, "checked_replans": HOLD_LIMIT + 2}


def test_guided_planners_at_weight_zero_reproduce_the_policy_exactly(task, policy):
    obs = _settle(task, 0, "one")
    s = state_vector(obs, task.target, task.basket, task.index)
    noise = torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(3))
    ref = _plan(Unguided(policy), task, s, noise)
    nudge0 = _plan(Nudge(policy, rho=0.0, kappa=1.0, action_scale=FITTED_SCALE, robot=task.robot), task, s, noise)
    omni0 = _plan(OmniGuideStyle(policy, scale=0.0, action_scale=FITTED_SCALE, robot=task.robot), task, s, noise)
    assert np.array_equal(ref, nudge0) and np.array_equal(ref, omni0)
    guided = _plan(Nudge(policy, rho=0.85, kappa=0.005, action_scale=FITTED_SCALE, robot=task.robot), task, s, noise)
    assert not np.array_equal(ref, guided)  # the obstacle is near the start: guidance acts
    with pytest.raises(RuntimeError, match="before begin"):
        Nudge(policy, rho=0.85, kappa=0.005, robot=task.robot).plan(s, noise)


def test_moving_obstacle_follows_its_path_without_a_recompile(task):
    task.reset(1, n_obstacles="one", seed=2)
    one = task.obstacles[0]
    _settle(task, 1, "moving", seed=2)
    path = task.motion
    assert path is not None and abs(path.peak_speed - 2 * np.pi * MOVING_AMPLITUDE / MOVING_PERIOD) < 1e-12
    centres = []
    for k in range(40):
        task.step(np.asarray(NOOP))
        c = np.asarray(task.obstacles[0].center)
        np.testing.assert_allclose(c, path.at(task.time), atol=1e-12)
        np.testing.assert_allclose(task.data.mocap_pos[task.slots.mocap_ids[0]], c, atol=1e-12)
        centres.append(c)
    centres = np.array(centres)
    assert np.abs(centres[:, 2] - path.center[2]).max() < 1e-12                    # horizontal
    assert np.linalg.norm(centres - np.asarray(path.center), axis=1).max() <= MOVING_AMPLITUDE + 1e-9
    speed = np.linalg.norm(np.diff(centres, axis=0), axis=1) * 20.0
    assert speed.max() <= path.peak_speed + 1e-9 and speed.max() > 0.5 * path.peak_speed
    # the moving obstacle is the one-obstacle draw's sphere, swinging about its drawn centre
    assert path.center == one.center and task.obstacles[0].radius == one.radius


def test_object_spheres_cover_the_carton_and_ride_on_the_hand_from_grasp_to_release(task):
    task.reset(0)
    hull = object_mesh(task.model, task.data, task.target_body)
    assert 0.12 < hull.extents.max() < 0.15  # the milk carton is about 13 cm tall
    c, r, report = fit_object_spheres(task)
    pts = hull.sample(2000)
    gap = (np.linalg.norm(pts[:, None] - c[None], axis=-1) - r[None]).min(1)
    assert (gap <= 0.002).mean() > 0.95 and report.n_spheres <= 10
    h = HeldObject()
    h.begin(task)
    held = []

    def hook(task_, t, a, obs):
        task_.last_action = np.asarray(a)
        now = h.update(task_)
        if now:
            # the spheres sit on the object where the simulator has it
            rob = h.robot(task_, task_.robot)
            q = torch.as_tensor(task_.q)
            centres = rob.sphere_centers(q)[-len(r):].numpy() + task_.T_world_base[:3, 3]
            obj = task_.body_pos(task_.target_body)
            held.append(float(np.linalg.norm(centres.mean(0) - obj)))

    ep = run_expert(task, 12, seed=0, record=False, step_hook=hook, extra_steps=15)
    assert ep.success and len(held) > 20
    assert max(held) < 0.05            # the spheres' centroid stays on the carton while it is carried
    assert h.grasps == 1


def test_prefix_fallback_runs_the_checked_steps_then_holds(task, policy):
    _settle(task, 0, "one")
    robot = task.robot
    f = ChunkFilter(robot, policy.decoder(robot, action_scale=FITTED_SCALE), "truth", margin=0.02, fallback="prefix")
    f.begin(task)
    o = np.asarray(task.obstacles[0].center)
    d = o - _grip(task)
    gap = np.linalg.norm(d) - task.obstacles[0].radius
    # four steps away from the obstacle (safe), then six fast ones toward it (past the start: unsafe)
    a = np.zeros((10, 7))
    a[:4, :3] = -0.5 * d / np.linalg.norm(d)
    a[4:, :3] = 1.0 * d / np.linalg.norm(d)
    a[:, 6] = -1.0
    A = policy.normalizer.normalize(torch.as_tensor(a, dtype=torch.float32))[None]
    acts = finish_chunk(policy, A)
    out, ok = f(task, A, acts)
    assert not ok, f"the chunk should end within the margin (gap {gap:.3f} m)"
    n = int(np.argmax(np.all(out[:, :6] == 0, axis=1)))  # the first hold step
    assert 4 <= n < 10 and np.array_equal(out[:n], acts[:n]) and np.all(out[n:, :6] == 0)
    assert f.rejected_in_row == 0 and not f.stop and f.stats()["prefix_replans"] == 1


def test_episode_video_frames_and_gif(task, policy, tmp_path):
    """Two short recorded episodes (the video camera is made once and reused beside the
    depth camera), frames of the asked size, a GIF that reads back."""
    from PIL import Image

    from nudge.bench.libero.video import record_episode, write_gif

    planner = Nudge(policy, rho=0.85, kappa=0.005, action_scale=FITTED_SCALE, robot=task.robot)
    for _ in range(2):
        v = record_episode(task, planner, policy, 0, "one", every=2, size=96, max_steps=10)
        assert len(v.frames) >= 5 and v.frames[0].shape == (96, 96, 3) and v.record.steps == 10
    path = write_gif(v, tmp_path / "ep.gif")
    with Image.open(path) as im:
        assert im.size == (96, 96) and im.n_frames == len(v.frames)


def test_denoising_figure_over_the_voxel_map(task, policy, tmp_path):
    """The LIBERO denoising figure on a short episode: every estimate's path, the clearances on
    the map and on the true obstacle, the map's voxels drawn in grey."""
    from PIL import Image

    from nudge.bench.libero.figures import _surface_voxels, closest_replan, denoising_figure

    d = closest_replan(task, policy, 0.005, init=0, max_steps=10)
    assert d["replan"] in (0, 1) and d["guided"]["paths"].shape == (10, 10, 3)
    for run in ("guided", "unguided"):
        assert len(d[run]["esdf"]) == len(d[run]["truth"]) == 11 and d[run]["final"].shape == (10, 3)
    (c, r), = d["obstacles"]
    vox = _surface_voxels(d["esdf_world"], c - r - 0.05, c + r + 0.05)
    assert len(vox) > 10 and np.linalg.norm(vox - c, axis=1).min() < r  # the map holds the obstacle
    png = denoising_figure(task, policy, 0.005, tmp_path / "d.png", init=0, max_steps=10)
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert (np.abs(img - [0x1f, 0x77, 0xb4]).max(-1) < 30).sum() > 50  # the guided chunk and its clearance curve
