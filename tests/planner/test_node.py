"""The planner process on a loopback bus, with this test acting as the sim and the graph."""

from __future__ import annotations

import math
import queue
import threading
import time

from common import keys as K
from common.bus import Node
from common.messages import MissionCommand, MissionStatus
from common.testing import LoopbackBus, start_service, wait_until
from services.planner import synthetic as S


def test_mission_over_the_bus_converges_with_a_fake_sim_and_graph(bus: LoopbackBus, client: Node) -> None:
    w = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes(),
                   pose_noise_m=0.05, pose_noise_rad=math.radians(3), seed=4)
    lock = threading.Lock()

    def graph_state(_req):
        with lock:
            return w.graph()

    client.queryable(K.OCCUPANCY, lambda _req: w.occupancy)
    client.queryable(K.ROBOT, lambda _req: w.robot)
    client.queryable(K.GRAPH_STATE, graph_state)
    result_pub = client.publisher(K.GOAL_RESULT)
    graph_pub = client.publisher(K.GRAPH_UPDATE)
    cmd_pub = client.publisher(K.MISSION_COMMAND)
    goals: queue.Queue = queue.Queue()
    statuses: list[MissionStatus] = []
    client.subscribe(K.GOAL, goals.put)
    client.subscribe(K.MISSION_STATUS, statuses.append)

    proc = start_service("services.planner", env={**bus.env(), "SCOUT_GRAPH_TIMEOUT_S": "5",
                                                  "SCOUT_GOAL_TIMEOUT_S": "10"})
    try:
        assert not client.wait_for_services(["planner"], timeout_s=30), proc.log_text()
        # The planner's subscriptions come up just after its liveliness token: repeat the start until it is heard.
        started = False
        for _ in range(10):
            cmd_pub.put(MissionCommand(command="start", mission_id="it", method="scout", max_observations=30))
            if wait_until(lambda: any(s.mission_id == "it" for s in statuses), timeout_s=3.0):
                started = True
                break
        assert started, proc.log_text()
        # Garbage on the command key is rejected, not fatal (sent once the command subscription is known to be up:
        # sent before it, right after the liveliness token, it was sometimes never received)
        client.session.put(client.key(K.MISSION_COMMAND), b"\x00not msgpack")
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any(s.done for s in statuses):
            try:
                goal = goals.get(timeout=0.5)
            except queue.Empty:
                continue
            with lock:
                result = w.go(goal.goal_id, goal.x_m, goal.y_m, goal.yaw_rad)
                update = w.graph()
            result_pub.put(result)
            graph_pub.put(update)
        assert wait_until(lambda: any(s.done for s in statuses), timeout_s=5.0), proc.log_text()[-3000:]
        steps = sorted((s for s in statuses if s.mission_id == "it"), key=lambda s: (s.step, s.done))
        final = steps[-1]
        assert final.done and final.converged, final.reason
        cov = [s.coverage for s in steps]
        assert cov[-1] >= 0.95 and cov[-1] > cov[0]
        assert steps[-1].mean_entropy < steps[0].mean_entropy and final.max_entropy < 0.7
        assert all(s.goal is not None and "S_final" in s.goal.scores for s in steps if s.step > 0)
        assert proc.alive()
        def rejected() -> bool:
            stats = client.get_stats("planner")
            return stats is not None and stats.counters.get(f"rejected.{K.MISSION_COMMAND}", 0) >= 1

        assert wait_until(rejected, timeout_s=5.0), client.get_stats("planner")
    finally:
        rc = proc.stop()
    assert rc == 0, proc.log_text()[-3000:]


def test_missing_map_gives_a_final_status_not_a_hang(bus: LoopbackBus, client: Node) -> None:
    statuses: list[MissionStatus] = []
    client.subscribe(K.MISSION_STATUS, statuses.append)
    proc = start_service("services.planner", env={**bus.env(), "SCOUT_AUTOSTART": "true", "SCOUT_STARTUP_WAIT_S": "1",
                                                  "SCOUT_FETCH_TIMEOUT_S": "0.3"})
    try:
        assert wait_until(lambda: any(s.done for s in statuses), timeout_s=30.0), proc.log_text()
        final = next(s for s in statuses if s.done)
        assert not final.converged and "map/occupancy" in final.reason
        assert proc.alive()
    finally:
        rc = proc.stop()
    assert rc == 0


def test_bad_config_exits_with_code_2(bus: LoopbackBus) -> None:
    proc = start_service("services.planner", env={**bus.env(), "SCOUT_W_CERT": "0.9"})  # w_cert + w_cov != 1
    try:
        assert wait_until(lambda: not proc.alive(), timeout_s=20.0)
    finally:
        proc.stop()
    assert proc.popen.returncode == 2
    assert "w_cert + w_cov" in proc.log_text()
