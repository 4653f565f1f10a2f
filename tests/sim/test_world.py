"""The built world, checked from rendered frames (TinyRenderer, 640x480): depth, intrinsics, ids, occlusions, map."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from common.geometry import backproject, project
from common.messages import BasePose, GroundTruth, OccupancyMap, RobotDescription, decode, encode
from services.sim.motion import Navigator
from services.sim.relations import count_by_relation
from services.sim.scenario import load_scenario
from services.sim.world import World, depth_from_buffer, intrinsics_from_projection


@pytest.fixture(scope="module")
def world() -> Iterator[World]:
    with World.from_scenario(load_scenario("challenging"), renderer="tiny") as w:
        yield w


def facing(w: World, name: str, *, dist_m: float, angle_deg: float = 0.0) -> BasePose:
    """A base pose ``dist_m`` in front of an object (angle 0 = straight out of the shelf front), looking at it."""
    e = w.entity(name)
    a = w.scenario.furniture[0].yaw_rad + math.radians(angle_deg)
    x, y = e.x_m + dist_m * math.cos(a), e.y_m + dist_m * math.sin(a)
    return BasePose(x_m=x, y_m=y, yaw_rad=math.atan2(e.y_m - y, e.x_m - x))


def test_intrinsics_match_fov_and_render(world: World) -> None:
    K = world.intrinsics
    f = 240.0 / math.tan(math.radians(25.0))  # H/2 / tan(fov_y/2), fov_y = 50 deg
    assert (K.width, K.height) == (640, 480)
    assert K.fx == pytest.approx(f, rel=1e-5) and K.fy == pytest.approx(f, rel=1e-5)
    assert K.cx == pytest.approx(320.0) and K.cy == pytest.approx(240.0)
    r = world.render(world.camera_pose_for(world.start_pose))
    assert r.rgb.shape == (480, 640, 3) and r.rgb.dtype == np.uint8
    assert r.depth.shape == (480, 640) and r.depth.dtype == np.float32
    assert r.segmentation.dtype == np.int32
    # Each visible object's box centre projects near the centroid of its pixels (same camera model both ways).
    for e in world.entities:
        mask = r.segmentation == e.object_id
        if mask.sum() < 400 or e.kind == "furniture":
            continue
        _, u = np.nonzero(mask)
        lo, hi = project(np.array([e.box_min, e.box_max]), K, r.T_world_cam)[0]
        assert min(lo[0], hi[0]) - 2 <= u.mean() <= max(lo[0], hi[0]) + 2, e.name


def test_projection_matrix_decoding_by_hand() -> None:
    # A symmetric frustum: P[0,0] = 2 n / (r - l) = 1.5, P[1,1] = 2.0, no offset.
    P = np.zeros((4, 4))
    P[0, 0], P[1, 1], P[2, 2], P[2, 3], P[3, 2] = 1.5, 2.0, -1.0, -0.1, -1.0
    K = intrinsics_from_projection(P.flatten(order="F"), width=400, height=300)
    assert (K.fx, K.fy, K.cx, K.cy) == (300.0, 300.0, 200.0, 150.0)
    z = depth_from_buffer(np.array([[0.0, 1.0]]), near_m=0.1, far_m=10.0)
    assert z[0, 0] == pytest.approx(0.1) and z[0, 1] == 0.0


@pytest.mark.parametrize("pose_name", ["start", "close", "oblique"])
def test_backprojected_depth_lands_in_true_boxes(world: World, pose_name: str) -> None:
    pose = {"start": world.start_pose, "close": facing(world, "can", dist_m=0.8),
            "oblique": facing(world, "stapler", dist_m=1.1, angle_deg=40.0)}[pose_name]
    r = world.render(world.camera_pose_for(pose))
    checked = 0
    for e in world.entities:
        mask = r.segmentation == e.object_id
        if mask.sum() < 30:
            continue
        pts = backproject(r.depth, r.intrinsics, T_world_cam=r.T_world_cam, mask=mask)
        outside = np.maximum(0.0, np.maximum(e.box_min - pts, pts - e.box_max)).max(axis=1)
        assert outside.max() < 0.01, f"{e.name}: a point {outside.max():.4f} m outside its box"
        checked += 1
    assert checked >= 6


def test_ids_are_stable_and_segmentation_uses_them(world: World) -> None:
    gt = world.ground_truth()
    assert [o.object_id for o in gt.objects] == list(range(13))
    assert [o.kind for o in gt.objects].count("furniture") == 2
    assert gt.objects[0].label == "shelf" and gt.objects[1].label == "container"
    seg = world.render(world.camera_pose_for(world.start_pose)).segmentation
    ids = set(np.unique(seg).tolist())
    assert -1 in ids and ids <= set(range(-1, 13))
    assert {0, 1, world.entity("cereal_box").object_id} <= ids


def test_challenging_occlusions(world: World) -> None:
    toy, clock = world.entity("toy").object_id, world.entity("clock").object_id
    front_toy = world.camera_pose_for(facing(world, "toy", dist_m=1.3))
    assert world.visible_fraction(toy, front_toy) < 0.10
    assert world.visible_fraction(clock, world.camera_pose_for(facing(world, "clock", dist_m=1.3))) < 0.50
    assert world.visible_fraction(clock, world.camera_pose_for(world.start_pose)) < 0.50
    oblique = [facing(world, "toy", dist_m=1.1, angle_deg=a) for a in (-60, -45, 45, 60)]
    nav = Navigator(world.occupancy_map(), footprint_radius_m=world.scenario.robot.footprint_radius_m)
    free = [p for p in oblique if not nav.why_unreachable(p.x_m, p.y_m)]
    assert free
    best = max(world.visible_fraction(toy, world.camera_pose_for(p)) for p in free)
    assert best > 0.50


def test_ground_truth_relations_and_wire(world: World) -> None:
    gt = world.ground_truth()
    counts = count_by_relation(gt.relations)
    assert counts["on"] == 11  # ten objects on the shelf, the lamp on the container (the paper's count)
    lamp = world.entity("lamp").object_id
    assert any(r.subject == lamp and r.relation == "on" and r.object == 1 for r in gt.relations)
    for r in gt.relations:
        if r.relation == "next_to":
            assert r.subject < r.object
    back = decode(GroundTruth, encode(gt))
    assert len(back.relations) == len(gt.relations)


def test_occupancy_map_matches_the_room(world: World) -> None:
    m = world.occupancy_map(0.05)
    assert isinstance(decode(OccupancyMap, encode(m)), OccupancyMap)
    # 5.2 x 4.2 m including walls at 5 cm cells.
    assert m.grid.shape == (84, 104)

    def at(x: float, y: float) -> int:
        return int(m.grid[int((y - m.origin_y_m) / m.resolution_m), int((x - m.origin_x_m) / m.resolution_m)])

    assert at(0.0, 1.75) == 100  # shelf
    assert at(1.0, 1.62) == 100  # tray on the floor
    assert at(0.0, -0.6) == 0  # robot start
    assert at(0.0, 2.05) == 100 and at(-2.55, 0.0) == 100  # walls
    assert at(0.0, 0.5) == 0


def test_robot_description(world: World) -> None:
    rd = world.robot_description()
    assert isinstance(decode(RobotDescription, encode(rd)), RobotDescription)
    assert rd.camera_height_m == pytest.approx(0.95) and rd.footprint_radius_m == pytest.approx(0.25)
    T = world.camera_pose_for(rd.start_pose)
    assert T[:3, 3] == pytest.approx([0.0, -0.6, 0.95])
    assert T[:3, 2] @ np.array([0.0, 1.0, 0.0]) == pytest.approx(math.cos(math.radians(12.0)), abs=1e-9)


def test_simple_scene_is_unoccluded_and_counts() -> None:
    with World.from_scenario(load_scenario("simple"), renderer="tiny", width=320, height=240) as w:
        assert w.intrinsics.width == 320
        counts = count_by_relation(w.ground_truth().relations)
        assert counts["on"] == 11
        for name in ("toy", "clock", "stapler"):
            assert w.visible_fraction(w.entity(name).object_id, w.camera_pose_for(facing(w, name, dist_m=1.3))) > 0.9
