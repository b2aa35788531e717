"""LIBERO-Object on the real simulator: obstacles, contact, FK, depth, masks, ESDF.

Skipped where the libero extra is not installed. One task is built once for the module
(about 10-20 s); everything else reuses it.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero")
mujoco = pytest.importorskip("mujoco")
import torch  # noqa: E402

from nudge.bench.libero import COLORS, TASKS, LiberoTask, draw_obstacles, is_test_init, train_inits  # noqa: E402
from nudge.bench.libero import obstacles as obst  # noqa: E402
from nudge.bench.libero.camera import LABELS, DepthCamera  # noqa: E402
from nudge.bench.libero.contact import contacts_in_data, contacts_now  # noqa: E402
from nudge.bench.libero.robot import fk_errors  # noqa: E402
from nudge.perception import depth_to_points  # noqa: E402


@pytest.fixture(scope="module")
def task():
    t = LiberoTask(0)
    yield t
    t.close()


def test_tasks_and_splits(task):
    from libero.libero import benchmark

    suite = benchmark.get_benchmark("libero_object")(task_order_index=0)
    assert tuple(suite.get_task_names()) == TASKS
    assert task.init_states.shape == (50, 110)
    assert [i for i in range(50) if is_test_init(i)] == list(range(10))
    assert train_inits() == tuple(range(10, 50))
    assert (task.target, task.basket) == ("alphabet_soup_1", "basket_1")


def test_obstacle_draw_follows_the_recipe_and_is_deterministic():
    tgt, bsk, start = np.array([-0.12, -0.24, 0.015]), np.array([0.015, 0.25, 0.035]), np.array([-0.16, 0.0, 0.24])
    a = draw_obstacles(3, tgt, bsk, start, seed=3, task=2, init=5)
    assert a == draw_obstacles(3, tgt, bsk, start, seed=3, task=2, init=5)
    assert a != draw_obstacles(3, tgt, bsk, start, seed=4, task=2, init=5)
    assert draw_obstacles("one", tgt, bsk, start, seed=3, task=2, init=5) == a[:1]  # kept in both conditions
    assert draw_obstacles("none", tgt, bsk, start) == []
    c0 = 0.5 * (tgt + bsk) + (0, 0, 0.18)
    for s in draw_obstacles(1, tgt, bsk, start, seed=0, task=0, init=0) + a:
        assert 0.06 <= s.radius <= 0.08 and s.color in COLORS
    d = np.abs(np.asarray(a[0].center) - c0)
    assert d[0] <= 0.015 and d[1] <= 0.015 and d[2] <= 0.01
    path = obst.critical_path(start, tgt, bsk)
    for s, (p, q) in zip(a[1:], zip(path[:-1], path[1:])):  # within the jitter of its segment
        u = np.linspace(0, 1, 1001)[:, None]
        assert np.linalg.norm(p + u * (q - p) - np.asarray(s.center), axis=1).min() < 0.02
    with pytest.raises(ValueError, match="condition"):
        draw_obstacles("four", tgt, bsk, start)


def test_obstacles_move_without_recompile(task):
    model = task.model
    task.reset(1, "three", seed=0)
    assert task.model is model and len(task.obstacles) == 3
    for s, b, g in zip(task.obstacles, task.slots.body_ids, task.slots.geom_ids):
        assert np.allclose(task.data.xpos[b], s.center) and model.geom_size[g, 0] == pytest.approx(s.radius)
        assert np.allclose(model.geom_rgba[g], s.rgba)
    assert task.obstacles[0].clearance > 0.0  # the recipe's sphere is free at the init state
    again = task.draw_obstacles(3, 0, 1)
    assert again == task.obstacles  # same draw from the same init state
    view = task.render()
    assert (view.labels == LABELS["obstacle"]).sum() > 50
    task.reset(1, "none")
    assert all(task.data.xpos[b][2] < -5 for b in task.slots.body_ids)
    assert (task.render().labels == LABELS["obstacle"]).sum() == 0
    assert not contacts_now(task.model, task.data, task.contact_groups).any


def _place_at_distance(task, geom: str, gap: float, up: float, radius: float = 0.06) -> float:
    """Put obstacle 0 straight above (``up`` = 1) or below (``up`` = -1) ``geom``, at signed
    distance ``gap`` from the nearest watched geom (robot or target); returns the distance."""
    m, d = task.model, task.data
    c = d.geom_xpos[m.geom(geom).id] + np.array([0.0, 0.0, up * (m.geom_rbound[m.geom(geom).id] + radius + 0.05)])
    for _ in range(30):
        task.set_obstacles([obst.ObstacleSphere(tuple(c), radius, "red")])
        dist = contacts_now(m, d, task.contact_groups, distmax=0.5).min_distance
        if abs(dist - gap) < 2e-6:
            break
        c = c - up * np.array([0.0, 0.0, 0.8 * (dist - gap)])
    return float(dist)


@pytest.mark.parametrize("gap,expect", [(0.0, True), (1e-3, False), (-5e-3, True)],
                         ids=["touching", "1mm-apart", "penetrating"])
def test_contact_reading(task, gap, expect):
    task.reset(0)
    reached = _place_at_distance(task, "gripper0_finger1_pad_collision", gap, up=-1)  # below the fingertips
    assert reached == pytest.approx(gap, abs=5e-6)
    r = contacts_now(task.model, task.data, task.contact_groups)
    assert r.robot == expect and not r.object
    assert r.min_distance == pytest.approx(gap, abs=5e-6)
    if gap < 0:
        assert contacts_in_data(task.data, task.contact_groups).robot  # MuJoCo's own contact list
        _, _, _, info = task.step(np.zeros(7))
        assert info["contact"].robot
    task.reset(0)
    _place_at_distance(task, "alphabet_soup_1_g1", -2e-3, up=1)  # the target object's collision geom
    r = contacts_now(task.model, task.data, task.contact_groups)
    assert r.object and not r.robot


def test_fk_matches_the_simulator_within_1mm(task):
    gen = np.random.default_rng(0)
    worst = {}
    for i in (0, 3, 12):
        task.reset(i)
        for k in range(12):
            errs = fk_errors(task.robot, task.model, task.data)
            for name, (dp, dr) in errs.items():
                worst[name] = max(worst.get(name, 0.0), dp)
            task.step(np.r_[gen.uniform(-1, 1, 6), gen.choice([-1.0, 1.0])])
    assert max(worst.values()) < 1e-3, worst
    assert max(v for k, v in worst.items() if k != "panda_hand") < 2e-4  # hand: the MJCF's 0.5 mm
    assert np.allclose(task.T_world_base, np.array([[1, 0, 0, -0.6], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    assert task.robot.n_spheres == 58


def test_depth_and_masks_against_known_geometry(task):
    task.reset(2, "one", seed=1)
    s = task.obstacles[0]
    view = task.render()
    ray = DepthCamera(task.model, "agentview", 128, 128, task.geom_label, "raycast").render(task.data)
    both = (view.depth > 0) & (ray.depth > 0)
    assert np.median(np.abs(view.depth - ray.depth)[both]) < 1e-3
    assert (view.labels == ray.labels).mean() > 0.97
    for name in ("robot", "target", "basket", "support", "obstacle", "other"):
        assert (view.labels == LABELS[name]).any(), name
    # obstacle pixels back-project onto the sphere; its centre projects onto obstacle pixels
    for v, tol in ((view, 2e-3), (ray, 2e-4)):
        fr = v.frame()
        P = depth_to_points(type(fr)(fr.depth, fr.intrinsics, fr.T_world_camera,
                                     exclude=torch.from_numpy(v.labels != LABELS["obstacle"]))).double().numpy()
        err = np.abs(np.linalg.norm(P - np.asarray(s.center), axis=1) - s.radius)
        assert len(P) > 50 and np.percentile(err, 95) < tol, (v.camera, np.percentile(err, 95))
    T_cw = np.linalg.inv(view.T_world_camera)
    pc = T_cw[:3, :3] @ np.asarray(s.center) + T_cw[:3, 3]
    K = view.intrinsics
    u, w = int(round(K.fx * pc[0] / pc[2] + K.cx)), int(round(K.fy * pc[1] / pc[2] + K.cy))
    assert view.labels[w, u] == LABELS["obstacle"]


def test_esdf_against_the_exact_sphere(task):
    task.reset(2, "one", seed=1)
    s = task.obstacles[0]
    view = task.render()
    esdf_w = task.esdf(view, frame="world")
    esdf_b = task.esdf(view, frame="base")
    c = np.asarray(s.center)
    cam = view.T_world_camera[:3, 3]
    gen = np.random.default_rng(0)
    dirs = gen.normal(size=(4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    to_cam = (cam - c) / np.linalg.norm(cam - c)
    dirs = dirs[dirs @ to_cam > 0.5]  # the side the camera sees
    gaps = gen.uniform(0.02, 0.08, len(dirs))
    P = c + dirs * (s.radius + gaps)[:, None]
    # only points whose nearest seen obstacle surface is this sphere
    fr = view.frame()
    pts = depth_to_points(type(fr)(fr.depth, fr.intrinsics, fr.T_world_camera, labels=fr.labels,
                                   exclude_labels=fr.exclude_labels)).double().numpy()
    other = pts[np.abs(np.linalg.norm(pts - c, axis=1) - s.radius) > 0.01]
    near_other = np.array([np.linalg.norm(other - p, axis=1).min() for p in P])
    keep = near_other > gaps + 0.02
    P, gaps = P[keep], gaps[keep]
    assert len(P) > 200
    dw = esdf_w.distance(torch.from_numpy(P))[0].numpy()
    err = np.abs(dw - gaps)
    assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.02, (np.median(err), np.percentile(err, 95))
    P_base = P - task.T_world_base[:3, 3]
    db = esdf_b.distance(torch.from_numpy(P_base))[0].numpy()
    assert np.allclose(db, dw, atol=1e-5)
    inside = esdf_w.distance(torch.from_numpy(c + 0.3 * s.radius * to_cam)[None])[0]
    assert float(inside) < 0


def test_bad_input(task):
    with pytest.raises(ValueError, match="not in the model.*agentview"):
        DepthCamera(task.model, "no_such_camera")
    with pytest.raises(ValueError, match="shape"):
        task.step(np.zeros(6))
    with pytest.raises(ValueError, match="init_index"):
        task.reset(50)
