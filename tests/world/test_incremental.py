"""IncrementalESDF: every update equals VoxelESDF.from_depth of the latest frames, bit for
bit, while recomputing only a box around what changed."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_voxel_raycast import BOXES, INTR, SPHERES, look_at, ray_cast

from nudge.perception import DepthFrame
from nudge.world import IncrementalESDF, VoxelESDF

ORIGIN, EXTENT, VS, BAND = (-0.2, -0.6, -0.1), (1.4, 1.2, 0.8), 0.02, 0.10
EYES = {"front": (1.5, 0.0, 0.8), "side": (0.5, 1.2, 0.7)}


def view(cam: str, spheres, stamp: float, boxes=BOXES, exclude=None) -> DepthFrame:
    T = look_at(EYES[cam], (0.5, 0.0, 0.2))
    return DepthFrame(torch.from_numpy(ray_cast(INTR, T, spheres=spheres, boxes=boxes)).float(), INTR,
                      torch.from_numpy(T), stamp=stamp, camera_id=cam, exclude=exclude)


def moving(t: float):
    """The scene with its first sphere moved ``t`` metres along y."""
    (c, r), rest = SPHERES[0], SPHERES[1:]
    return [((c[0], c[1] + t, c[2]), r)] + rest


@pytest.mark.parametrize("method", ["edt", "splat"])
def test_each_update_equals_a_full_rebuild(method):
    inc = IncrementalESDF(ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND, method=method)
    latest = {}
    seq = [view("front", moving(0.0), 0.0), view("side", moving(0.0), 0.1), view("front", moving(0.03), 0.2),
           view("front", moving(0.03), 0.3), view("side", moving(0.06), 0.4), view("front", moving(0.10), 0.5),
           view("front", moving(0.10), 0.6, boxes=BOXES[1:])]  # the floating box removed
    fractions = []
    for f in seq:
        latest[f.camera_id] = f
        got = inc.update(f)
        want = VoxelESDF.from_depth(list(latest.values()), ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND,
                                    method=method)
        assert torch.equal(got.values, want.values), (f.camera_id, inc.last)
        assert (got.stamp, got.oldest_stamp) == (want.stamp, want.oldest_stamp)
        fractions.append(inc.last.fraction)
    assert inc.last.full is False
    assert fractions[0] == 1.0 and fractions[1] == 1.0  # a new camera rebuilds the grid
    assert fractions[3] == 0.0 and inc.map is got  # the same image again: nothing recomputed
    assert 0 < fractions[2] < 0.6  # a 3 cm move of one sphere: a part of the grid


def test_masks_and_moved_cameras():
    inc = IncrementalESDF(ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND)
    f0 = view("front", moving(0.0), 0.0)
    inc.update(f0)
    ex = torch.zeros(INTR.height, INTR.width, dtype=torch.bool)
    ex[100:140, 150:200] = True  # a mask appears: those pixels say nothing any more
    f1 = view("front", moving(0.0), 1.0, exclude=ex)
    got = inc.update(f1)
    assert torch.equal(got.values, VoxelESDF.from_depth([f1], ORIGIN, extent=EXTENT).values)
    assert not inc.last.full and 0 < inc.last.fraction < 1
    T = look_at((1.4, 0.1, 0.8), (0.5, 0.0, 0.2))  # the camera moved: a full rebuild, said so
    f2 = DepthFrame(torch.from_numpy(ray_cast(INTR, T)).float(), INTR, torch.from_numpy(T), stamp=2.0,
                    camera_id="front")
    got = inc.update(f2)
    assert inc.last.full and "moved" in inc.last.reason
    assert torch.equal(got.values, VoxelESDF.from_depth([f2], ORIGIN, extent=EXTENT).values)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="band"):
        IncrementalESDF(ORIGIN, extent=EXTENT, voxel_size=0.02, band=0.01)
    with pytest.raises(ValueError, match="margin"):
        IncrementalESDF(ORIGIN, extent=EXTENT, margin=-1.0)
    with pytest.raises(ValueError, match="DepthFrame"):
        IncrementalESDF(ORIGIN, extent=EXTENT).update(np.zeros((240, 320)))


@pytest.mark.parametrize("method", ["edt", "splat"])
def test_an_all_invalid_frame_and_a_margin(method):
    latest = {}
    inc = IncrementalESDF(ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND, method=method, margin=0.05)
    blank = view("front", moving(0.0), 1.0)
    blank = DepthFrame(torch.zeros_like(blank.depth), blank.intrinsics, blank.T_world_camera, stamp=1.0,
                       camera_id="front")
    for f in (view("front", moving(0.0), 0.0), blank, view("front", moving(0.05), 2.0)):
        latest[f.camera_id] = f
        got = inc.update(f)
        want = VoxelESDF.from_depth(list(latest.values()), ORIGIN, extent=EXTENT, voxel_size=VS, band=BAND,
                                    method=method, margin=0.05)
        assert torch.equal(got.values, want.values)
        assert float(got.values.min()) >= -BAND - 1e-7  # the margin keeps the constructor's range
