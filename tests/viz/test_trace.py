"""Trace files (nudge.viz.trace): a guided run written and read back, the version check, and
bad files refused with a ValueError naming the file."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch

import nudge
from nudge.samplers import ddim_sample
from nudge.viz.trace import TRACE_VERSION, RunTrace, describe_world, load_trace, save_trace, trace_guided_run
from nudge.world import Box, Sphere, Union, VoxelESDF

H, K = 6, 4


@pytest.fixture(scope="module")
def run_trace():
    torch.manual_seed(0)
    robot = nudge.load_robot("panda").with_spheres("arm_hand")
    q_t = robot.pose("ready").float()[None]
    world = Union([Box([0.45, 0.0, 0.45], [0.05, 0.05, 0.05]), Sphere([0.3, 0.3, 0.5], 0.05)])
    decoder = nudge.decoders.JointDelta(robot)
    guide = nudge.Guide(nudge.CollisionCost(robot, world, d_safe=0.02), decoder, w=0.05)
    noise = 0.05 * torch.randn(1, H, robot.n_q)

    def denoiser(x, t, cond):  # a fixed "policy": the noise prediction pulls toward a constant drift
        return x - 0.02

    def sample(g):
        return ddim_sample(denoiser, None, q_t=q_t, guide=g, num_steps=K, noise=noise, return_trace=True)

    return trace_guided_run(sample, guide, q_t[0], title="test", spheres="arm_hand"), robot, guide, q_t, sample


def test_round_trip_keeps_every_array_and_the_header(run_trace, tmp_path):
    trace, robot, *_ = run_trace
    path = save_trace(trace, tmp_path / "t.npz")
    back = load_trace(path)
    assert back.meta["version"] == TRACE_VERSION and back.kind == "chunk"
    assert {k: v for k, v in back.meta.items() if k not in ("format", "version")} == trace.meta
    assert back.arrays.keys() == trace.arrays.keys()
    for k, v in trace.arrays.items():
        np.testing.assert_array_equal(back.arrays[k], v, err_msg=k)
    assert back.arrays["q_hat"].shape == (K, H, robot.n_q)
    assert back.arrays["q_hat__spheres"].shape == (K, H, robot.n_spheres, 3)
    assert [p["type"] for p in back.meta["world"]["primitives"]] == ["box", "sphere"]


def test_joints_and_geometry_are_the_runs(run_trace):
    trace, robot, guide, q_t, sample = run_trace
    A, _ = sample(guide)
    q, _ = guide.decoder(A, q_t)
    np.testing.assert_allclose(trace.arrays["q_guided"], q[0].numpy(), atol=1e-6)
    p = robot.sphere_centers(torch.as_tensor(trace.arrays["q_guided"], dtype=torch.float64))
    np.testing.assert_allclose(trace.arrays["q_guided__spheres"].astype(float), p.numpy(), atol=2e-3)  # float16
    clear = guide.cost.world.distance(p)[0] - robot.sphere_radii.double()
    np.testing.assert_allclose(trace.arrays["q_guided__clearance"].astype(float), clear.numpy(), atol=2e-3)
    tcp = robot.ee_pose(torch.as_tensor(trace.arrays["q_t"], dtype=torch.float64))[:3, 3]
    np.testing.assert_allclose(trace.arrays["q_t__tcp"], tcp.numpy(), atol=1e-5)


def test_voxel_world_is_kept_within_its_distance():
    pts = torch.tensor([[0.5, 0.0, 0.4], [0.52, 0.0, 0.4]], dtype=torch.float32)
    esdf = VoxelESDF.from_points(pts, origin=(0.2, -0.3, 0.1), extent=(0.6, 0.6, 0.6), voxel_size=0.02)
    meta, arrays = describe_world(esdf, max_distance=0.05)
    values = esdf.values.double().numpy()
    assert len(arrays["world_voxels"]) == int((values <= 0.05).sum()) > 0
    assert float(arrays["world_voxel_distance"].astype(float).max()) <= 0.05 + 1e-3
    assert meta["voxel_size"] == 0.02 and meta["primitives"] == []


def test_a_world_it_cannot_describe_is_named():
    with pytest.raises(ValueError, match="Transform"):
        describe_world(nudge.world.Transform(Box([0, 0, 0], [1, 1, 1]), np.eye(4)))


def _rewrite(path, out, meta=None, drop=()):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k not in drop}
    if meta is not None:
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(out, **arrays)
    return out


def test_bad_files_raise_value_error_naming_the_file(run_trace, tmp_path):
    trace, *_ = run_trace
    good = save_trace(trace, tmp_path / "good.npz")
    meta = load_trace(good).meta
    cases = {
        "missing.npz": (None, "no such trace file"),
        "text.npz": ("not a zip", "not a trace file"),
        "newer.npz": (_rewrite(good, tmp_path / "newer.npz", {**meta, "version": TRACE_VERSION + 1}),
                      f"trace version {TRACE_VERSION + 1}"),
        "other.npz": (_rewrite(good, tmp_path / "other.npz", {**meta, "format": "other"}), "not a trace file"),
        "kind.npz": (_rewrite(good, tmp_path / "kind.npz", {**meta, "kind": "movie"}), "trace kind 'movie'"),
        "short.npz": (_rewrite(good, tmp_path / "short.npz", drop=("q_hat__spheres",)), "lacks the arrays q_hat__spheres"),
        "noheader.npz": (_rewrite(good, tmp_path / "noheader.npz", drop=("__meta__",)), "no __meta__ header"),
    }
    (tmp_path / "text.npz").write_text("not a zip")
    for name, (_, message) in cases.items():
        with pytest.raises(ValueError, match=message) as info:
            load_trace(tmp_path / name)
        assert name in str(info.value)
    assert zipfile.is_zipfile(good)


def test_save_refuses_what_load_would(run_trace, tmp_path):
    trace, *_ = run_trace
    broken = RunTrace(trace.meta, {k: v for k, v in trace.arrays.items() if k != "steps"})
    with pytest.raises(ValueError, match="bad.npz: chunk trace lacks the arrays steps"):
        save_trace(broken, tmp_path / "bad.npz")
