"""A tiny analytic RGB-D renderer of axis-aligned boxes, for tests that need frames with known answers.

Every pixel's ray is intersected with every box (slab method); the nearest hit gives depth (camera z), the box's
id (segmentation, -1 for nothing) and its colour, shaded by the face normal so that faces differ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.geometry import PinholeIntrinsics, camera_pose, pixel_rays
from common.messages import Frame, GroundTruth, GroundTruthObject


@dataclass(frozen=True)
class Box:
    """An axis-aligned box with a segmentation id (-1: background structure), colour and label."""

    box_min: tuple[float, float, float]
    box_max: tuple[float, float, float]
    object_id: int
    rgb: tuple[int, int, int]
    label: str = ""


def render_boxes(boxes: list[Box], intrinsics: PinholeIntrinsics, T_world_cam: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 (H, W, 3), depth float32 metres (0 = no hit), segmentation int32 (-1 = none))."""
    h, w = intrinsics.height, intrinsics.width
    d_cam = pixel_rays(intrinsics)  # z = 1, so the hit parameter is the camera depth
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = d_cam @ R.T
    best_t = np.full(len(d), np.inf)
    best_i = np.full(len(d), -1)
    best_axis = np.zeros(len(d), dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
    for i, b in enumerate(boxes):
        lo, hi = np.asarray(b.box_min), np.asarray(b.box_max)
        t1, t2 = (lo - o) * inv, (hi - o) * inv
        tmin = np.where(np.isnan(np.minimum(t1, t2)), -np.inf, np.minimum(t1, t2))
        tmax = np.where(np.isnan(np.maximum(t1, t2)), np.inf, np.maximum(t1, t2))
        t_near = tmin.max(axis=1)
        t_far = tmax.min(axis=1)
        hit = (t_far >= t_near) & (t_near > 1e-6) & (t_near < best_t)
        best_t[hit] = t_near[hit]
        best_i[hit] = i
        best_axis[hit] = tmin.argmax(axis=1)[hit]
    depth = np.where(np.isfinite(best_t), best_t, 0.0).reshape(h, w).astype(np.float32)
    seg = np.full(h * w, -1, dtype=np.int32)
    rgb = np.zeros((h * w, 3), dtype=np.float32)
    shade = np.array([0.8, 0.65, 1.0])
    for i, b in enumerate(boxes):
        sel = best_i == i
        seg[sel] = b.object_id
        rgb[sel] = np.asarray(b.rgb, dtype=np.float32) * shade[best_axis[sel]][:, None]
    return rgb.reshape(h, w, 3).clip(0, 255).astype(np.uint8), depth, seg.reshape(h, w)


def shelf_scene() -> list[Box]:
    """Floor, back wall, a table top at 0.40 m and three objects on it (ids 1..3) plus the table (id 10)."""
    return [
        Box((-1.0, -3.0, -0.02), (4.0, 3.0, 0.0), -1, (120, 120, 120)),  # floor
        Box((3.0, -3.0, 0.0), (3.05, 3.0, 2.5), -1, (200, 200, 190)),  # back wall
        Box((1.8, -0.8, 0.37), (2.4, 0.8, 0.40), 10, (140, 90, 50), "table"),  # table top
        Box((2.0, -0.35, 0.40), (2.12, -0.15, 0.70), 1, (200, 40, 40), "cereal box"),
        Box((2.0, 0.05, 0.40), (2.10, 0.15, 0.52), 2, (40, 160, 40), "mug"),
        Box((2.05, 0.40, 0.40), (2.20, 0.60, 0.55), 3, (40, 40, 200), "clock"),
    ]


def synthetic_frame(*, frame_id: int = 1, boxes: list[Box] | None = None, width: int = 320, height: int = 240,
                    x_m: float = 0.5, y_m: float = 0.0, yaw_rad: float = 0.0, with_segmentation: bool = True
                    ) -> tuple[Frame, GroundTruth]:
    """A posed frame of ``boxes`` (default ``shelf_scene``) from a camera at 0.6 m looking slightly down."""
    boxes = boxes if boxes is not None else shelf_scene()
    intr = PinholeIntrinsics.from_fov(width=width, height=height, fov_y_rad=np.deg2rad(45.0))
    T = camera_pose(x_m=x_m, y_m=y_m, yaw_rad=yaw_rad, height_m=0.6, pitch_rad=np.deg2rad(8.0))
    rgb, depth, seg = render_boxes(boxes, intr, T)
    frame = Frame(frame_id=frame_id, goal_id=0, stamp_s=float(frame_id), T_world_cam=T, intrinsics=intr, rgb=rgb,
                  depth=depth, segmentation=seg if with_segmentation else None)
    gt = GroundTruth(scenario="synthetic", relations=[], objects=[
        GroundTruthObject(object_id=b.object_id, label=b.label, kind="furniture" if b.object_id >= 10 else "object",
                          box_min=np.array(b.box_min, float), box_max=np.array(b.box_max, float))
        for b in boxes if b.object_id >= 0])
    return frame, gt
