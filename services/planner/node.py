"""The planner service on the bus: mission commands in, goals and mission status out.

Takes ``mission/command`` (puts, answered on ``mission/command_reply``, and queries, answered directly: a
``CommandReply`` for every command), subscribes ``sim/goal_result`` and ``graph/update``; queries
``map/occupancy``, ``sim/robot`` and ``graph/state``; publishes ``planner/goal`` and ``mission/status``. Missions
run on one worker thread (``run_mission`` from the pure core); zenoh callbacks only file messages into thread-safe
buffers.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from common import keys as K
from common.bus import Node, RequestError
from common.fileio import atomic_write_bytes
from common.log import kv
from common.memory import node_trimmer
from common.messages import (
    CommandReply,
    Goal,
    GoalResult,
    MissionCommand,
    MissionStatus,
    OccupancyMap,
    RobotDescription,
    SceneGraph,
)
from common.service import service_main
from services.planner.config import METHODS, PlannerConfig
from services.planner.mission import Mission, run_mission
from services.planner.team import TeamBoard, View

log = logging.getLogger("scout.planner")

_KEEP = 64  # recent goal results / graph updates kept for matching
STATE_FILE = "mission_state.json"


def write_state(path: Path, state: dict[str, object]) -> None:
    """Write the mission state atomically (temp file, fsync, rename): a reader never sees a torn file."""
    atomic_write_bytes(path, json.dumps(state).encode())


def read_state(path: Path) -> dict[str, object] | None:
    """The persisted state of a mission that was still running, or None (none, finished, or unreadable: logged)."""
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.error("mission state unreadable, not resuming", extra=kv(path=str(path), error=str(exc)))
        return None
    if not isinstance(state, dict) or state.get("done", True):
        return None
    return state


class _Keyed:
    """Recent messages by an integer key, with their arrival times and a condition to wait on (filled from zenoh
    callbacks)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._cond = threading.Condition()
        self._items: OrderedDict[int, tuple[float, object]] = OrderedDict()
        self.clock = clock
        self.stale = 0  # items refused by ``wait`` because they arrived before they could have been an answer

    def put(self, key: int, item: object) -> None:
        with self._cond:
            self._items[key] = (self.clock(), item)
            self._items.move_to_end(key)
            while len(self._items) > _KEEP:
                self._items.popitem(last=False)
            self._cond.notify_all()

    def wait(self, key: int, timeout_s: float, *events: threading.Event,
             not_before_s: float | None = None) -> object | None:
        """Take item ``key``, waiting up to ``timeout_s``; None at the deadline or as soon as any event is set.

        An item that arrived before ``not_before_s`` (this clock) cannot answer the request sent then: it is
        dropped (counted in ``stale``) and the wait goes on for one that arrives later."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if key in self._items:
                    arrived_s, item = self._items.pop(key)
                    if not_before_s is None or arrived_s >= not_before_s:
                        return item
                    self.stale += 1
                    continue
                left = deadline - time.monotonic()
                if left <= 0 or any(e.is_set() for e in events):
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
        self.mission: Mission | None = None  # the running mission (for events and persistence)
        self.state_file = Path(cfg.state_dir) / STATE_FILE if cfg.state_dir else None
        # Set by liveliness when a peer comes back, so that a wait on something the dead peer owed ends early.
        self.sim_back = threading.Event()
        self.pipeline_back = threading.Event()  # graph or perception
        self._last_goal: Goal | None = None
        # When the current goal was published (the results' clock): a goal result or a graph update that arrived
        # earlier cannot answer it (a peer that pre-announced the next frame id, a stale update from an older run).
        self._goal_sent_s: float | None = None

    def _event(self, text: str) -> None:
        if self.mission is not None:
            self.mission.event(text)

    def publish_goal(self, goal: Goal) -> None:
        self.sim_back.clear()
        self._last_goal = goal
        self._goal_sent_s = self.results.clock()
        self.goal_pub.put(goal)
        log.info("goal", extra=kv(goal_id=goal.goal_id, x_m=round(goal.x_m, 3), y_m=round(goal.y_m, 3),
                                  yaw_rad=round(goal.yaw_rad, 3), kind=goal.kind, reason=goal.reason,
                                  S_final=round(goal.scores.get("S_final", 0.0), 4)))

    def wait_goal_result(self, goal_id: int, timeout_s: float) -> GoalResult | None:
        deadline = time.monotonic() + timeout_s
        while True:
            stale = self.results.stale
            res = self.results.wait(goal_id, deadline - time.monotonic(), self.abort, self.node.stopping,
                                    self.sim_back, not_before_s=self._goal_sent_s)
            self._note_stale(self.results.stale - stale, f"goal result for goal {goal_id}", K.GOAL_RESULT)
            if res is not None or not self.sim_back.is_set() or self.should_stop():
                return res if isinstance(res, GoalResult) else None
            # The sim died with this goal in flight (its mailbox went with it): send the goal again once the new
            # sim subscribes. Moving to a goal it already reached costs the sim nothing but a new frame.
            self.sim_back.clear()
            self._wait_goal_subscriber(deadline)
            if self._last_goal is not None and self._last_goal.goal_id == goal_id:
                self._event(f"sim came back while goal {goal_id} was pending: goal re-sent")
                if self.mission is not None:
                    self.mission.allow_extra_frame()  # the first send may have rendered a frame before the outage
                self.goal_pub.put(self._last_goal)

    def _wait_goal_subscriber(self, deadline: float) -> None:
        while not self.goal_pub.has_subscribers and time.monotonic() < deadline and not self.should_stop():
            self.node.stopping.wait(0.05)

    def wait_graph_update(self, frame_id: int, timeout_s: float) -> SceneGraph | None:
        self.pipeline_back.clear()
        stale = self.updates.stale
        res = self.updates.wait(frame_id, timeout_s, self.abort, self.node.stopping, self.pipeline_back,
                                not_before_s=self._goal_sent_s)
        self._note_stale(self.updates.stale - stale, f"graph update for frame {frame_id}", K.GRAPH_UPDATE)
        if res is None and self.pipeline_back.is_set() and not self.should_stop():
            # The frame's observations died with the perception or graph process: do not wait the full timeout.
            self._event(f"graph/perception came back while frame {frame_id} was pending")
        return res if isinstance(res, SceneGraph) else None

    def _note_stale(self, count: int, what: str, key: str) -> None:
        if count > 0:
            self.node.count(f"stale.{key}", count)
            self._event(f"{what} arrived before goal {self._last_goal.goal_id if self._last_goal else '?'} was sent:"
                        " it answers no goal of this mission, ignored")

    def query_graph_state(self) -> SceneGraph | None:
        return self.node.get(K.GRAPH_STATE, timeout_s=self.cfg.fetch_timeout_s)

    def query_map_and_robot(self) -> tuple[OccupancyMap | None, RobotDescription | None]:
        occ = self.node.get(K.OCCUPANCY, timeout_s=self.cfg.fetch_timeout_s)
        robot = self.node.get(K.ROBOT, timeout_s=self.cfg.fetch_timeout_s)
        return occ, robot

    def publish_status(self, status: MissionStatus) -> None:
        if self.state_file is not None and self.mission is not None:
            # Persist before announcing: a status that went out is never replayed differently after a restart.
            try:
                write_state(self.state_file, self.mission.snapshot())
            except OSError as exc:
                self.node.count("errors.state_write")
                log.error("mission state not written", extra=kv(path=str(self.state_file), error=str(exc)))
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
        self._resume: dict[str, object] | None = None  # the persisted running mission, taken over at start-up
        # Teammates sharing the graph: their goals (pending views) and goal results (views taken) on their keys, and
        # which frames the shared graph integrated (before any subscription can call back into it).
        self.team = TeamBoard() if cfg.team else None
        self.goal_pub = node.publisher(K.GOAL)
        self.status_pub = node.publisher(K.MISSION_STATUS)
        node.subscribe(K.GOAL_RESULT, lambda r: self.results.put(r.goal_id, r))
        node.subscribe(K.GRAPH_UPDATE, self._on_graph_update)
        node.command(K.MISSION_COMMAND, self._on_command)  # every command answered with a CommandReply
        node.watch_alive(self._on_alive)
        for mate in cfg.team:
            node.subscribe(K.GOAL, lambda g, r=mate: self._on_team_goal(r, g), robot=mate)
            node.subscribe(K.GOAL_RESULT, lambda res, r=mate: self._on_team_result(r, res), robot=mate)
            node.subscribe(K.MISSION_STATUS, lambda st, r=mate: self._on_team_status(r, st), robot=mate)
        self.io = BusMissionIO(node, cfg, self.goal_pub, self.status_pub, self.results, self.updates, self.abort,
                               self._restarts, self._restarts_lock)
        self.worker = threading.Thread(target=self._work, name="planner-mission", daemon=True)

    def _on_command(self, cmd: MissionCommand) -> CommandReply:
        if cmd.command == "start" and cmd.method not in METHODS:
            raise RequestError("invalid_field", f"method: unknown method {cmd.method!r}", field="method")
        self.node.count(f"command.{cmd.command}")
        self.abort.set()  # a start or a stop ends the running mission
        self.commands.put(cmd)
        return CommandReply(mission_id=cmd.mission_id, command=cmd.command, accepted=True, stamp_s=time.time())

    def _on_graph_update(self, graph: SceneGraph) -> None:
        self.updates.put(graph.frame_id, graph)
        if self.team is not None:  # which frames the shared graph holds: a teammate's view covers once it is in
            self.team.on_graph_update(graph.frame_id, graph.version)

    def _on_team_goal(self, robot: str, goal: Goal) -> None:
        if self.team is not None:
            self.team.on_goal(robot, goal.goal_id, View(goal.x_m, goal.y_m, goal.yaw_rad))

    def _on_team_result(self, robot: str, result: GoalResult) -> None:
        if self.team is not None:
            p = result.base_pose
            self.team.on_result(robot, result.goal_id, frame_id=result.frame_id,
                                achieved=View(p.x_m, p.y_m, p.yaw_rad))

    def _on_team_status(self, robot: str, status: MissionStatus) -> None:
        if self.team is not None:
            self.team.on_status(robot, status.mission_id, done=status.done, converged=status.converged)

    def _on_alive(self, service: str, alive: bool) -> None:
        if service not in ("sim", "graph", "perception"):
            return
        was = self._seen_alive.get(service)
        self._seen_alive[service] = alive
        if not alive and was:
            self.node.count(f"peer_lost.{service}")
            log.warning("service lost", extra=kv(service=service))
        if alive and was is False:
            with self._restarts_lock:
                self._restarts.add(service)
            (self.io.sim_back if service == "sim" else self.io.pipeline_back).set()
            self.node.count(f"peer_back.{service}")
            log.info("service came back", extra=kv(service=service))

    def resume_persisted(self) -> None:
        """At start-up: if the previous planner process left a running mission, queue it to be taken over."""
        if self.io.state_file is None:
            return
        state = read_state(self.io.state_file)
        if state is None:
            return
        try:
            cmd = MissionCommand(command="start", mission_id=str(state["mission_id"]), method=str(state["method"]),
                                 max_observations=int(state["max_steps"]))  # type: ignore[call-overload]
        except (KeyError, TypeError, ValueError) as exc:
            log.error("mission state unusable, not resuming", extra=kv(error=str(exc)))
            return
        self._resume = state
        log.info("resuming persisted mission", extra=kv(mission=cmd.mission_id, step=state.get("step")))
        self.commands.put(cmd)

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
                          occupancy=occ, robot=robot, graph=graph, first_goal_id=self._next_goal_id, team=self.team)
        resume, self._resume = self._resume, None
        if resume is not None and resume.get("mission_id") == cmd.mission_id:
            try:
                mission.restore(resume)
            except ValueError as exc:
                mission.event(f"persisted mission state not resumed: {exc}")
        if graph is None:
            mission.event("graph/state unavailable at start: starting from an empty graph")
        self.io.mission = mission
        final = run_mission(mission, self.io)
        self._next_goal_id = mission._next_goal_id
        self.node.count("missions")
        log.info("mission end", extra=kv(mission=cmd.mission_id, reason=final.reason, steps=final.step,
                                         coverage=round(final.coverage, 3), converged=final.converged))


def run(cfg: PlannerConfig) -> None:
    """Run the planner until SIGTERM/SIGINT."""
    with Node("planner", cfg.bus) as node:
        svc = PlannerService(node, cfg)
        svc.resume_persisted()
        svc.worker.start()
        if cfg.autostart:
            svc.commands.put(MissionCommand(command="start", mission_id=cfg.mission_id, method=cfg.method,
                                            max_observations=cfg.max_observations))
        node.spin(tick=node_trimmer(node).tick)  # freed receive buffers go back to the OS (common/memory.py)
        svc.abort.set()
        svc.worker.join(timeout=5.0)
        if svc.worker.is_alive():
            log.warning("mission worker still busy at shutdown")


def main(argv: list[str] | None = None) -> None:
    """``python -m services.planner [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("planner", PlannerConfig, run, argv=argv, description="SCOUT planner (UGT / lawnmower)")
