"""Poses, pinhole intrinsics, depth back-projection and planar angle helpers.

Conventions (used everywhere in SCOUT):
- World frame: x, y on the floor, z up, metres.
- Camera frame: OpenCV (x right, y down, z forward).
- ``T_world_cam`` is the 4x4 homogeneous transform taking camera-frame points to the world frame.
- Pixel (u, v) has its centre at (u + 0.5, v + 0.5), as pybullet's renderer does.
- Angles are radians; bearings are ``atan2(dy, dx)`` in the world xy-plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class PinholeIntrinsics:
    """Pinhole camera model of an image of ``width`` x ``height`` pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"intrinsic {name} must be finite, got {value}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, *, width: int, height: int, fov_y_rad: float) -> PinholeIntrinsics:
        """Square-pixel intrinsics with the principal point at the image centre."""
        if not 0 < fov_y_rad < math.pi:
            raise ValueError(f"vertical field of view must be in (0, pi), got {fov_y_rad}")
        f = (height / 2.0) / math.tan(fov_y_rad / 2.0)
        return cls(width=width, height=height, fx=f, fy=f, cx=width / 2.0, cy=height / 2.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_x_rad(self) -> float:
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def fov_y_rad(self) -> float:
        return 2.0 * math.atan(self.height / (2.0 * self.fy))

    def scaled(self, factor: float) -> PinholeIntrinsics:
        """Intrinsics of the same camera with the image resized by ``factor``."""
        return PinholeIntrinsics(
            width=max(1, round(self.width * factor)),
            height=max(1, round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=self.cx * factor,
            cy=self.cy * factor,
        )


def pose_from_rt(R: np.ndarray, t: np.ndarray | list[float]) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R = T[:3, :3]
    t = T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    return pts @ T[:3, :3].T + T[:3, 3]


_HOMOGENEOUS_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_I3 = np.eye(3)


def is_rigid(T: np.ndarray, *, tol: float = 1e-3) -> bool:
    """True when ``T`` is a finite 4x4 rigid transform (orthonormal rotation, det +1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    # Plain max-abs tests: every frame is checked twice (encode and decode), and np.allclose costs ten times more.
    if np.abs(T[3] - _HOMOGENEOUS_ROW).max() > tol:
        return False
    R = T[:3, :3]
    return bool(np.abs(R.T @ R - _I3).max() <= tol and abs(np.linalg.det(R) - 1.0) < tol)


def camera_pose(*, x_m: float, y_m: float, yaw_rad: float, height_m: float, pitch_rad: float) -> np.ndarray:
    """``T_world_cam`` of a camera at (x, y, height) looking along ``yaw``, tilted down by ``pitch``.

    Positive pitch looks down. The camera's optical axis is the base's forward axis when pitch is 0.
    """
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    z_cam = np.array([cy * cp, sy * cp, -sp])  # forward
    x_cam = np.array([sy, -cy, 0.0])  # right
    y_cam = np.cross(z_cam, x_cam)  # down
    R = np.stack([x_cam, y_cam, z_cam], axis=1)
    return pose_from_rt(R, [x_m, y_m, height_m])


def camera_yaw(T_world_cam: np.ndarray) -> float:
    """Heading of the optical axis projected on the floor plane."""
    forward = T_world_cam[:3, 2]
    return math.atan2(forward[1], forward[0])


def pixel_rays(intrinsics: PinholeIntrinsics, *, stride: int = 1) -> np.ndarray:
    """Unit-depth ray directions (z = 1) in the camera frame for every ``stride``-th pixel, shape (N, 3)."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    us = np.arange(stride // 2, intrinsics.width, stride, dtype=float)
    vs = np.arange(stride // 2, intrinsics.height, stride, dtype=float)
    uu, vv = np.meshgrid(us, vs)
    x = (uu + 0.5 - intrinsics.cx) / intrinsics.fx
    y = (vv + 0.5 - intrinsics.cy) / intrinsics.fy
    return np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)


def backproject(
    depth: np.ndarray,
    intrinsics: PinholeIntrinsics,
    *,
    T_world_cam: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    stride: int = 1,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """Lift metric depth (0 = no return) to 3D points, (N, 3) float64.

    Points are in the camera frame, or in the world frame when ``T_world_cam`` is given. ``mask`` (H, W) selects
    pixels; only pixels with finite depth > 0 are returned. ``box`` (x0, y0, x1, y1), with a mask that lies
    inside it: only that window is scanned (the same points in the same order, without passes over the frame).
    """
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth shape {depth.shape} does not match intrinsics {intrinsics.height}x{intrinsics.width}")
    if box is not None and (mask is None or stride > 1):
        raise ValueError("box needs a mask and stride 1")
    x0, y0, x1, y1 = box if box is not None else (0, 0, depth.shape[1], depth.shape[0])
    d = depth[y0:y1, x0:x1]
    valid = np.isfinite(d) & (d > 0)
    if mask is not None:
        if mask.shape != depth.shape:
            raise ValueError(f"mask shape {mask.shape} does not match depth shape {depth.shape}")
        valid &= mask[y0:y1, x0:x1].astype(bool)
    if stride > 1:
        sub = np.zeros_like(valid)
        sub[stride // 2 :: stride, stride // 2 :: stride] = True
        valid &= sub
    v, u = np.nonzero(valid)
    if box is not None:
        v, u = v + y0, u + x0
    z = depth[v, u].astype(float)
    x = (u + 0.5 - intrinsics.cx) * z / intrinsics.fx
    y = (v + 0.5 - intrinsics.cy) * z / intrinsics.fy
    pts = np.stack([x, y, z], axis=1)
    if T_world_cam is not None:
        pts = transform_points(T_world_cam, pts)
    return pts


def project(
    points_world: np.ndarray, intrinsics: PinholeIntrinsics, T_world_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to pixel coordinates; returns (uv (N, 2) float, z (N,) camera depth)."""
    pts_cam = transform_points(invert_pose(T_world_cam), points_world)
    z = pts_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * pts_cam[:, 0] / z + intrinsics.cx - 0.5
        v = intrinsics.fy * pts_cam[:, 1] / z + intrinsics.cy - 0.5
    return np.stack([u, v], axis=1), z


def wrap_angle(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def angular_distance(a_rad: float | np.ndarray, b_rad: float | np.ndarray) -> float | np.ndarray:
    """Unsigned angle between two bearings, ``arccos(cos(a - b))`` in [0, pi]."""
    return np.abs(wrap_angle(np.asarray(a_rad) - np.asarray(b_rad)))


def bearing_rad(from_xy: np.ndarray | tuple[float, float], to_xy: np.ndarray | tuple[float, float]) -> float:
    """Bearing of ``to`` seen from ``from`` in the world xy-plane, ``atan2(dy, dx)``."""
    return math.atan2(float(to_xy[1]) - float(from_xy[1]), float(to_xy[0]) - float(from_xy[0]))


def aabb(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (min, max) of (N, 3) points."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("cannot bound an empty point set")
    return pts.min(axis=0), pts.max(axis=0)
