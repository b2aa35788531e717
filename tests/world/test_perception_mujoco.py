"""Depth from a real renderer: MuJoCo's offscreen depth (EGL) of a scene of primitives,
back-projected and fused into a VoxelESDF, checked against the analytic SDF of the same
scene. Skipped where MuJoCo cannot open an offscreen GL context."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from test_voxel_raycast import BOXES, EYES, SPHERES, TARGET, look_at, scene_sdf

from nudge.perception import DepthFrame, PinholeIntrinsics, depth_to_points
from nudge.world import VoxelESDF

W, H, FOVY = 320, 240, 50.0


def _scene_xml() -> str:
    geoms = [f'<geom type="sphere" pos="{c[0]} {c[1]} {c[2]}" size="{r}"/>' for c, r in SPHERES]
    geoms += [f'<geom type="box" pos="{c[0]} {c[1]} {c[2]}" size="{h[0]} {h[1]} {h[2]}"/>' for c, h in BOXES]
    cams = []
    for i, eye in enumerate(EYES):
        T = look_at(eye, TARGET)
        x, y = T[:3, 0], -T[:3, 1]  # MuJoCo cameras: x right, y up, looking along -z
        cams.append(f'<camera name="c{i}" pos="{eye[0]} {eye[1]} {eye[2]}" fovy="{FOVY}" '
                    f'xyaxes="{x[0]} {x[1]} {x[2]} {y[0]} {y[1]} {y[2]}"/>')
    return (f'<mujoco><visual><global offwidth="{W}" offheight="{H}"/><map znear="0.01" zfar="20"/></visual>'
            f'<worldbody>{"".join(geoms)}{"".join(cams)}</worldbody></mujoco>')


_RENDER = """
import sys, numpy as np, mujoco
xml, n, out = open(sys.argv[1]).read(), int(sys.argv[2]), sys.argv[3]
m = mujoco.MjModel.from_xml_string(xml)
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, %d, %d)
r.enable_depth_rendering()
depth = []
for i in range(n):
    r.update_scene(d, camera=f"c{i}")
    depth.append(np.array(r.render(), dtype=np.float32))
np.savez(out, depth=np.stack(depth), far=m.vis.map.zfar * m.stat.extent, xpos=d.cam_xpos, xmat=d.cam_xmat)
""" % (H, W)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Render in a child process: MUJOCO_GL must be set before mujoco is first imported."""
    pytest.importorskip("mujoco")
    tmp = tmp_path_factory.mktemp("mujoco")
    (tmp / "scene.xml").write_text(_scene_xml())
    env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
    res = subprocess.run([sys.executable, "-c", _RENDER, str(tmp / "scene.xml"), str(len(EYES)),
                          str(tmp / "depth.npz")], env=env, capture_output=True, text=True, timeout=60)
    if res.returncode != 0:
        pytest.skip(f"MuJoCo offscreen (EGL) rendering unavailable: {res.stderr.strip()[-300:]}")
    out = np.load(tmp / "depth.npz")
    fy = (H / 2) / math.tan(math.radians(FOVY) / 2)
    K = PinholeIntrinsics(fx=fy, fy=fy, cx=W / 2 - 0.5, cy=H / 2 - 0.5, width=W, height=H)
    frames = []
    for i in range(len(EYES)):
        depth = out["depth"][i].copy()
        depth[depth > 0.9 * float(out["far"])] = 0.0  # background (far plane) = no return
        T = np.eye(4)
        T[:3, :3] = out["xmat"][i].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # MuJoCo camera -> OpenCV
        T[:3, 3] = out["xpos"][i]
        frames.append(DepthFrame(torch.from_numpy(depth), K, torch.from_numpy(T), stamp=0.0, camera_id=f"c{i}"))
    return frames


def test_rendered_depth_back_projects_onto_the_surfaces(rendered):
    P = depth_to_points(rendered[0])
    assert P.shape[0] > 0.3 * W * H
    d = scene_sdf().distance(P.double())[0].abs()
    assert float(torch.quantile(d, 0.99)) < 5e-3  # depth-buffer precision


def test_esdf_from_rendered_depth_agrees_with_the_analytic_sdf(rendered):
    esdf = VoxelESDF.from_depth(rendered, (-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), voxel_size=0.02)
    X = esdf.centers().reshape(-1, 3)
    true = scene_sdf().distance(X)[0]
    band = true.abs() < esdf.band - esdf.voxel_size
    err = (esdf.values.reshape(-1).double() - true)[band].abs()
    assert float((err < esdf.voxel_size).double().mean()) >= 0.998
