"""Incremental ESDF: a live map that recomputes only where a new depth frame changed.

:class:`IncrementalESDF` keeps the latest frame of every camera and the map built from
them. ``update(frame)`` returns exactly the snapshot ``VoxelESDF.from_depth(latest frames,
same arguments)`` would return (bit for bit; tested), but recomputes only a box of the
grid around what changed:

- *Changed pixels.* The new frame is compared pixel by pixel with the previous frame of
  its camera: a pixel changed when its world point changed (depth, validity, masks, the
  robot self-filter) or when what it says for carving changed (validity or depth).
- *Distances.* A site influences voxels at most :func:`~nudge.world.distance_transform.reach`
  voxels away along each axis, so every voxel whose distance can change lies in the box
  ``D`` of the changed pixels' old and new points grown by that reach.
- *Signs.* Only band voxels carry a sign, and a band voxel's sign depends on the pixel it
  projects to. A voxel that is in the band now but was not before changed its distance
  (it is in ``D``); so ``C``, the box of the previous map's band voxels that project onto
  a pixel whose carving changed, holds every other voxel whose sign can flip.
- The recomputed box is ``T = D u C`` (one axis-aligned box). The transform runs on ``T``
  grown by the reach, with the points inside it (so ``T``'s values are exact), and ``T``
  is written into a copy of the previous values.

Frames are kept and dropped as the live server keeps them (:mod:`nudge.world.cameras`):
a stamp must be a finite number of seconds or None (unstamped), a frame older than its
camera's kept frame is out of order, at most ``max_cameras`` cameras are kept (a camera
kept before is never locked out), and with ``max_age`` frames more than ``max_age``
seconds behind the newest are dropped (their camera's obstacles go with them). Refused
frames raise ``ValueError`` and leave the map as it was; :attr:`IncrementalESDF.counters`
counts them. A frame without one valid pixel (all NaN, all zero) erases what its camera
saw, as ``VoxelESDF.from_depth`` would; the update says so in ``last.reason`` and
``counters["blank"]``.

A camera whose pose, intrinsics, pixel stride or image size changed, or a first frame,
rebuilds the whole grid. With a static camera and a small moving object the box is a
small part of the grid; when the whole view changes (a moving camera), nothing is saved.
:attr:`IncrementalESDF.last` reports what the last update recomputed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from nudge.world.cameras import CameraSlots, check_stamp
from nudge.world.distance_transform import reach, voxelize
from nudge.perception.depth import (DepthFilter, DepthFrame, _check_T, frames_to_points, project_to_pixels,
                                    voxel_centres)
from nudge.world.voxel import (
    DEFAULT_MAX_VOXELS,
    VoxelESDF,
    _check_margin,
    _check_origin,
    grid_shape,
    signed_from_frames,
)

__all__ = ["IncrementalESDF", "UpdateInfo"]


@dataclass(frozen=True)
class UpdateInfo:
    """What one :meth:`IncrementalESDF.update` recomputed.

    ``region``: voxel index bounds ``(lo, hi)`` written (``None``: nothing changed);
    ``voxels``: how many voxels that box holds, ``fraction`` of the grid; ``full``: the
    whole grid was rebuilt, with ``reason``.
    """

    region: tuple | None
    voxels: int
    fraction: float
    full: bool
    reason: str


class IncrementalESDF:
    """A map over a fixed grid from the latest depth frame of every camera (module doc).

    Args: those of :meth:`VoxelESDF.from_depth` (``origin``, ``shape`` or ``extent``,
    ``voxel_size``, ``band``, ``depth_filter``, ``robot`` / ``T_world_base`` /
    ``self_margin``, ``stride``, ``method``, ``margin``, ``max_voxels``, ``device``) except
    ``q``: with a ``robot``, each frame is self-filtered at its own ``DepthFrame.q`` (the
    joints at capture time); a frame without ``q`` is not self-filtered. ``max_cameras``
    (default 16, the server's) and ``max_age`` (seconds behind the newest frame, default
    None: frames never expire; the server's is 0.5) as :mod:`nudge.world.cameras` says.

    :attr:`counters`: ``"blank"`` frames without a valid pixel (fused: they erase what
    their camera saw), refused frames by reason (``"stamp"``, ``"out_of_order"``,
    ``"cameras"``, ``"stale"``: more than ``max_age`` behind the newest kept frame), and cameras dropped from the kept set (``"expired"``, ``"evicted"``).
    """

    def __init__(self, origin: Sequence[float], shape: Sequence[int] | None = None, voxel_size: float = 0.02, *,
                 extent: Sequence[float] | None = None, band: float = 0.10, depth_filter: DepthFilter | None = None,
                 robot=None, T_world_base=None, self_margin: float = 0.02, stride: int | str = "auto",
                 method: str = "auto", margin: float = 0.0, max_voxels: int = DEFAULT_MAX_VOXELS,
                 device: torch.device | str | None = None, max_cameras: int = 16,
                 max_age: float | None = None) -> None:
        self.slots = CameraSlots(max_cameras, max_age)
        self.counters = {"blank": 0, "stamp": 0, "out_of_order": 0, "cameras": 0, "stale": 0, "expired": 0, "evicted": 0}
        self.shape = grid_shape(shape, extent, voxel_size, max_voxels)
        self.origin = _check_origin(origin)
        self.voxel_size = float(voxel_size)
        if not (math.isfinite(float(band)) and band >= voxel_size):
            raise ValueError(f"band must be a finite number of metres >= voxel_size, got {band!r}")
        self.band = float(band)
        self.margin = _check_margin(margin, band)
        self.filter = depth_filter or DepthFilter()
        self.robot, self.T_world_base, self.self_margin = robot, T_world_base, self_margin
        self.stride, self.method, self.max_voxels, self.device = stride, method, max_voxels, device
        self._org = torch.tensor(self.origin, dtype=torch.float64)
        self._reach = reach(self.band / self.voxel_size)
        self._frames: dict[str, DepthFrame] = {}
        self._dense: dict[str, tuple[torch.Tensor, tuple]] = {}  # camera -> (points [h*w, 3], (z, valid, s))
        self.map: VoxelESDF | None = None
        self.last: UpdateInfo | None = None

    # ------------------------------------------------------------------ helpers
    def _box(self) -> tuple[list[float], list[float]]:
        lo = list(self.origin)
        return lo, [o + n * self.voxel_size for o, n in zip(lo, self.shape)]

    def _points(self, frame: DepthFrame) -> tuple[torch.Tensor, tuple]:
        pts, masks = frames_to_points([frame], self.filter, stride=self.stride, voxel_size=self.voxel_size,
                                      robot=self.robot, T_world_base=self.T_world_base,
                                      self_margin=self.self_margin, device=self.device, box=self._box())
        return pts, masks[0]

    def _voxel_box(self, P: torch.Tensor, grow: int):
        """Voxel bounds ``(lo, hi)`` of the rows of ``P [N, 3]`` (world) inside the grid, grown
        by ``grow`` and clipped to the grid, or None when there are none."""
        _, _, ijk, keep = voxelize(P, self._org, self.shape, self.voxel_size)  # the transforms' own voxels
        ijk = ijk[keep]
        if ijk.shape[0] == 0:  # only points outside the grid: they are no sites
            return None
        lo = [max(0, int(v) - grow) for v in ijk.amin(0).tolist()]
        hi = [min(n, int(v) + 1 + grow) for v, n in zip(ijk.amax(0).tolist(), self.shape)]
        return lo, hi

    def _changed_region(self, old: DepthFrame, new: DepthFrame, P_old, m_old, P_new, m_new):
        """``(lo, hi)`` voxel bounds to recompute, None (nothing changed), or "full"."""
        (z_o, v_o, s_o), (z_n, v_n, s_n) = m_old, m_new
        same_camera = (old.intrinsics == new.intrinsics and s_o == s_n and z_o.shape == z_n.shape
                       and torch.equal(_check_T(old.T_world_camera), _check_T(new.T_world_camera)))
        if not same_camera:
            return "full"
        moved = ~((P_old == P_new) | (P_old.isnan() & P_new.isnan())).all(-1)  # [h*w] world point changed
        zo, zn = z_o.reshape(-1).to(torch.float32), z_n.reshape(-1).to(torch.float32)
        vo, vn = v_o.reshape(-1), v_n.reshape(-1)
        carve = (vo != vn) | (vo & (zo != zn))  # what the pixel says for carving changed
        boxes = []
        if bool(moved.any()):
            boxes.append(self._voxel_box(torch.cat((P_old[moved], P_new[moved])), self._reach))
        if bool(carve.any()):  # the previous map's band voxels that project onto such a pixel
            ijk = (self.map.values < self.band).nonzero()
            pix, _ = project_to_pixels(voxel_centres(ijk, self._org, self.voxel_size), new, s_n, tuple(v_n.shape))
            hit = ijk[torch.cat((carve, carve.new_zeros(1)))[pix]]
            if hit.shape[0]:
                boxes.append((hit.amin(0).tolist(), (hit.amax(0) + 1).tolist()))
        boxes = [b for b in boxes if b is not None]
        if not boxes:
            return None
        return ([min(b[0][a] for b in boxes) for a in range(3)], [max(b[1][a] for b in boxes) for a in range(3)])

    # ------------------------------------------------------------------ update
    def _admit(self, frame: DepthFrame) -> tuple[list[str], str]:
        """Check ``frame``'s stamp, order and slot; returns the cameras to drop for it and
        why (``"expired"`` or ``"evicted"``); ``ValueError``, counted, when it is refused.
        Changes nothing but the counters."""
        cam = frame.camera_id
        try:
            stamp = None if frame.stamp is None else check_stamp(frame.stamp, cam)
        except ValueError:
            self.counters["stamp"] += 1
            raise
        prev = self._frames.get(cam)
        if stamp is not None and prev is not None and prev.stamp is not None and stamp < prev.stamp:
            self.counters["out_of_order"] += 1
            raise ValueError(f"frame from {cam!r} is older than the one already fused ({stamp} < {prev.stamp}): "
                             f"out of order")
        held = {k: f.stamp for k, f in self._frames.items()}
        if cam in self.slots.expired({**held, cam: stamp}):
            self.counters["stale"] += 1
            raise ValueError(f"frame from {cam!r} (stamp {stamp}) is more than max_age={self.slots.max_age} s "
                             f"behind the newest kept frame: too old to fuse")
        try:
            drop = self.slots.admit(cam, stamp, held)
        except ValueError:
            self.counters["cameras"] += 1
            raise
        expired = [k for k in self.slots.expired(held, stamp) if k != cam]  # aged out by this frame
        if expired:
            return expired, "expired"
        return drop, "evicted"

    def update(self, frame: DepthFrame) -> VoxelESDF:
        """Fuse ``frame`` (it replaces its camera's previous frame) and return the new
        snapshot (also :attr:`map`); :attr:`last` says what was recomputed."""
        if not isinstance(frame, DepthFrame):
            raise ValueError(f"frame must be a DepthFrame, got {type(frame).__name__}")
        cam = frame.camera_id
        drop, gone = self._admit(frame)
        P_new, m_new = self._points(frame)
        for k in drop:  # after the frame's own checks passed: a refused frame changes nothing
            del self._frames[k], self._dense[k]
        self.counters[gone] += len(drop)
        blank = not bool(m_new[1].any())
        self.counters["blank"] += blank
        if drop:
            region, why = "full", f"camera(s) {drop} dropped ({gone})"
        elif self.map is None:
            region, why = "full", "first frame of the map"
        elif cam not in self._frames:
            region, why = "full", f"first frame of camera {cam!r}"
        else:
            region = self._changed_region(self._frames[cam], frame, *self._dense[cam], P_new, m_new)
            why = f"camera {cam!r} moved or changed its image geometry"
        if blank:
            why = f"camera {cam!r} sent a frame without a valid pixel: what it saw is erased; " + why
        self._frames[cam], self._dense[cam] = frame, (P_new, m_new)
        self.slots.fused(self._frames)
        frames = list(self._frames.values())
        stamps = [f.stamp for f in frames if f.stamp is not None]
        stamp, oldest = (max(stamps), min(stamps)) if stamps else (None, None)
        n = self.shape[0] * self.shape[1] * self.shape[2]
        if region is None:
            values = self.map.values
            self.last = UpdateInfo(None, 0, 0.0, False, why if blank else "no pixel changed")
        else:
            pts = torch.cat([p for p, _ in self._dense.values()])
            masks = [m for _, m in self._dense.values()]
            if region == "full":
                values = signed_from_frames(frames, pts, masks, self._org, self.shape, self.voxel_size, self.band,
                                            self.method, self.margin)
                self.last = UpdateInfo(((0, 0, 0), self.shape), n, 1.0, True, why)
            else:
                lo, hi = region
                R = self._reach
                work = ([max(0, a - R) for a in lo], [min(s, b + R) for b, s in zip(hi, self.shape)])
                sub = signed_from_frames(frames, pts, masks, self._org, self.shape, self.voxel_size, self.band,
                                         self.method, self.margin, region=work)
                values = self.map.values.clone()
                T = tuple(slice(a, b) for a, b in zip(lo, hi))
                values[T] = sub[T]
                k = math.prod(b - a for a, b in zip(lo, hi))
                self.last = UpdateInfo((tuple(lo), tuple(hi)), k, k / n, False, why if blank else "changed pixels")
        self.map = VoxelESDF._trusted(values, self.origin, self.voxel_size, self.band, stamp, oldest)
        return self.map
