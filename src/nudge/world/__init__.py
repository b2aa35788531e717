"""World models: the SDF protocol and signed distance fields.

All fields take ``points [..., 3]`` (world frame, metres) and return
``(dist [...], grad [..., 3])``, positive in free space (SPEC section 2).

- analytic primitives (``Sphere``, ``Box``, ``Capsule``, ``Cylinder``, ``HalfSpace``)
  and the base to subclass for a new one (``Primitive``, with its helpers
  ``RigidPose`` and ``ParamCache``);
- composition (``Union``, ``Transform``) and the empty world;
- voxel ESDFs (``VoxelESDF``, rebuilt per map; ``IncrementalESDF``, updated frame by
  frame): fields built from depth frames of :mod:`nudge.perception`.

The live ESDF service (ZMQ) is :mod:`nudge.world.service`; depth images, filters and
synthetic depth are :mod:`nudge.perception`.
"""

from nudge.world.base import SDF, EmptyWorld
from nudge.world.batched import ParamCache, RigidPose
from nudge.world.compose import Transform, Union
from nudge.world.primitives import Box, Capsule, Cylinder, HalfSpace, Primitive, Sphere
from nudge.world.surface import Patch
from nudge.world.voxel import VoxelESDF
from nudge.world.incremental import IncrementalESDF
from nudge.world.scene import PRIMITIVE_TYPES, load_world

__all__ = ["SDF", "EmptyWorld", "Primitive", "ParamCache", "RigidPose", "Patch", "Sphere", "Box", "Capsule",
           "Cylinder", "HalfSpace", "Union", "Transform", "VoxelESDF", "IncrementalESDF", "load_world", "PRIMITIVE_TYPES"]
