"""Faults of the ESDF builders and maps (issue 23): +inf depths are no return (never
"millimetres"), IncrementalESDF refuses bad and out-of-order stamps, caps and expires
cameras like the server and flags a blank frame, ``load`` refuses a zip bomb before
inflating it, and the field inside the grid reads grid values up to its faces."""

from __future__ import annotations

import io
import math
import zipfile

import pytest
import torch
from test_voxel_raycast import BOXES, INTR, look_at, ray_cast

from nudge.perception import DepthFrame
from nudge.world import IncrementalESDF, VoxelESDF

ORIGIN, EXTENT = (-0.2, -0.6, -0.1), (1.4, 1.2, 0.8)
T0 = torch.from_numpy(look_at((1.5, 0.0, 0.8), (0.5, 0.0, 0.2)))
DEPTH = torch.from_numpy(ray_cast(INTR, T0.numpy(), boxes=BOXES)).float()


def frame(cam="front", stamp=1.0, depth=DEPTH) -> DepthFrame:
    return DepthFrame(depth, INTR, T0, stamp=stamp, camera_id=cam)


def _mostly_no_return() -> torch.Tensor:
    d = DEPTH.clone()
    d[: int(0.7 * d.shape[0])] = math.inf  # 70 % of the pixels: no return
    return d


def test_inf_depths_are_no_return_not_millimetres():
    d = _mostly_no_return()
    got = VoxelESDF.from_depth(frame(depth=d), ORIGIN, extent=EXTENT)
    nan = d.masked_fill(torch.isinf(d), math.nan)  # NaN is the other spelling of no return
    assert torch.equal(got.values, VoxelESDF.from_depth(frame(depth=nan), ORIGIN, extent=EXTENT).values)
    assert not got.is_empty
    inc = IncrementalESDF(ORIGIN, extent=EXTENT)
    assert torch.equal(inc.update(frame(depth=d)).values, got.values)
    with pytest.raises(ValueError, match="millimetres"):  # finite depths in millimetres still caught
        VoxelESDF.from_depth(frame(depth=DEPTH * 1000), ORIGIN, extent=EXTENT)


def test_incremental_flags_a_frame_that_erases_its_camera():
    inc = IncrementalESDF(ORIGIN, extent=EXTENT)
    inc.update(frame(stamp=0.0))
    got = inc.update(frame(stamp=1.0, depth=torch.full_like(DEPTH, math.nan)))
    assert got.is_empty  # what from_depth of the latest frames says ...
    assert "without a valid pixel" in inc.last.reason and "erased" in inc.last.reason  # ... and said so
    assert inc.counters["blank"] == 1
    inc.update(frame(stamp=2.0))
    assert inc.counters["blank"] == 1 and "without a valid pixel" not in inc.last.reason


def test_incremental_rejects_out_of_order_and_badly_stamped_frames():
    inc = IncrementalESDF(ORIGIN, extent=EXTENT)
    newer = inc.update(frame(stamp=5.0))
    for stamp, what, key in ((4.0, "out of order", "out_of_order"), (math.nan, "stamp", "stamp"),
                             (-math.inf, "stamp", "stamp"), ("5", "stamp", "stamp")):
        with pytest.raises(ValueError, match=what):
            inc.update(frame(stamp=stamp, depth=torch.full_like(DEPTH, math.nan)))
        assert inc.map is newer  # the refused frame changed nothing
    assert inc.counters["out_of_order"] == 1 and inc.counters["stamp"] == 3
    assert inc.update(frame(stamp=None)) is not None  # unstamped frames stay allowed


def test_incremental_caps_and_expires_cameras_like_the_server():
    inc = IncrementalESDF(ORIGIN, extent=EXTENT, max_cameras=3, max_age=0.5)
    inc.update(frame("real", 0.0))
    for i in range(3):
        inc.update(frame(f"burst{i}", 1.0))  # the real camera's frame is 1 s behind: expired
    assert sorted(inc._frames) == ["burst0", "burst1", "burst2"] and inc.counters["expired"] == 1
    with pytest.raises(ValueError, match="max_cameras=3"):
        inc.update(frame("other", 1.1))
    assert inc.counters["cameras"] == 1
    inc.update(frame("real", 1.2))  # fused before: takes the stalest slot
    assert "real" in inc._frames and len(inc._frames) == 3 and inc.counters["evicted"] == 1
    want = VoxelESDF.from_depth([inc._frames[k] for k in inc._frames], ORIGIN, extent=EXTENT)
    assert torch.equal(inc.map.values, want.values)
    inc.update(frame("real", 3.0))  # the others are now 1.8 s behind: expired, and gone from the map
    assert list(inc._frames) == ["real"] and inc.counters["expired"] == 3
    with pytest.raises(ValueError, match="max_age"):
        inc.update(frame("late", 2.0))
    assert inc.counters["stale"] == 1


def test_load_refuses_a_zip_bomb_before_inflating_it(tmp_path):
    good = tmp_path / "good.pt"
    VoxelESDF(torch.full((4, 4, 4), 0.05), (0, 0, 0), 0.02).save(good)
    bomb = tmp_path / "bomb.pt"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info))
        prefix = src.infolist()[0].filename.split("/")[0]
        dst.writestr(f"{prefix}/data/99", b"\0" * (4 << 20), compress_type=zipfile.ZIP_DEFLATED)
    assert bomb.stat().st_size < 64 << 10  # small on disk ...
    with pytest.raises(ValueError, match=r"bomb\.pt: .* inflating to 4,194,.* max_voxels=1,000"):
        VoxelESDF.load(bomb, max_voxels=1000)  # ... 4 MiB inflated, over the 1 MiB + 8 kB budget
    assert VoxelESDF.load(good, max_voxels=1000).shape == (4, 4, 4)


def test_load_of_a_broken_zip_directory_is_a_value_error(tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("x/data.pkl", b"not a pickle")
    (tmp_path / "bad.pt").write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="bad.pt"):
        VoxelESDF.load(tmp_path / "bad.pt")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_field_inside_the_grid_reads_grid_values_up_to_its_faces(dtype):
    vs, band, n = 0.02, 0.15, 8
    values = torch.full((n, n, n), band)
    values[-1] = 0.0  # an obstacle surface through the outermost x voxel centres
    e = VoxelESDF(values, (0, 0, 0), vs, band)
    face = n * vs
    y = z = 0.5 * n * vs
    x = torch.tensor([face - 0.5 * vs, face - 0.25 * vs, face, face + 0.5 * vs, face + vs, face + 1.5 * vs,
                      face + 3 * vs], dtype=dtype)
    P = torch.stack([x, torch.full_like(x, y), torch.full_like(x, z)], -1)
    d, g = e.distance(P)
    assert d[:4].tolist() == [0.0] * 4  # on the face and half a voxel beyond: the face voxel's value
    assert 0 < float(d[4]) < band and d[5:].tolist() == pytest.approx([band] * 2)  # blend, then free
    assert g[-1].tolist() == [0.0, 0.0, 0.0]
    # the received-map path (padded in place) reads the same field
    fast = VoxelESDF._from_buffer(values.clone(), (0, 0, 0), vs, band, 1.0)
    assert torch.equal(fast.distance(P)[0], d)
