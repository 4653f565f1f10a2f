"""The real sim process on a loopback bus: goals in, frames and results out, queryables, and bad input."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from common import keys as K
from common.bus import Node
from common.messages import Frame, Goal, GoalResult, GroundTruth, OccupancyMap, RobotDescription
from common.testing import LoopbackBus, start_service, wait_until


def test_sim_serves_goals_frames_and_survives_bad_input(bus: LoopbackBus, client: Node) -> None:
    env = {**bus.env(), "SCOUT_SCENARIO": "simple", "SCOUT_RENDERER": "tiny", "SCOUT_WIDTH": "320",
           "SCOUT_HEIGHT": "240", "SCOUT_PUBLISH_SEGMENTATION": "1", "SCOUT_TOLERANCE_XY_M": "0.05"}
    proc = start_service("services.sim", env=env)
    try:
        assert proc.wait_for_log("sim ready", timeout_s=60), proc.log_text()
        events: list[tuple[str, object]] = []
        lock = threading.Lock()

        def on(kind: str):  # type: ignore[no-untyped-def]
            def cb(msg: object) -> None:
                with lock:
                    events.append((kind, msg))
            return cb

        client.subscribe(K.FRAME, on("frame"))
        client.subscribe(K.GOAL_RESULT, on("result"))
        assert not client.wait_for_services(["sim"], timeout_s=10)

        occ = client.get(K.OCCUPANCY, timeout_s=5)
        gt = client.get(K.GROUND_TRUTH, timeout_s=5)
        robot = client.get(K.ROBOT, timeout_s=5)
        assert isinstance(occ, OccupancyMap) and occ.resolution_m == 0.05
        assert isinstance(gt, GroundTruth) and len(gt.objects) == 13 and gt.scenario == "simple"
        assert isinstance(robot, RobotDescription) and robot.intrinsics.width == 320

        # Malformed goal payload: rejected and counted, the service keeps running.
        client.session.put(client.key(K.GOAL), b"\x93not a goal")
        assert wait_until(lambda: (client.get_stats("sim") or _NoStats).counters.get("rejected.planner/goal") == 1,
                          timeout_s=10)

        pub = client.publisher(K.GOAL)
        # Unreachable: inside the shelf.
        pub.put(Goal(goal_id=7, x_m=0.0, y_m=1.75, yaw_rad=0.0))
        assert wait_until(lambda: any(k == "result" for k, _ in events), timeout_s=20), proc.log_text()
        res = next(m for k, m in events if k == "result")
        assert isinstance(res, GoalResult) and res.goal_id == 7 and not res.reached and res.frame_id == -1
        assert "obstacle" in res.reason
        assert (res.base_pose.x_m, res.base_pose.y_m) == (0.0, -0.6)  # stayed at the start

        events.clear()
        pub.put(Goal(goal_id=8, x_m=0.3, y_m=0.4, yaw_rad=1.5707963))
        assert wait_until(lambda: {k for k, _ in events} == {"frame", "result"}, timeout_s=20), proc.log_text()
        frame = next(m for k, m in events if k == "frame")
        res = next(m for k, m in events if k == "result")
        assert isinstance(frame, Frame) and frame.frame_id == 0 and frame.goal_id == 8
        assert res.reached and res.frame_id == 0 and res.path_length_m > 0.9
        # Published frame first, then the result (delivery order across two keys is not guaranteed by Zenoh).
        assert frame.stamp_s <= res.stamp_s
        assert abs(res.base_pose.x_m - 0.3) <= 0.05 + 1e-9 and abs(res.base_pose.y_m - 0.4) <= 0.05 + 1e-9
        assert np.allclose(res.T_world_cam, frame.T_world_cam)
        assert frame.segmentation is not None and frame.segmentation.max() <= 12
        assert frame.rgb.shape == (240, 320, 3) and (frame.depth > 0).mean() > 0.9
        assert proc.alive()
    finally:
        code = proc.stop()
    assert code == 0, proc.log_text()


class _NoStats:
    counters: dict[str, int] = {}  # noqa: RUF012


def test_bad_scene_file_exits_2_with_a_clear_message(bus: LoopbackBus, tmp_path: Path) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: broken\nfurniture: []\nvocabulary: [a]\n")
    proc = start_service("services.sim", env={**bus.env(), "SCOUT_SCENARIO": str(bad)})
    try:
        assert wait_until(lambda: not proc.alive(), timeout_s=30)
    finally:
        code = proc.stop()
    assert code == 2
    assert "broken.yaml: furniture: expected a non-empty list" in proc.log_text()


def test_a_camera_larger_than_the_bus_limit_exits_2(bus: LoopbackBus) -> None:
    proc = start_service("services.sim", env={**bus.env(), "SCOUT_SCENARIO": "simple", "SCOUT_WIDTH": "160",
                                              "SCOUT_HEIGHT": "120", "SCOUT_BUS__MAX_IMAGE_WIDTH": "120"})
    try:
        assert wait_until(lambda: not proc.alive(), timeout_s=60)
    finally:
        code = proc.stop()
    assert code == 2
    assert "the camera renders 160x120, larger than the bus limit 120x4096" in proc.log_text()


def test_a_start_pose_inside_an_obstacle_of_the_map_exits_2(bus: LoopbackBus, tmp_path: Path) -> None:
    """The scene is valid, but the map file the sim navigates on has furniture where the robot starts: refused at
    load time, with the reason (before: accepted, and every goal failed with "no collision-free path")."""
    from common.messages import OccupancyMap
    from services.sim.mapio import save_ros_map

    grid = np.zeros((80, 100), dtype=np.int8)  # the simple scene's 5 x 4 m room at 5 cm
    grid[20:40, 40:60] = 100  # a 1 m block around its start pose (0.0, -0.6)
    save_ros_map(OccupancyMap(resolution_m=0.05, origin_x_m=-2.5, origin_y_m=-2.0, grid=grid), tmp_path / "m.yaml")
    proc = start_service("services.sim", env={**bus.env(), "SCOUT_SCENARIO": "simple", "SCOUT_WIDTH": "160",
                                              "SCOUT_HEIGHT": "120", "SCOUT_MAP_FILE": str(tmp_path / "m.yaml")})
    try:
        assert wait_until(lambda: not proc.alive(), timeout_s=60)
    finally:
        code = proc.stop()
    assert code == 2, proc.log_text()[-2000:]
    text = proc.log_text()
    assert "robot: start: the start pose (0.00, -0.60) is inside an obstacle on the map" in text
    assert f"(map file {tmp_path / 'm.yaml'})" in text


def test_drive_time_delays_every_frame_and_a_stop_during_the_drive_is_prompt(bus: LoopbackBus, client: Node) -> None:
    env = {**bus.env(), "SCOUT_SCENARIO": "simple", "SCOUT_RENDERER": "tiny", "SCOUT_WIDTH": "160",
           "SCOUT_HEIGHT": "120", "SCOUT_DRIVE_TIME_S": "3"}
    proc = start_service("services.sim", env=env)
    try:
        assert proc.wait_for_log("sim ready", timeout_s=60), proc.log_text()
        results: list[GoalResult] = []
        client.subscribe(K.GOAL_RESULT, results.append)
        assert not client.wait_for_services(["sim"], timeout_s=10)
        pub = client.publisher(K.GOAL)
        goal = Goal(goal_id=1, x_m=0.3, y_m=0.4, yaw_rad=1.5707963, stamp_s=time.time())
        pub.put(goal)
        assert wait_until(lambda: bool(results), timeout_s=20), proc.log_text()
        assert results[0].reached and results[0].stamp_s - goal.stamp_s >= 3.0
        # A stop while the base "drives" ends the process at once, not after the rest of the drive (2.7 s).
        pub.put(Goal(goal_id=2, x_m=0.0, y_m=-0.6, yaw_rad=0.0))
        time.sleep(0.3)
        t0 = time.monotonic()
        code = proc.stop()
        assert code == 0 and time.monotonic() - t0 < 2.5, proc.log_text()
    finally:
        proc.stop()
