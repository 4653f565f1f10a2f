"""The planner service on the bus: mission commands in, goals and mission status out.

Subscribes ``mission/command``, ``sim/goal_result`` and ``graph/update``; queries ``map/occupancy``, ``sim/robot``
and ``graph/state``; publishes ``planner/goal`` and ``mission/status``. Missions run on one worker thread
(``run_mission`` from the pure core); zenoh callbacks only file messages into thread-safe buffers.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time
from collections import OrderedDict

from common import keys as K
from common.bus import Node
from common.config import ConfigError, load_config
from common.log import kv, setup_logging
from common.messages import (
    Goal,
    GoalResult,
    MissionCommand,
    MissionStatus,
    OccupancyMap,
    RobotDescription,
    SceneGraph,
)
from services.planner.config import METHODS, PlannerConfig
from services.planner.mission import Mission, run_mission

log = logging.getLogger("scout.planner")

_KEEP = 64  # recent goal results / graph updates kept for matching


class _Keyed:
    """Recent messages by an integer key, with a condition to wait on (filled from zenoh callbacks)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._items: OrderedDict[int, object] = OrderedDict()

    def put(self, key: int, item: object) -> None:
        with self._cond:
            self._items[key] = item
            self._items.move_to_end(key)
            while len(self._items) > _KEEP:
                self._items.popitem(last=False)
            self._cond.notify_all()

    def wait(self, key: int, timeout_s: float, cancelled: threading.Event, other: threading.Event) -> object | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if key in self._items:
                    return self._items.pop(key)
                left = deadline - time.monotonic()
                if left <= 0 or cancelled.is_set() or other.is_set():
                    return None
                self._cond.wait(min(left, 0.1))

    def clear(self) -> None:
        with self._cond:
            self._items.clear()


class BusMissionIO:
    """``MissionIO`` over the bus."""

    def __init__(self, node: Node, cfg: PlannerConfig, goal_pub, status_pub, results: _Keyed, updates: _Keyed,
                 abort: threading.Event, restarts: set[str], restarts_lock: threading.Lock) -> None:
        self.node, self.cfg = node, cfg
        self.goal_pub, self.status_pub = goal_pub, status_pub
        self.results, self.updates = results, updates
        self.abort = abort
        self._restarts, self._restarts_lock = restarts, restarts_lock

    def publish_goal(self, goal: Goal) -> None:
        self.goal_pub.put(goal)
        log.info("goal", extra=kv(goal_id=goal.goal_id, x_m=round(goal.x_m, 3), y_m=round(goal.y_m, 3),
                                  yaw_rad=round(goal.yaw_rad, 3), kind=goal.kind, reason=goal.reason,
                                  S_final=round(goal.scores.get("S_final", 0.0), 4)))

    def wait_goal_result(self, goal_id: int, timeout_s: float) -> GoalResult | None:
        res = self.results.wait(goal_id, timeout_s, self.abort, self.node.stopping)
        return res if isinstance(res, GoalResult) else None

    def wait_graph_update(self, frame_id: int, timeout_s: float) -> SceneGraph | None:
        res = self.updates.wait(frame_id, timeout_s, self.abort, self.node.stopping)
        return res if isinstance(res, SceneGraph) else None

    def query_graph_state(self) -> SceneGraph | None:
        return self.node.get(K.GRAPH_STATE, timeout_s=self.cfg.fetch_timeout_s)

    def query_map_and_robot(self) -> tuple[OccupancyMap | None, RobotDescription | None]:
        occ = self.node.get(K.OCCUPANCY, timeout_s=self.cfg.fetch_timeout_s)
        robot = self.node.get(K.ROBOT, timeout_s=self.cfg.fetch_timeout_s)
        return occ, robot

    def publish_status(self, status: MissionStatus) -> None:
        self.status_pub.put(status)
        log.info("status", extra=kv(
            mission=status.mission_id, step=status.step, coverage=round(status.coverage, 3),
            mean_entropy=round(status.mean_entropy, 3), max_entropy=round(status.max_entropy, 3),
            n_nodes=status.n_nodes, done=status.done, reason=status.reason, events=status.events))

    def should_stop(self) -> bool:
        return self.abort.is_set() or self.node.stopping.is_set()

    def restarted(self) -> set[str]:
        with self._restarts_lock:
            out = set(self._restarts)
            self._restarts.clear()
        return out


class PlannerService:
    """Wiring of the planner to a Node."""

    def __init__(self, node: Node, cfg: PlannerConfig) -> None:
        self.node, self.cfg = node, cfg
        self.commands: queue.Queue[MissionCommand] = queue.Queue()
        self.results, self.updates = _Keyed(), _Keyed()
        self.abort = threading.Event()
        self._restarts: set[str] = set()
        self._restarts_lock = threading.Lock()
        self._seen_alive: dict[str, bool] = {}
        self._next_goal_id = int(time.time() * 1000) % 1_000_000_000  # unique across planner restarts
        self.goal_pub = node.publisher(K.GOAL)
        self.status_pub = node.publisher(K.MISSION_STATUS)
        node.subscribe(K.GOAL_RESULT, lambda r: self.results.put(r.goal_id, r))
        node.subscribe(K.GRAPH_UPDATE, lambda g: self.updates.put(g.frame_id, g))
        node.subscribe(K.MISSION_COMMAND, self._on_command)
        node.watch_alive(self._on_alive)
        self.io = BusMissionIO(node, cfg, self.goal_pub, self.status_pub, self.results, self.updates, self.abort,
                               self._restarts, self._restarts_lock)
        self.worker = threading.Thread(target=self._work, name="planner-mission", daemon=True)

    def _on_command(self, cmd: MissionCommand) -> None:
        if cmd.command == "start" and cmd.method not in METHODS:
            self.node.reject(K.MISSION_COMMAND, f"unknown method {cmd.method!r}")
            return
        self.node.count(f"command.{cmd.command}")
        self.abort.set()  # a start or a stop ends the running mission
        self.commands.put(cmd)

    def _on_alive(self, service: str, alive: bool) -> None:
        if service not in ("sim", "graph"):
            return
        was = self._seen_alive.get(service)
        self._seen_alive[service] = alive
        if alive and was is False:
            with self._restarts_lock:
                self._restarts.add(service)
            log.info("service came back", extra=kv(service=service))

    def _work(self) -> None:
        while not self.node.stopping.is_set():
            try:
                cmd = self.commands.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd.command != "start":
                log.info("stop command", extra=kv(mission=cmd.mission_id))
                continue
            if not self.commands.empty():  # a newer command is waiting: it wins
                continue
            self.abort.clear()
            try:
                self._run(cmd)
            except Exception as exc:  # a planner bug must end the mission visibly, not kill the worker thread
                self.node.count("errors.mission")
                log.exception("mission failed", extra=kv(mission=cmd.mission_id))
                self._final_status(cmd, f"internal error: {type(exc).__name__}: {exc}")

    def _fetch_start(self, cmd: MissionCommand) -> tuple[OccupancyMap | None, RobotDescription | None]:
        deadline = time.monotonic() + self.cfg.startup_wait_s
        occ = robot = None
        while not self.io.should_stop():
            if occ is None:
                occ = self.node.get(K.OCCUPANCY, timeout_s=self.cfg.fetch_timeout_s)
            if robot is None:
                robot = self.node.get(K.ROBOT, timeout_s=self.cfg.fetch_timeout_s)
            if (occ is not None and robot is not None) or time.monotonic() >= deadline:
                break
            self.node.stopping.wait(0.5)
        return occ, robot

    def _final_status(self, cmd: MissionCommand, reason: str) -> None:
        self.status_pub.put(MissionStatus(
            mission_id=cmd.mission_id, method=cmd.method, step=0, max_steps=cmd.max_observations, coverage=0.0,
            mean_entropy=0.0, max_entropy=0.0, n_nodes=0, n_edges=0, converged=False, done=True, reason=reason,
            events=[reason[:200]], stamp_s=time.time()))

    def _run(self, cmd: MissionCommand) -> None:
        log.info("mission start", extra=kv(mission=cmd.mission_id, method=cmd.method, max_obs=cmd.max_observations))
        occ, robot = self._fetch_start(cmd)
        if occ is None or robot is None:
            missing = ", ".join(k for k, v in ((K.OCCUPANCY, occ), (K.ROBOT, robot)) if v is None)
            reason = f"no reply on {missing} within {self.cfg.startup_wait_s:.0f} s"
            log.warning("mission cannot start", extra=kv(mission=cmd.mission_id, reason=reason))
            self._final_status(cmd, reason)
            return
        graph = self.node.get(K.GRAPH_STATE, timeout_s=self.cfg.fetch_timeout_s)
        self.results.clear()
        mission = Mission(self.cfg, mission_id=cmd.mission_id, method=cmd.method, max_steps=cmd.max_observations,
                          occupancy=occ, robot=robot, graph=graph, first_goal_id=self._next_goal_id)
        if graph is None:
            mission.event("graph/state unavailable at start: starting from an empty graph")
        final = run_mission(mission, self.io)
        self._next_goal_id = mission._next_goal_id
        self.node.count("missions")
        log.info("mission end", extra=kv(mission=cmd.mission_id, reason=final.reason, steps=final.step,
                                         coverage=round(final.coverage, 3), converged=final.converged))


def run(cfg: PlannerConfig) -> None:
    """Run the planner until SIGTERM/SIGINT."""
    with Node("planner", cfg.bus) as node:
        svc = PlannerService(node, cfg)
        svc.worker.start()
        if cfg.autostart:
            svc.commands.put(MissionCommand(command="start", mission_id=cfg.mission_id, method=cfg.method,
                                            max_observations=cfg.max_observations))
        node.spin()
        svc.abort.set()
        svc.worker.join(timeout=5.0)
        if svc.worker.is_alive():
            log.warning("mission worker still busy at shutdown")


def main(argv: list[str] | None = None) -> None:
    """``python -m services.planner [--config PATH]``."""
    parser = argparse.ArgumentParser(prog="services.planner", description="SCOUT planner (UGT / lawnmower)")
    parser.add_argument("--config", help="YAML or JSON file with PlannerConfig fields")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(PlannerConfig, path=args.config)
    except (ConfigError, OSError) as exc:
        print(f"planner: bad configuration: {exc}", file=sys.stderr)
        sys.exit(2)
    setup_logging("planner", level=cfg.log_level, json_lines=cfg.log_json)
    run(cfg)
