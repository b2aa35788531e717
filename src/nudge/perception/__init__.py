"""Perception: depth images in, world points out, and synthetic depth for tests and demos.

- :mod:`~nudge.perception.depth`: pinhole cameras (``PinholeIntrinsics``), one depth
  image placed in the world (``DepthFrame``), invalid-pixel filtering (``DepthFilter``,
  ``valid_depth_mask``), back-projection (``depth_to_points``, ``frames_to_points``),
  the robot self-filter (``self_filter``) and the camera-ray sign the voxel ESDF uses
  (``carve_sign``).
- :mod:`~nudge.perception.render`: depth images of any SDF by sphere tracing
  (``render_depth``) and an OpenCV look-at pose (``look_at``).

The SDFs these frames feed (``VoxelESDF.from_depth``, ``IncrementalESDF``) live in
:mod:`nudge.world`; the ZMQ service that streams them, in :mod:`nudge.world.service`.
"""

from nudge.perception.depth import (
    DepthFilter,
    DepthFrame,
    PinholeIntrinsics,
    carve_sign,
    depth_to_points,
    frames_to_points,
    self_filter,
    valid_depth_mask,
)
from nudge.perception.render import look_at, render_depth

__all__ = ["DepthFilter", "DepthFrame", "PinholeIntrinsics", "carve_sign", "depth_to_points", "frames_to_points",
           "self_filter", "valid_depth_mask", "look_at", "render_depth"]
