"""Geometry helpers on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common import geometry as g


def test_intrinsics_from_fov() -> None:
    intr = g.PinholeIntrinsics.from_fov(width=640, height=480, fov_y_rad=math.radians(90))
    assert intr.fy == pytest.approx(240.0)  # tan(45 deg) = 1: f = (H/2) / 1
    assert (intr.cx, intr.cy) == (320.0, 240.0)
    assert intr.fov_y_rad == pytest.approx(math.radians(90))
    assert intr.fov_x_rad == pytest.approx(2 * math.atan(320 / 240))
    with pytest.raises(ValueError):
        g.PinholeIntrinsics(width=0, height=10, fx=1, fy=1, cx=0, cy=0)


def test_camera_pose_axes() -> None:
    T = g.camera_pose(x_m=1.0, y_m=2.0, yaw_rad=math.pi / 2, height_m=1.5, pitch_rad=0.0)
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 1.5])
    np.testing.assert_allclose(T[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)  # optical axis along +y (yaw 90 deg)
    np.testing.assert_allclose(T[:3, 0], [1.0, 0.0, 0.0], atol=1e-12)  # image right = world +x when facing +y
    np.testing.assert_allclose(T[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)  # image down = world down
    assert g.is_rigid(T)
    down = g.camera_pose(x_m=0, y_m=0, yaw_rad=0.0, height_m=1.0, pitch_rad=math.radians(30))
    np.testing.assert_allclose(down[:3, 2], [math.cos(math.radians(30)), 0, -0.5], atol=1e-12)
    assert g.camera_yaw(T) == pytest.approx(math.pi / 2)


def test_backproject_then_project_round_trip() -> None:
    intr = g.PinholeIntrinsics(width=4, height=3, fx=2.0, fy=2.0, cx=2.0, cy=1.5)
    depth = np.zeros((3, 4), np.float32)
    depth[0, 3] = 2.0  # pixel u=3, v=0: centre (3.5, 0.5)
    pts = g.backproject(depth, intr)
    # x = (3.5 - 2) * 2 / 2 = 1.5, y = (0.5 - 1.5) * 2 / 2 = -1.0
    np.testing.assert_allclose(pts, [[1.5, -1.0, 2.0]])
    T = g.camera_pose(x_m=0.5, y_m=0.0, yaw_rad=0.3, height_m=1.0, pitch_rad=0.2)
    world = g.backproject(depth, intr, T_world_cam=T)
    uv, z = g.project(world, intr, T)
    np.testing.assert_allclose(uv, [[3.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(z, [2.0])


def test_backproject_skips_missing_depth_and_honours_mask() -> None:
    intr = g.PinholeIntrinsics(width=2, height=2, fx=1, fy=1, cx=1, cy=1)
    depth = np.array([[0.0, 1.0], [np.nan, 2.0]], np.float32)
    assert len(g.backproject(depth, intr)) == 2
    mask = np.array([[True, False], [True, True]])
    np.testing.assert_allclose(g.backproject(depth, intr, mask=mask)[:, 2], [2.0])
    with pytest.raises(ValueError, match="does not match"):
        g.backproject(np.zeros((3, 3), np.float32), intr)


def test_backproject_in_the_masks_box_gives_the_same_points() -> None:
    rng = np.random.default_rng(0)
    intr = g.PinholeIntrinsics(width=40, height=30, fx=35.0, fy=35.0, cx=20.3, cy=14.8)
    depth = rng.uniform(0.5, 3.0, (30, 40)).astype(np.float32)
    depth[rng.random((30, 40)) < 0.1] = 0.0
    mask = np.zeros((30, 40), bool)
    mask[7:19, 11:30] = rng.random((12, 19)) < 0.7
    T = g.camera_pose(x_m=0.5, y_m=-1.0, yaw_rad=0.3, height_m=1.0, pitch_rad=0.2)
    full = g.backproject(depth, intr, T_world_cam=T, mask=mask)
    assert len(full) > 50
    assert np.array_equal(g.backproject(depth, intr, T_world_cam=T, mask=mask, box=(11, 7, 30, 19)), full)
    with pytest.raises(ValueError, match="box needs a mask"):
        g.backproject(depth, intr, box=(11, 7, 30, 19))


def test_angles() -> None:
    assert g.angular_distance(math.radians(170), math.radians(-170)) == pytest.approx(math.radians(20))
    assert g.angular_distance(0.0, math.pi) == pytest.approx(math.pi)
    assert g.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert g.bearing_rad((0.0, 0.0), (0.0, 2.0)) == pytest.approx(math.pi / 2)


def test_pose_inverse_and_rigidity() -> None:
    T = g.camera_pose(x_m=1.0, y_m=-2.0, yaw_rad=1.0, height_m=0.5, pitch_rad=0.4)
    np.testing.assert_allclose(g.invert_pose(T) @ T, np.eye(4), atol=1e-12)
    bad = T.copy()
    bad[0, 0] += 0.1
    assert not g.is_rigid(bad)
    assert not g.is_rigid(np.full((4, 4), np.nan))


def test_pixel_rays_stride() -> None:
    intr = g.PinholeIntrinsics(width=8, height=4, fx=4.0, fy=4.0, cx=4.0, cy=2.0)
    rays = g.pixel_rays(intr, stride=4)
    assert rays.shape == (2, 3)  # u in {2, 6}, v in {2}
    np.testing.assert_allclose(rays[:, 0], [(2.5 - 4) / 4, (6.5 - 4) / 4])
