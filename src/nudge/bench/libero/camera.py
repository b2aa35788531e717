"""One metric-depth view of the LIBERO scene, its masks, and the ESDF built from it.

**Camera frames.** MuJoCo cameras look along their local -z with y up; ``nudge.world``
uses the OpenCV convention (x right, y down, z forward, depth = z in metres). So
``T_world_camera = [cam_xmat @ diag(1, -1, -1), cam_xpos]``. Intrinsics are MuJoCo's
own: square pixels, ``f = (H / 2) / tan(fovy / 2)``, principal point at the image centre
``((W - 1) / 2, (H - 1) / 2)`` in pixel-index coordinates (pixel ``(u, v)``'s centre at
integer ``u, v``).

**Depth.** Two backends give the same metric z-depth (tests compare them):

* ``"renderer"``: ``mujoco.Renderer`` (OpenGL; ``MUJOCO_GL=egl``) with collision geoms
  (group 0) and all sites hidden, so only visual meshes are seen, as by a real camera.
  Segmentation comes from a second pass of the same scene.
* ``"raycast"``: ``mj_multiRay`` through every pixel centre, visual groups 1-5 only
  (no OpenGL); the hit geom id is the segmentation.

Pixels with no return (the far plane, no hit) are 0.

**Labels** (:data:`LABELS`): per pixel, from the geom seen: ``robot`` (bodies
``robot0_*``, ``gripper0_*``, ``mount0_*``), ``target`` (the task's object), ``basket``,
``support`` (the floor and the room: geoms of the world and floor bodies; LIBERO-Object
has no table, the objects stand on the floor), ``obstacle`` (our spheres), ``other``
(the other grocery items), ``none``. :data:`EXCLUDE` (robot, target, basket, support) is
the paper's mask: everything else, the other items included, is an obstacle.

**ESDF.** :func:`esdf_from_view` calls ``nudge.world.VoxelESDF.from_depth`` on the view
(2 cm voxels over :data:`WORKSPACE_ORIGIN` / :data:`WORKSPACE_EXTENT`, world frame),
in the world frame or, with ``frame="base"``, in the robot's base frame (the frame
``CollisionCost`` queries), optionally self-filtered at the robot's joints.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch

LABELS = {"none": 0, "robot": 1, "target": 2, "basket": 3, "support": 4, "obstacle": 5, "other": 6}
EXCLUDE = (LABELS["robot"], LABELS["target"], LABELS["basket"], LABELS["support"])
ROBOT_BODY_PREFIXES = ("robot0_", "gripper0_", "mount0_")
SUPPORT_BODIES = ("world", "floor")
WORKSPACE_ORIGIN = (-0.5, -0.5, 0.0)
WORKSPACE_EXTENT = (0.9, 1.0, 0.7)
BACKENDS = ("renderer", "raycast")


@dataclass
class CameraView:
    """One capture: ``depth [H, W]`` float32 metres (0 = no return), ``labels [H, W]``
    int16 (:data:`LABELS`), ``rgb [H, W, 3]`` uint8 or None, ``intrinsics``,
    ``T_world_camera [4, 4]`` float64 (OpenCV camera frame), ``camera`` name."""

    depth: np.ndarray
    labels: np.ndarray
    rgb: np.ndarray | None
    intrinsics: object
    T_world_camera: np.ndarray
    camera: str

    def frame(self, stamp: float | None = None, q=None, T_world_frame: np.ndarray | None = None):
        """A ``nudge.perception.DepthFrame`` with the :data:`EXCLUDE` mask; ``T_world_frame``
        re-expresses the camera pose in another frame (e.g. ``inv(T_world_base)``)."""
        from nudge.perception import DepthFrame

        T = self.T_world_camera if T_world_frame is None else T_world_frame @ self.T_world_camera
        return DepthFrame(torch.from_numpy(self.depth), self.intrinsics, torch.from_numpy(T), stamp=stamp,
                          labels=torch.from_numpy(self.labels), exclude_labels=EXCLUDE, camera_id=self.camera,
                          q=None if q is None else torch.as_tensor(q, dtype=torch.float64))


def geom_labels(model, target_body: str, basket_body: str, obstacle_geoms=()) -> np.ndarray:
    """``[ngeom]`` int16 label of every geom (module doc); bodies are matched by subtree."""
    from .mujoco_util import body_id, body_name, in_subtree

    tb, bb = body_id(model, target_body), body_id(model, basket_body)
    obstacles = set(int(x) for x in obstacle_geoms)
    lab = np.full(model.ngeom, LABELS["other"], dtype=np.int16)
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        name = body_name(model, b)
        if g in obstacles:
            lab[g] = LABELS["obstacle"]
        elif name.startswith(ROBOT_BODY_PREFIXES):
            lab[g] = LABELS["robot"]
        elif in_subtree(model, b, tb):
            lab[g] = LABELS["target"]
        elif in_subtree(model, b, bb):
            lab[g] = LABELS["basket"]
        elif name in SUPPORT_BODIES or b == 0:
            lab[g] = LABELS["support"]
    return lab


def camera_names(model) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


class DepthCamera:
    """Renders :class:`CameraView` s of one camera of a compiled model (module doc).

    ``geom_label [ngeom]`` from :func:`geom_labels`; ``backend`` one of :data:`BACKENDS`.
    Raises ``ValueError`` for a camera the model does not have (naming the ones it has).
    """

    def __init__(self, model, camera: str = "agentview", width: int = 128, height: int = 128,
                 geom_label: np.ndarray | None = None, backend: str = "renderer") -> None:
        import mujoco

        from nudge.perception import PinholeIntrinsics

        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, str(camera))
        if cid < 0:
            raise ValueError(f"camera {camera!r} is not in the model; cameras: {camera_names(model)}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown depth backend {backend!r}; valid: {list(BACKENDS)}")
        if int(width) < 8 or int(height) < 8:
            raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
        self.model, self.camera, self.cid, self.backend = model, str(camera), cid, backend
        self.width, self.height = int(width), int(height)
        self.geom_label = geom_label if geom_label is not None else np.full(model.ngeom, LABELS["other"], np.int16)
        f = 0.5 * self.height / np.tan(np.deg2rad(float(model.cam_fovy[cid])) / 2)
        self.intrinsics = PinholeIntrinsics(float(f), float(f), (self.width - 1) / 2, (self.height - 1) / 2,
                                            self.width, self.height)
        self._renderer = None
        if backend == "renderer":
            gl = model.vis.global_
            gl.offwidth, gl.offheight = max(int(gl.offwidth), self.width), max(int(gl.offheight), self.height)
            self._renderer = mujoco.Renderer(model, self.height, self.width)
            # free the GL context before interpreter teardown (EGL is gone by then)
            self._finalizer = weakref.finalize(self, self._renderer.close)
            self._opt = mujoco.MjvOption()
            self._opt.geomgroup[0] = 0  # collision geoms
            self._opt.sitegroup[:] = 0
            self._far = 0.99 * float(model.vis.map.zfar) * float(model.stat.extent)
        else:
            u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
            K = self.intrinsics
            self._dir_cv = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, dtype=float)], -1)
            self._dir_cv = self._dir_cv.reshape(-1, 3)
            self._groups = np.array([0, 1, 1, 1, 1, 1], dtype=np.uint8)

    def T_world_camera(self, data) -> np.ndarray:
        """``[4, 4]`` the camera's pose, OpenCV frame (module doc)."""
        T = np.eye(4)
        T[:3, :3] = data.cam_xmat[self.cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = data.cam_xpos[self.cid]
        return T

    def render(self, data, rgb: bool = False) -> CameraView:
        """Depth and labels (and RGB with ``rgb=True``, renderer backend only) at the
        current state (positions from the last ``mj_forward`` / step)."""
        T = self.T_world_camera(data)
        if self.backend == "renderer":
            r = self._renderer
            r.update_scene(data, camera=self.cid, scene_option=self._opt)
            r.enable_depth_rendering()
            depth = np.array(r.render(), dtype=np.float32)
            r.disable_depth_rendering()
            depth[depth >= self._far] = 0.0
            r.enable_segmentation_rendering()
            seg = r.render()
            r.disable_segmentation_rendering()
            import mujoco

            gid = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
            image = np.array(r.render(), dtype=np.uint8) if rgb else None
        else:
            import mujoco

            n = self._dir_cv.shape[0]
            vec = self._dir_cv @ T[:3, :3].T
            vec = vec / np.linalg.norm(vec, axis=1, keepdims=True)
            gid = np.zeros(n, dtype=np.int32)
            dist = np.zeros(n, dtype=np.float64)
            mujoco.mj_multiRay(self.model, data, T[:3, 3].copy(), vec.reshape(-1).copy(), self._groups, 1, -1,
                               gid, dist, None, n, 1e3)
            depth = np.where(gid >= 0, dist / np.linalg.norm(self._dir_cv, axis=1), 0.0)
            depth = depth.reshape(self.height, self.width).astype(np.float32)
            gid = gid.reshape(self.height, self.width)
            if rgb:
                raise ValueError("the raycast backend renders no RGB; use backend='renderer'")
            image = None
        labels = np.where(gid >= 0, self.geom_label[np.clip(gid, 0, None)], LABELS["none"]).astype(np.int16)
        depth[labels == LABELS["none"]] = 0.0
        return CameraView(depth, labels, image, self.intrinsics, T, self.camera)

    def close(self) -> None:
        if self._renderer is not None:
            self._finalizer()
            self._renderer = None


def esdf_from_view(view: CameraView, *, origin=WORKSPACE_ORIGIN, extent=WORKSPACE_EXTENT, voxel_size: float = 0.02,
                   frame: str = "world", T_world_base: np.ndarray | None = None, robot=None, q=None,
                   **kwargs):
    """``VoxelESDF.from_depth`` of one view, masked by :data:`EXCLUDE` (module doc).

    ``origin`` / ``extent``: the grid in the *world* frame. ``frame="base"`` builds the
    map in the robot's base frame (needs ``T_world_base``, a translation as in
    LIBERO-Object; the grid is the same box, shifted). With ``robot`` and ``q`` the
    points inside the robot's spheres are removed (self-filter). Other keywords go to
    ``from_depth`` (``band``, ``method``, ``stride``, ...).
    """
    from nudge.world import VoxelESDF

    origin = np.asarray(origin, dtype=np.float64)
    if frame == "world":
        T_frame_world = None
        T_frame_base = T_world_base
    elif frame == "base":
        if T_world_base is None:
            raise ValueError("frame='base' needs T_world_base")
        T_world_base = np.asarray(T_world_base, dtype=np.float64)
        if np.abs(T_world_base[:3, :3] - np.eye(3)).max() > 1e-9:
            raise ValueError("frame='base' needs a base frame aligned with the world (T_world_base a translation)")
        T_frame_world = np.linalg.inv(T_world_base)
        origin = origin - T_world_base[:3, 3]
        T_frame_base = None
    else:
        raise ValueError(f"frame must be 'world' or 'base', got {frame!r}")
    fr = view.frame(T_world_frame=T_frame_world)
    if robot is not None and q is not None:
        kwargs.update(robot=robot, q=torch.as_tensor(q, dtype=torch.float64),
                      T_world_base=None if T_frame_base is None else torch.as_tensor(T_frame_base))
    return VoxelESDF.from_depth([fr], origin=tuple(origin), extent=tuple(extent), voxel_size=voxel_size, **kwargs)
