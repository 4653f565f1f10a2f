"""Vis(v, i) by ray casting, on boxes whose ray counts can be worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import PinholeIntrinsics, camera_pose
from services.planner.visibility import VisibilityModel, camera_rotations, enclosing_mask, expand_runs, union_runs

H_CAM = 1.0
# 100x100 image, f = 100, stride 10: ray slopes (u + 0.5 - 50)/100 = -0.445, -0.345, ..., 0.455 (10 per axis).
INTR = PinholeIntrinsics(width=100, height=100, fx=100.0, fy=100.0, cx=50.0, cy=50.0)


def model(boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]], **kw) -> VisibilityModel:
    lo = np.array([b[0] for b in boxes], dtype=float)
    hi = np.array([b[1] for b in boxes], dtype=float)
    args = {"intrinsics": INTR, "camera_height_m": H_CAM, "camera_pitch_rad": 0.0, "stride_px": 10,
            "max_range_m": 10.0}
    args.update(kw)
    return VisibilityModel(lo, hi, **args)


TARGET = ((2.0, -0.5, H_CAM - 0.5), (2.2, 0.5, H_CAM + 0.5))


def test_single_box_fraction_of_rays() -> None:
    # A ray enters the front face (x = 2, |y|, |z - h| <= 0.5) iff both slopes are within 0.25: 5 of 10 per axis.
    vm = model([TARGET])
    assert vm.n_rays == 100
    vis = vm.compute(np.array([[0.0, 0.0]]), np.array([0.0]))
    assert vis[0, 0] == pytest.approx(25 / 100)
    # Looking away, nothing is seen (and nothing is cast).
    vis = vm.compute(np.array([[0.0, 0.0]]), np.array([math.pi]))
    assert vis[0, 0] == 0.0
    assert vm.last_rays_cast == 0


def test_occluder_in_front_takes_the_first_hit() -> None:
    # Occluder at x in [1, 1.1], world y in [0, 0.5]: it takes the rays with world slope y/x in [0, 0.5] and
    # |vertical slope| <= 0.5. Camera right is world -y, so of the target's 5 columns (world slopes 0.245, 0.145,
    # 0.045, -0.055, -0.155) the first three are hidden: target 2 x 5 = 10 rays; occluder 5 x 10 = 50 rays.
    occluder = ((1.0, 0.0, H_CAM - 0.5), (1.1, 0.5, H_CAM + 0.5))
    vm = model([TARGET, occluder])
    vis = vm.compute(np.array([[0.0, 0.0]]), np.array([0.0]))
    assert vis[0, 0] == pytest.approx(10 / 100)
    assert vis[0, 1] == pytest.approx(50 / 100)


def test_matches_a_brute_force_cast_of_every_ray() -> None:
    rng = np.random.default_rng(3)
    centers = rng.uniform([1.0, -1.5, 0.3], [4.0, 1.5, 1.5], size=(12, 3))
    half = rng.uniform(0.05, 0.3, size=(12, 3))
    boxes = [(tuple(c - h), tuple(c + h)) for c, h in zip(centers, half, strict=True)]
    vm = model(boxes, enclosing_boxes_occlude=True)
    xy = np.array([[0.0, 0.0], [0.5, 0.8], [0.2, -0.6]])
    yaw = np.array([0.0, -0.4, 0.5])
    fast = vm.compute(xy, yaw)
    for c in range(len(xy)):
        R = camera_pose(x_m=xy[c, 0], y_m=xy[c, 1], yaw_rad=yaw[c], height_m=H_CAM, pitch_rad=0.0)[:3, :3]
        d = vm.ray_cam.reshape(-1, 3) @ R.T
        rays = np.concatenate([np.tile([xy[c, 0], xy[c, 1], H_CAM], (len(d), 1)), d], axis=1)
        node = vm._cast(rays)  # every ray of R(v), no culling
        brute = np.bincount(node[node >= 0], minlength=len(boxes)) / vm.n_rays
        np.testing.assert_allclose(fast[c], brute, atol=1e-7)
    assert fast.sum() > 0


def test_pitched_camera_sees_past_half_the_horizontal_fov_at_its_lower_corners() -> None:
    # Pitched down 0.6 rad, the bottom-right corner ray points further sideways than atan(0.455) (the edge column
    # at the horizon): a small box on that ray, outside half the horizontal FOV, is still seen (by that ray only).
    vm = model([((0.0, 0.0, 0.0), (0.01, 0.01, 0.01))], camera_pitch_rad=0.6)
    d = vm._ray_yaw0.reshape(-1, 3).astype(float)
    corner = int(np.argmin(np.arctan2(d[:, 1], d[:, 0])))  # most to the right (camera x is world -y)
    azimuth = -math.atan2(d[corner, 1], d[corner, 0])
    assert azimuth > 0.5 * INTR.fov_x_rad + 0.05
    p = np.array([0.0, 0.0, H_CAM]) + (H_CAM - 0.3) / -d[corner, 2] * d[corner]  # where it reaches z = 0.3
    box = (tuple(p - 0.02), tuple(p + 0.02))
    vis = model([box], camera_pitch_rad=0.6).compute(np.zeros((1, 2)), np.zeros(1))
    assert vis[0, 0] == pytest.approx(1 / 100)


def test_out_of_range_is_not_seen() -> None:
    far = ((5.0, -0.5, H_CAM - 0.5), (5.2, 0.5, H_CAM + 0.5))
    assert model([far], max_range_m=4.0).compute(np.zeros((1, 2)), np.zeros(1))[0, 0] == 0.0
    assert model([far], max_range_m=6.0).compute(np.zeros((1, 2)), np.zeros(1))[0, 0] > 0.0
    unlimited = model([far, TARGET], max_range_m=None).compute(np.zeros((1, 2)), np.zeros(1))[0]
    assert unlimited[1] == pytest.approx(25 / 100) and unlimited[0] == 0.0  # the target hides the far box


def test_enclosing_box_rule() -> None:
    shelf = ((1.5, -1.5, 0.0), (3.0, 1.5, 2.0))  # contains the target's centre
    paper = model([TARGET, shelf], enclosing_boxes_occlude=True).compute(np.zeros((1, 2)), np.zeros(1))
    assert paper[0, 0] == 0.0  # the shelf's front face hides its contents
    ours = model([TARGET, shelf]).compute(np.zeros((1, 2)), np.zeros(1))
    assert ours[0, 0] == pytest.approx(0.25)
    assert ours[0, 1] == pytest.approx(0.75)  # every other ray hits the shelf (it spans the whole view)
    assert enclosing_mask(np.array([TARGET[0], shelf[0]]), np.array([TARGET[1], shelf[1]]),
                          np.array([[2.1, 0.0, 1.0], [2.25, 0.0, 1.0]])).tolist() == [False, True]


def test_camera_rotations_match_common_geometry() -> None:
    yaws = np.array([0.0, 0.7, -2.0, 3.1])
    R = camera_rotations(yaws, 0.3)
    for k, y in enumerate(yaws):
        T = camera_pose(x_m=0.0, y_m=0.0, yaw_rad=float(y), height_m=1.0, pitch_rad=0.3)
        np.testing.assert_allclose(R[k], T[:3, :3], atol=1e-12)


def test_union_runs_match_painting_each_rectangle() -> None:
    rng = np.random.default_rng(3)
    n_groups, h, w = 5, 7, 9
    group = rng.integers(0, n_groups, 40)
    j0, k0 = rng.integers(0, h, 40), rng.integers(0, w, 40)
    j1, k1 = np.minimum(h - 1, j0 + rng.integers(0, 4, 40)), np.minimum(w - 1, k0 + rng.integers(0, 5, 40))
    painted = np.zeros((n_groups, h, w), dtype=bool)
    for g, a, b, c, d in zip(group, j0, j1, k0, k1, strict=True):
        painted[g, a : b + 1, c : d + 1] = True
    start, length = union_runs(group, k0, k1, j0, j1, grid_h=h, grid_w=w)
    assert np.all(length >= 1) and np.all(start[1:] > start[:-1] + length[:-1] - 1)  # sorted, disjoint
    assert np.all(start // w == (start + length - 1) // w)  # a run stays in one row
    np.testing.assert_array_equal(expand_runs(start, length), np.flatnonzero(painted))


def test_expand_runs() -> None:
    np.testing.assert_array_equal(expand_runs(np.array([5, 0, 9]), np.array([2, 1, 3])), [5, 6, 0, 9, 10, 11])
    assert len(expand_runs(np.zeros(0, np.int64), np.zeros(0, np.int64))) == 0


def _brute_force_vis(lo: np.ndarray, hi: np.ndarray, enclosing: np.ndarray, xy: np.ndarray, yaw: np.ndarray,
                     ray_cam: np.ndarray, max_range: float) -> np.ndarray:
    """Every ray of every candidate, cast against two scenes built here (occluding boxes; enclosing boxes for the
    rays that hit no occluding box in range), camera poses from common.geometry."""
    import open3d as o3d

    from services.planner.visibility import _BOX_TRIANGLES, box_corners

    def scene(ids: np.ndarray):  # type: ignore[no-untyped-def]
        s = o3d.t.geometry.RaycastingScene()
        verts = box_corners(lo[ids], hi[ids]).reshape(-1, 3).astype(np.float32)
        tris = (_BOX_TRIANGLES[None] + 8 * np.arange(len(ids), dtype=np.uint32)[:, None, None]).reshape(-1, 3)
        s.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        return s

    occ_ids, enc_ids = np.flatnonzero(~enclosing), np.flatnonzero(enclosing)
    scenes = [(scene(ids), ids) for ids in (occ_ids, enc_ids) if len(ids)]
    n_rays = len(ray_cam.reshape(-1, 3))
    out = np.zeros((len(xy), len(lo)))
    for c in range(len(xy)):
        R = camera_pose(x_m=xy[c, 0], y_m=xy[c, 1], yaw_rad=yaw[c], height_m=H_CAM, pitch_rad=0.2)[:3, :3]
        d = ray_cam.reshape(-1, 3) @ R.T
        rays = np.concatenate([np.tile([xy[c, 0], xy[c, 1], H_CAM], (len(d), 1)), d], axis=1).astype(np.float32)
        node = np.full(n_rays, -1)
        for s, ids in scenes:
            rest = np.flatnonzero(node < 0)
            res = s.cast_rays(o3d.core.Tensor(rays[rest]))
            t, prim = res["t_hit"].numpy(), res["primitive_ids"].numpy()
            ok = t <= max_range
            node[rest[ok]] = ids[prim[ok] // 12]
        out[c] = np.bincount(node[node >= 0], minlength=len(lo)) / n_rays
    return out


def test_candidates_sharing_an_xy_match_one_at_a_time_and_a_brute_force_cast() -> None:
    # Lattice points with several headings each (runs sharing one xy, few distinct yaws: the direction table), then
    # views with yaws of their own; boxes around the cameras, two of them enclosing another box's centre.
    rng = np.random.default_rng(7)
    centers = rng.uniform([-3.0, -3.0, 0.3], [3.0, 3.0, 1.6], size=(25, 3))
    half = rng.uniform(0.05, 0.4, size=(25, 3))
    lo, hi = centers - half, centers + half
    for k in (0, 1):  # a shelf around node k + 2
        lo[k], hi[k] = centers[k + 2] - 0.6, centers[k + 2] + 0.6
        centers[k] = centers[k + 2] + 0.01
    vm = VisibilityModel(lo, hi, intrinsics=INTR, camera_height_m=H_CAM, camera_pitch_rad=0.2, stride_px=10,
                         max_range_m=3.0, centers=centers)
    assert vm.enclosing.sum() >= 2 and (~vm.enclosing).sum() > 0
    points = rng.uniform(-2.5, 2.5, size=(6, 2))
    headings = np.linspace(-math.pi, math.pi, 4, endpoint=False)
    xy = np.concatenate([np.repeat(points, 4, axis=0), rng.uniform(-2.5, 2.5, size=(5, 2))])
    yaw = np.concatenate([np.tile(headings, 6), rng.uniform(-math.pi, math.pi, 5)])
    grouped = vm.compute(xy, yaw)
    n_cast = vm.last_rays_cast
    assert grouped.sum() > 0
    one_at_a_time = np.concatenate([vm.compute(xy[c : c + 1], yaw[c : c + 1]) for c in range(len(xy))])
    np.testing.assert_array_equal(grouped, one_at_a_time)
    perm = rng.permutation(len(xy))  # duplicates of an xy no longer adjacent
    np.testing.assert_array_equal(vm.compute(xy[perm], yaw[perm]), grouped[perm])
    brute = _brute_force_vis(lo, hi, vm.enclosing, xy, yaw, vm.ray_cam, 3.0)
    np.testing.assert_allclose(grouped, brute, atol=1e-7)
    for threads in (2, 3):  # candidates in blocks on threads: the same matrix and the same rays
        vm.threads, vm.min_block_candidates = threads, 1
        np.testing.assert_array_equal(vm.compute(xy, yaw), grouped)
        assert vm.last_rays_cast == n_cast
