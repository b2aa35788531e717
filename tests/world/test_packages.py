"""Package boundaries: ``nudge.world`` holds the SDFs only; perception (depth, filters,
synthetic depth) is ``nudge.perception``; the ZMQ service is ``nudge.world.service`` and
is not imported (nor is zmq) by ``import nudge`` or ``import nudge.world``."""

from __future__ import annotations

import subprocess
import sys

import nudge.perception
import nudge.world
import nudge.world.service


def test_importing_nudge_world_imports_neither_the_service_nor_zmq():
    code = ("import sys, nudge, nudge.world, nudge.perception; "
            "print(sorted(m for m in sys.modules if m == 'zmq' or m.startswith(('zmq.', 'nudge.world.service'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_each_package_exports_its_own_kind_of_thing():
    sdf_side = {"SDF", "EmptyWorld", "Primitive", "ParamCache", "RigidPose", "Patch", "Sphere", "Box", "Capsule",
                "Cylinder", "HalfSpace", "Union", "Transform", "VoxelESDF", "IncrementalESDF", "load_world", "PRIMITIVE_TYPES"}
    assert set(nudge.world.__all__) == sdf_side
    assert {"DepthFrame", "DepthFilter", "PinholeIntrinsics", "depth_to_points", "self_filter", "render_depth",
            "look_at"} <= set(nudge.perception.__all__)
    assert set(nudge.world.service.__all__) == {"DepthSender", "EsdfClient", "EsdfServer", "LiveWorld", "Snapshot"}
    for module in (nudge.world, nudge.perception, nudge.world.service):
        assert all(hasattr(module, name) for name in module.__all__)
