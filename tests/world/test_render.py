"""Synthetic depth by sphere tracing, against the exact ray caster of the same scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_voxel_raycast import EYES, INTR, TARGET, ray_cast, scene_sdf
from test_voxel_raycast import look_at as look_at_reference

from nudge.world import HalfSpace, Sphere, Union
from nudge.perception import look_at, render_depth


@pytest.mark.parametrize("eye", EYES[:3])
def test_depth_matches_the_exact_ray_caster(eye):
    T = look_at(eye, TARGET)
    assert torch.allclose(T, torch.from_numpy(look_at_reference(eye, TARGET)), atol=1e-12)
    exact = torch.from_numpy(ray_cast(INTR, T.numpy()))
    depth = render_depth(scene_sdf(), INTR, T).double()
    both = (exact > 0) & (depth > 0)
    # Hits agree to float32 rounding; the only disagreements are grazing silhouette pixels.
    assert float((depth[both] - exact[both]).abs().max()) < 1e-5
    assert int(((exact > 0) != (depth > 0)).sum()) <= 0.002 * exact.numel()


def test_misses_far_range_and_camera_inside_are_no_return():
    K, T = INTR, look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    floor = HalfSpace(normal=(0.0, 0.0, 1.0), offset=0.0)
    near = render_depth(floor, K, T)
    assert float(near[K.height // 2, K.width // 2]) == pytest.approx(1.0, abs=1e-6)
    assert torch.all(render_depth(floor, K, T, max_depth=0.5) == 0)  # the floor is beyond range
    assert torch.all(render_depth(Sphere(center=(0, 0, 1.0), radius=0.3), K, T) == 0)  # inside the sphere
    for z in (5e-7, -5e-7):  # a camera within tol of a surface (either side) sees nothing, never < 0
        assert torch.all(render_depth(floor, K, look_at((0.0, 0.0, z), (0.3, 0.0, 1.0))) == 0)
    sky = render_depth(Union([floor]), K, look_at((0.0, 0.0, 1.0), (1.0, 0.0, 2.0)))
    assert bool((sky[: K.height // 4] == 0).all())  # rays going up never hit the floor


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="eye and target"):
        look_at((1, 1, 1), (1, 1, 1))
    with pytest.raises(ValueError, match="max_depth"):
        render_depth(scene_sdf(), INTR, look_at((1, 0, 1), (0, 0, 0)), max_depth=0)
    with pytest.raises(ValueError, match="T_world_camera"):
        render_depth(scene_sdf(), INTR, np.eye(3))
