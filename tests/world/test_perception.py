"""Depth -> points: back-projection against the exact ray caster, invalid-pixel filtering
(0, NaN, negative, inf, range, flying pixels), millimetre and intrinsics range checks,
segmentation masks, the robot self-filter, several cameras into one map."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_voxel_raycast import INTR, TARGET, look_at, ray_cast, scene_sdf

import nudge
from nudge.perception import (
    DepthFilter,
    DepthFrame,
    PinholeIntrinsics,
    depth_to_points,
    self_filter,
    valid_depth_mask,
)
from nudge.world import VoxelESDF

T0 = look_at((1.5, 0.0, 0.8), TARGET)


def frame(depth, **kw) -> DepthFrame:
    return DepthFrame(torch.as_tensor(depth), INTR, torch.from_numpy(T0), **kw)


@pytest.fixture(scope="module")
def depth():
    return torch.from_numpy(ray_cast(INTR, T0)).float()


def test_points_lie_on_the_surface(depth):
    P = depth_to_points(frame(depth))
    assert P.shape[0] > 0.5 * depth.numel()
    d = scene_sdf().distance(P.double())[0]
    assert float(d.abs().max()) < 1e-4  # float32 rounding only


def test_invalid_pixels_are_dropped(depth):
    flt = DepthFilter(min_depth=0.1, max_depth=3.0, flying_threshold=0.0)
    n_ok = int(valid_depth_mask(depth, INTR, flt)[1].sum())
    bad = depth.clone()
    rows = [(10, 0.0), (20, float("nan")), (30, -1.0), (40, float("inf")), (50, 3.5), (60, 0.05)]
    n_bad = 0
    for r, v in rows:
        n_bad += int(((depth[r] > 0.1) & (depth[r] <= 3.0)).sum())
        bad[r] = v
    z, valid = valid_depth_mask(bad, INTR, flt)
    assert int(valid.sum()) == n_ok - n_bad
    P = depth_to_points(frame(bad), flt)
    assert P.shape[0] == n_ok - n_bad and torch.isfinite(P).all()


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("stride", [1, 2])
def test_strict_filter_raises_on_nonfinite_depth(depth, value, stride):
    valid = valid_depth_mask(depth, INTR)[1]
    r, c = (valid[:, 2:-2] & valid[:, 1:-3] & valid[:, 3:-1]).nonzero()[len(valid) // 2].tolist()
    bad = depth.clone()
    bad[r, c + 1:c + 4] = value  # three valid pixels in a row
    strict = DepthFilter(nonfinite="raise")
    with pytest.raises(ValueError, match=r"depth has 3 non-finite .*nonfinite='drop'"):
        depth_to_points(frame(bad), strict, stride=stride) if stride == 1 else \
            VoxelESDF.from_depth(frame(bad), (0, -0.5, 0), extent=(1, 1, 1), depth_filter=strict, stride=stride)
    # Finite depth passes the strict filter unchanged; the default drops the bad pixels.
    assert torch.equal(depth_to_points(frame(depth), strict), depth_to_points(frame(depth)))
    assert depth_to_points(frame(bad)).shape[0] == depth_to_points(frame(depth)).shape[0] - 3


def test_nonfinite_option_is_checked():
    with pytest.raises(ValueError, match="nonfinite must be 'drop' or 'raise'"):
        DepthFilter(nonfinite="ignore")


@pytest.mark.parametrize("fill", [0.0, float("nan"), -0.5, 10.0])
def test_all_invalid_depth_gives_an_empty_map(fill):
    d = torch.full((INTR.height, INTR.width), fill)
    assert depth_to_points(frame(d)).shape == (0, 3)
    e = VoxelESDF.from_depth(frame(d), (0, -0.5, 0), extent=(1, 1, 1))
    assert e.is_empty


def test_no_frames_give_an_empty_map():
    e = VoxelESDF.from_depth([], (0, 0, 0), (4, 4, 4))
    assert e.is_empty and e.stamp is None


def test_flying_pixels_at_depth_edges_are_removed():
    d = torch.full((INTR.height, INTR.width), 2.0)
    d[:, 160:] = 1.0  # a foreground step
    d[:, 159] = 1.5  # smeared pixel between the two
    z, valid = valid_depth_mask(d, INTR, DepthFilter(flying_threshold=0.05))
    assert not valid[:, 159].any()
    assert valid[:, :158].all() and valid[:, 161:].all()
    # A tilted plane (smooth, 2% per pixel) keeps every pixel.
    plane = 1.0 + 0.002 * torch.arange(INTR.width).float().expand(INTR.height, -1)
    assert valid_depth_mask(plane, INTR, DepthFilter(flying_threshold=0.05))[1].all()


def test_millimetre_depth_is_detected_and_depth_scale_fixes_it(depth):
    mm = (depth * 1000).to(torch.int32).numpy().astype(np.uint16)
    with pytest.raises(ValueError, match="millimetres"):
        depth_to_points(frame(torch.from_numpy(mm.astype(np.int32))))
    P = depth_to_points(frame(torch.from_numpy(mm.astype(np.int32))), DepthFilter(depth_scale=0.001))
    assert float(scene_sdf().distance(P.double())[0].abs().max()) < 2e-3  # 1 mm quantisation


@pytest.mark.parametrize("kw, match", [
    (dict(fx=-300.0), "fx, fy must be > 0"),
    (dict(fx=float("nan")), "finite"),
    (dict(cx=500.0), "principal point"),
    (dict(fx=0.0019, fy=0.0019), "field of view"),  # focal length in metres
    (dict(fx=1e6, fy=1e6), "field of view"),
    (dict(width=0), "positive integers"),
])
def test_bad_intrinsics_raise(kw, match):
    args = dict(fx=320.0, fy=320.0, cx=159.5, cy=119.5, width=320, height=240)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        PinholeIntrinsics(**args)


def test_depth_shape_and_pose_are_checked(depth):
    with pytest.raises(ValueError, match="depth must have shape"):
        depth_to_points(frame(depth[:100]))
    bad_T = torch.eye(4, dtype=torch.float64)
    bad_T[0, 0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        depth_to_points(DepthFrame(depth, INTR, bad_T))


def test_masks_and_labels_exclude_pixels(depth):
    n_all = depth_to_points(frame(depth)).shape[0]
    exclude = torch.zeros_like(depth, dtype=torch.bool)
    exclude[:, :100] = True
    n_kept = int((valid_depth_mask(depth, INTR)[1] & ~exclude).sum())
    assert depth_to_points(frame(depth, exclude=exclude)).shape[0] == n_kept < n_all
    labels = torch.zeros_like(depth, dtype=torch.int64)
    labels[:, :100], labels[:50] = 3, 7  # robot = 3, table = 7
    P = depth_to_points(frame(depth, labels=labels, exclude_labels=(3, 7)))
    keep = valid_depth_mask(depth, INTR)[1] & (labels == 0)
    assert P.shape[0] == int(keep.sum())


def test_self_filter_removes_points_inside_the_robot():
    robot = nudge.load_robot("panda")
    q = torch.tensor([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8], dtype=torch.float64)
    c = robot.sphere_centers(q).float()
    r = robot.sphere_radii.float()
    g = torch.Generator().manual_seed(0)
    dirs = torch.nn.functional.normalize(torch.randn(c.shape[0], 3, generator=g), dim=-1)
    on_robot = c + dirs * (r[:, None] + 0.01)  # 1 cm outside each sphere: inside the 2 cm margin
    far = torch.tensor([[2.0, 2.0, 2.0], [-1.0, 0.5, 0.1]])
    kept = self_filter(torch.cat((on_robot, far)), robot, q, margin=0.02)
    assert torch.equal(kept, far)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([5.0, 0.0, 0.0])  # robot base moved away: nothing is removed
    assert self_filter(on_robot, robot, q, T_world_base=T).shape[0] == on_robot.shape[0]


def test_self_filter_in_from_depth(depth):
    robot = nudge.load_robot("panda")
    q = torch.zeros(robot.n_q, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([0.55, 0.15, 0.0])  # base under the 8 cm sphere obstacle
    plain = VoxelESDF.from_depth(frame(depth), (-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8))
    filt = VoxelESDF.from_depth(frame(depth), (-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), robot=robot, q=q,
                                T_world_base=T)
    # Only removes surface: |phi| grows where the robot was. It never shrinks by more than the
    # sample spacing (a voxel whose site was removed keeps another of its samples, which can be a
    # little nearer to a neighbour than the removed one was).
    change = filt.values.abs() - plain.values.abs()
    assert float(change.min()) > -0.01 and int((change < -1e-6).sum()) < 0.02 * int((change > 1e-6).sum())
    assert int((change > 1e-6).sum()) > 100


def test_each_frame_is_self_filtered_at_its_own_joints(depth):
    robot = nudge.load_robot("panda")
    q_here = torch.zeros(robot.n_q, dtype=torch.float64)
    q_away = q_here.clone()
    q_away[0] = math.pi  # swung round behind its base, away from the obstacle
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([0.55, 0.15, 0.0])  # base under the 8 cm sphere obstacle
    kw = dict(origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8), robot=robot, T_world_base=T)
    at_here = VoxelESDF.from_depth(frame(depth), q=q_here, **kw)
    at_away = VoxelESDF.from_depth(frame(depth), q=q_away, **kw)
    assert not torch.equal(at_here.values, at_away.values)  # the joints matter in this scene
    # Camera A captured at q_here; camera B (newer, every pixel masked) at q_away.
    a = frame(depth, camera_id="A", stamp=1.0, q=q_here)
    b = frame(depth, camera_id="B", stamp=2.0, q=q_away, exclude=torch.ones_like(depth, dtype=torch.bool))
    fused = VoxelESDF.from_depth([a, b], q=q_away, **kw)  # the builder's q only for frames without one
    assert torch.equal(fused.values, at_here.values)


def test_flying_pixels_in_a_single_row_image():
    K = PinholeIntrinsics(fx=40.0, fy=0.3, cx=4.5, cy=0.0, width=10, height=1)
    row = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.5, 2.0, 2.0, 2.0, 2.0, 2.0]])
    valid = valid_depth_mask(row, K, DepthFilter(flying_threshold=0.05))[1][0]
    assert valid.tolist() == [True, True, True, False, False, False, True, True, True, True]


def test_uint16_and_bool_labels_and_flipped_numpy_images(depth):
    labels = torch.zeros(depth.shape, dtype=torch.int64)
    labels[:, :100] = 3
    ref = depth_to_points(frame(depth, labels=labels, exclude_labels=(3,)))
    for lab in (labels.numpy().astype(np.uint16), torch.from_numpy(labels.numpy().astype(np.uint16)),
                labels.to(torch.uint8), labels.numpy().astype(np.uint32)):
        assert torch.equal(depth_to_points(frame(depth, labels=lab, exclude_labels=(3,))), ref)
    flags = labels == 3
    assert torch.equal(depth_to_points(frame(depth, labels=flags, exclude_labels=(True,))), ref)
    # A depth image flipped twice with numpy (negative strides) is the original image.
    flipped = np.ascontiguousarray(depth.numpy()[::-1])[::-1]
    assert torch.equal(depth_to_points(DepthFrame(flipped, INTR, torch.from_numpy(T0))), depth_to_points(frame(depth)))


@pytest.mark.parametrize("stride", [0, -1, 321])
def test_bad_strides_raise(depth, stride):
    with pytest.raises(ValueError, match="stride must be 'auto' or an integer"):
        VoxelESDF.from_depth(frame(depth), (0, -0.5, 0), extent=(1, 1, 1), stride=stride)


def test_several_cameras_fill_one_map():
    fr = [DepthFrame(torch.from_numpy(ray_cast(INTR, look_at(e, TARGET))).float(), INTR,
                     torch.from_numpy(look_at(e, TARGET)), stamp=float(i)) for i, e in
          enumerate([(1.5, 0.0, 0.8), (-0.4, 0.1, 0.9)])]
    kw = dict(origin=(-0.2, -0.6, -0.1), extent=(1.4, 1.2, 0.8))
    one = VoxelESDF.from_depth(fr[0], **kw)
    both = VoxelESDF.from_depth(fr, **kw)
    assert int((both.values < one.values - 1e-6).sum()) > 100  # the second view adds surfaces
    assert both.stamp == 1.0
    # A point behind the sphere seen from camera 0 only is resolved by camera 1.
    X = both.centers().reshape(-1, 3)
    true = scene_sdf().distance(X)[0]
    sel = true.abs() < 0.08
    err_one = (one.values.reshape(-1).double() - true)[sel].abs()
    err_both = (both.values.reshape(-1).double() - true)[sel].abs()
    assert float((err_both < 0.02).double().mean()) > float((err_one < 0.02).double().mean())


def test_frames_must_be_depth_frames():
    with pytest.raises(ValueError, match="DepthFrame"):
        VoxelESDF.from_depth([np.zeros((4, 4))], (0, 0, 0), (4, 4, 4))


def test_depth_filter_validates():
    with pytest.raises(ValueError):
        DepthFilter(min_depth=2.0, max_depth=1.0)
    with pytest.raises(ValueError):
        DepthFilter(depth_scale=0.0)
    assert math.isclose(DepthFilter(depth_scale=0.001).depth_scale, 0.001)
