"""World models: the SDF protocol and analytic signed distance fields.

All fields take ``points [..., 3]`` (world frame, metres) and return
``(dist [...], grad [..., 3])``, positive in free space (SPEC section 2).
"""

from nudge.world.base import SDF, EmptyWorld
from nudge.world.compose import Transform, Union
from nudge.world.perception import (
    DepthFilter,
    DepthFrame,
    PinholeIntrinsics,
    depth_to_points,
    self_filter,
)
from nudge.world.primitives import Box, Capsule, Cylinder, HalfSpace, Primitive, Sphere
from nudge.world.render import look_at, render_depth
from nudge.world.service import DepthSender, EsdfClient, EsdfServer, LiveWorld, Snapshot
from nudge.world.surface import Patch
from nudge.world.voxel import VoxelESDF
from nudge.world.incremental import IncrementalESDF
from nudge.world.scene import PRIMITIVE_TYPES, load_world

__all__ = ["SDF", "EmptyWorld", "Primitive", "Patch", "Sphere", "Box", "Capsule", "Cylinder", "HalfSpace",
    "Union", "Transform", "VoxelESDF", "IncrementalESDF", "PinholeIntrinsics", "DepthFilter", "DepthFrame", "depth_to_points",
    "self_filter", "EsdfServer", "EsdfClient", "DepthSender", "LiveWorld", "Snapshot", "look_at", "render_depth"]
__all__ += ["load_world", "PRIMITIVE_TYPES"]
