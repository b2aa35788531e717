"""The viewer's scene without a browser: both kinds of trace build, the controls move and
refuse what a trace does not have; the committed LIBERO trace is the committed run's episode."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nudge.viz.trace import load_trace

REPO = Path(__file__).resolve().parents[2]
LIBERO_TRACE = REPO / "benchmarks" / "results" / "libero" / "traces" / "task0_init0_one_nudge.npz"


def test_the_committed_libero_trace_is_an_episode_of_the_committed_run():
    trace = load_trace(LIBERO_TRACE)
    assert trace.kind == "episode" and LIBERO_TRACE.stat().st_size < 700_000
    a, meta = trace.arrays, trace.meta
    line = next(json.loads(x) for x in (REPO / "benchmarks/results/libero/episodes/task0.jsonl").read_text().splitlines()
                if json.loads(x)["init"] == 0 and json.loads(x)["condition"] == "one"
                and json.loads(x)["method_key"] == "nudge")
    assert meta["outcome"]["recorded"] == {k: line[k] for k in ("success", "steps", "contact_steps", "first_contact")}
    assert meta["record"]["settings"] == line["settings"]
    assert meta["outcome"]["matches"] == (meta["outcome"]["recorded"] == meta["outcome"]["resimulated"])
    T, R = a["q"].shape[0], len(a["replan_steps"])
    assert T == meta["outcome"]["resimulated"]["steps"] + 1
    assert a["plans"].shape == (R, 10, 7) and a["obstacles"].shape[:2] == (T, 1)
    assert np.all(np.diff(a["replan_steps"]) == meta["exec_steps"]) and a["esdf_offsets"][-1] == len(a["esdf_voxels"])
    # the recorded obstacle, in the base frame
    T_wb = np.asarray(meta["T_world_base"])
    centre = np.linalg.inv(T_wb) @ np.array([*line["obstacles"][0][:3], 1.0])
    np.testing.assert_allclose(a["obstacles"][0, 0, :3], centre[:3], atol=1e-5)


@pytest.fixture(scope="module")
def server():
    viser = pytest.importorskip("viser", reason="the viewer needs the viz extra: pip install -e '.[viz]'")
    from nudge.viz.browser import free_port

    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def test_an_episode_scene_builds_and_its_controls_move(server):
    from nudge.viz.viewer import Viewer

    viewer = Viewer(load_trace(LIBERO_TRACE), server)
    assert {"control step", "plan step", "map distance", "unguided chunk"} <= set(viewer.sliders)
    robot = viewer.nodes["robot"]
    start = np.array(robot.batched_positions)
    viewer.set("control step", 60)
    assert not np.allclose(np.array(robot.batched_positions), start)
    with pytest.raises(ValueError, match="no control 'chunk step' in a episode trace"):
        viewer.set("chunk step", 1)
    T = viewer.trace.arrays["q"].shape[0]
    with pytest.raises(ValueError, match=f"control step must be in 0..{T - 1} for this trace, got 1000"):
        viewer.set("control step", 1000)


def test_a_chunk_scene_builds_and_its_controls_move(server):
    import torch

    import nudge
    from nudge.samplers import ddim_sample
    from nudge.viz.trace import trace_guided_run
    from nudge.viz.viewer import Viewer
    from nudge.world import Box, Capsule, Cylinder, HalfSpace, Sphere, Union

    robot = nudge.load_robot("panda").with_spheres("arm_hand")
    q_t = robot.pose("ready").float()[None]
    world = Union([Box([0.45, 0, 0.45], [0.05, 0.05, 0.05]), Sphere([0.3, 0.3, 0.5], 0.05),
                   Capsule([0.3, -0.3, 0.2], [0.3, -0.3, 0.6], 0.03), Cylinder([0.6, 0.2, 0.1], 0.05, 0.1, [0, 0, 1]),
                   HalfSpace([0, 0, 1], -0.01)])
    guide = nudge.Guide(nudge.CollisionCost(robot, world), nudge.decoders.JointDelta(robot), w=0.05)
    noise = 0.05 * torch.randn(1, 5, 7, generator=torch.Generator().manual_seed(0))
    trace = trace_guided_run(lambda g: ddim_sample(lambda x, t, c: x - 0.02, None, q_t=q_t, guide=g, num_steps=3,
                                                   noise=noise, return_trace=True), guide, q_t)
    viewer = Viewer(trace, server)
    assert [p["type"] for p in trace.meta["world"]["primitives"]] == ["box", "sphere", "capsule", "cylinder", "halfspace"]
    spheres = viewer.nodes["robot"]
    np.testing.assert_allclose(spheres.batched_positions, trace.arrays["q_tilde__spheres"][-1, -1], atol=1e-3)
    viewer.set("chunk step", 0)
    viewer.set("denoising step", 1)
    viewer.set("before guidance", True)
    np.testing.assert_allclose(spheres.batched_positions, trace.arrays["q_hat__spheres"][0, 0], atol=1e-3)
    with pytest.raises(ValueError, match="denoising step must be in 1..3"):
        viewer.set("denoising step", 4)


def test_a_voxel_map_is_drawn_within_the_chosen_distance(server):
    import torch

    import nudge
    from nudge.samplers import ddim_sample
    from nudge.viz.trace import trace_guided_run
    from nudge.viz.viewer import Viewer
    from nudge.world import VoxelESDF

    robot = nudge.load_robot("panda").with_spheres("arm_hand")
    q_t = robot.pose("ready").float()[None]
    pts = torch.tensor([[0.45, 0.0, 0.45], [0.47, 0.0, 0.45], [0.45, 0.02, 0.47]])
    esdf = VoxelESDF.from_points(pts, origin=(0.2, -0.3, 0.2), extent=(0.6, 0.6, 0.6), voxel_size=0.02)
    guide = nudge.Guide(nudge.CollisionCost(robot, esdf), nudge.decoders.JointDelta(robot), w=0.05)
    noise = 0.05 * torch.randn(1, 4, 7, generator=torch.Generator().manual_seed(1))
    trace = trace_guided_run(lambda g: ddim_sample(lambda x, t, c: x - 0.02, None, q_t=q_t, guide=g, num_steps=2,
                                                   noise=noise, return_trace=True), guide, q_t, max_distance=0.06)
    viewer = Viewer(trace, server)
    dist = trace.arrays["world_voxel_distance"].astype(float)
    for d in (0.0, 0.02, 0.06):
        viewer.set("map distance", d)
        shown = viewer.nodes["map"]
        assert len(shown.points) == max(int((dist <= d).sum()), 1) and shown.visible == bool((dist <= d).any())


def _chunk_trace(world=None):
    import torch

    import nudge
    from nudge.samplers import ddim_sample
    from nudge.viz.trace import trace_guided_run
    from nudge.world import Box

    robot = nudge.load_robot("panda").with_spheres("arm_hand")
    q_t = robot.pose("ready").float()[None]
    guide = nudge.Guide(nudge.CollisionCost(robot, world or Box([0.45, 0, 0.45], [0.05, 0.05, 0.05])),
                        nudge.decoders.JointDelta(robot), w=0.05)
    noise = 0.05 * torch.randn(1, 4, 7, generator=torch.Generator().manual_seed(2))
    trace = trace_guided_run(lambda g: ddim_sample(lambda x, t, c: x - 0.02, None, q_t=q_t, guide=g, num_steps=2,
                                                   noise=noise, return_trace=True), guide, q_t)
    return robot, trace


def test_a_chunk_trace_carries_the_link_poses_of_forward_kinematics(tmp_path):
    import torch

    from nudge.rotations import quaternion_to_matrix
    from nudge.viz.meshes import MESH_SOURCES
    from nudge.viz.trace import save_trace

    robot, trace = _chunk_trace()
    trace = load_trace(save_trace(trace, tmp_path / "chunk.npz"))
    assert trace.meta["pose_links"] == list(MESH_SOURCES["panda"].links)
    q = trace.arrays["q_tilde"]
    poses = trace.arrays["q_tilde__poses"]
    assert poses.dtype == np.float32 and poses.shape == (*q.shape[:-1], len(MESH_SOURCES["panda"].links), 7)
    fk = robot.forward_kinematics(torch.as_tensor(q, dtype=torch.float64))
    for i, link in enumerate(trace.meta["pose_links"]):
        np.testing.assert_allclose(poses[..., i, :3], fk[link][..., :3, 3].numpy(), atol=1e-6)
        R = quaternion_to_matrix(torch.as_tensor(poses[..., i, 3:], dtype=torch.float64))
        np.testing.assert_allclose(R.numpy(), fk[link][..., :3, :3].numpy(), atol=1e-6)


def test_a_trace_without_link_poses_still_opens_and_says_why(tmp_path, server):
    from nudge.viz.trace import RunTrace, save_trace
    from nudge.viz.viewer import Viewer

    _, trace = _chunk_trace()
    arrays = {k: v for k, v in trace.arrays.items() if not k.endswith("__poses")}
    meta = {k: v for k, v in trace.meta.items() if k != "pose_links"}
    old = load_trace(save_trace(RunTrace(meta, arrays), tmp_path / "old.npz"))
    viewer = Viewer(old, server)
    assert viewer.nodes["meshes"] == {} and "no link poses" in viewer.no_meshes
    assert viewer.sliders["meshes"].value is False and viewer.sliders["meshes"].disabled
    viewer.set("chunk step", 0)
    episode = Viewer(load_trace(LIBERO_TRACE), server)  # the committed trace carries its link poses
    assert "no link poses" not in episode.no_meshes and episode.pose_links
    bad = dict(trace.arrays, q_t__poses=trace.arrays["q_t__poses"][:3])
    with pytest.raises(ValueError, match=r"array q_t__poses has shape \(3, 7\); expected \[\.\.\., 11, 7\]"):
        save_trace(RunTrace(trace.meta, bad), tmp_path / "bad.npz")


def test_the_viewer_draws_a_mesh_per_panda_link_at_the_traced_pose(server):
    pytest.importorskip("pybullet_data", reason="the Panda's meshes come from pybullet: pip install -e '.[benchmarks]'")
    from nudge.viz.meshes import MESH_SOURCES
    from nudge.viz.viewer import Viewer

    _, trace = _chunk_trace()
    viewer = Viewer(trace, server)
    meshes = viewer.nodes["meshes"]
    assert viewer.no_meshes == "" and list(meshes) == list(MESH_SOURCES["panda"].links)
    viewer.set("chunk step", 1)
    viewer.set("denoising step", 1)
    poses = trace.arrays["q_tilde__poses"][0, 1]
    for pose, handle in zip(poses, meshes.values()):
        np.testing.assert_allclose(handle.position, pose[:3], atol=1e-6)
        np.testing.assert_allclose(handle.wxyz, pose[3:], atol=1e-6)
        assert handle.visible
    viewer.set("meshes", False)
    viewer.set("spheres", False)
    assert not any(h.visible for h in meshes.values()) and not viewer.nodes["robot"].visible
    viewer.set("meshes", True)
    assert all(h.visible for h in meshes.values())


def test_without_the_mesh_package_the_viewer_draws_spheres_and_says_why(server, monkeypatch):
    from dataclasses import replace

    from nudge.viz import meshes
    from nudge.viz.viewer import Viewer

    _, trace = _chunk_trace()
    monkeypatch.setitem(meshes.MESH_SOURCES, "panda", replace(meshes.MESH_SOURCES["panda"], package="not_installed_data"))
    viewer = Viewer(trace, server)
    assert viewer.nodes["meshes"] == {} and "not_installed_data" in viewer.no_meshes
    assert viewer.sliders["meshes"].disabled and viewer.nodes["robot"].visible
