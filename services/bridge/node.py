"""The ROS 2 bridge on the bus: a robot's camera, TF and map in as ``sim/frame`` / ``map/occupancy`` /
``sim/robot``; ``planner/goal`` out as Nav2's ``goal_pose`` with arrival answered as ``sim/goal_result``; the scene
graph out as a MarkerArray and as JSON. It stands where the simulator stands in the closed loop."""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass

import zenoh

from common import keys as K
from common.bus import BusConfig, Node, open_session
from common.log import kv
from common.messages import BasePose, DecodeError, Frame, Goal, GoalResult, OccupancyMap, RobotDescription, SceneGraph
from common.service import service_main
from services.bridge import convert, rmw
from services.bridge.config import BridgeConfig
from services.bridge.convert import RosInputError
from services.bridge.ingest import GoalTracker, RosIngest
from services.bridge.rosside import RosEndpoint
from services.bridge.sync import Assembled

log = logging.getLogger("scout.bridge")
#: Received ROS messages waiting for the worker; more are dropped (counted): the newest images matter.
INBOX = 64
#: Per reason, the first few refusals are logged, then every LOG_EVERY-th (a 30 Hz camera with a wrong encoding).
LOG_FIRST, LOG_EVERY = 5, 100


@dataclass
class _Awaiting:
    """A reached goal waiting for its first frame taken after the arrival (message time ``after_s``)."""

    goal_id: int
    after_s: float
    deadline_s: float
    pose: BasePose


class Bridge:
    """The worker: drains received ROS messages, assembles frames, tracks goals, publishes on both sides."""

    def __init__(self, cfg: BridgeConfig, node: Node, ros: RosEndpoint) -> None:
        self.cfg, self.node, self.ros = cfg, node, ros
        ros.on_reject = self.refuse  # before any subscription exists: its callbacks may run at once
        self.ingest = RosIngest(cfg.sync_params())
        self.inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=INBOX)
        self.logged: Counter[str] = Counter()
        self.tracker = GoalTracker(cfg.goal_tolerance_xy_m, cfg.goal_tolerance_yaw_rad, cfg.goal_timeout_s)
        self.awaiting: _Awaiting | None = None
        self.last_goal_id = 0
        self.last_stream_s = -math.inf
        self.latest: Assembled | None = None
        self.lock = threading.Lock()
        self.occupancy: OccupancyMap | None = None
        self.frame_pub = node.publisher(K.FRAME, block=True)
        self.result_pub = node.publisher(K.GOAL_RESULT)
        self.goals = node.subscribe_latest(K.GOAL)
        self.graphs = node.subscribe_latest(K.GRAPH_UPDATE)
        r = cfg.ros
        self.goal_pub = ros.publisher(r.topic(r.goal_topic), rmw.POSE_STAMPED)
        self.marker_pub = ros.publisher(r.topic(r.markers_topic), rmw.MARKER_ARRAY, transient_local=True)
        self.json_pub = ros.publisher(r.topic(r.graph_json_topic), rmw.STRING, transient_local=True)
        roles = {"colour": r.colour_topic, "depth": r.depth_topic, "camera_info": r.camera_info_topic,
                 "tf": r.tf_topic, "tf_static": r.tf_static_topic, "pose": r.pose_topic if r.pose_source == "pose"
                 else "", "segmentation": r.segmentation_topic}
        self.role_topics = {role: r.topic(name) for role, name in roles.items() if name}
        for role, fq in self.role_topics.items():
            ros.subscribe(fq, convert_type(role), self._receiver(role), transient_local=role == "tf_static")
        ros.subscribe(r.topic(r.map_topic), rmw.OCCUPANCY_GRID, self._on_map, transient_local=True)
        node.queryable(K.OCCUPANCY, lambda _req: self.occupancy)
        node.queryable(K.ROBOT, lambda _req: self.robot_description())

    # -- receiving (Zenoh threads: short) ----------------------------------------------------------------------------
    def _receiver(self, role: str):  # type: ignore[no-untyped-def]
        def receive(data: bytes) -> None:
            self.node.count(f"ros.rx.{role}")
            try:
                self.inbox.put_nowait((role, data))
            except queue.Full:
                self.node.count(f"ros.dropped.{role}")
        return receive

    def _on_map(self, data: bytes) -> None:
        try:
            grid = convert.occupancy_grid_to_map(convert.deserialize(data, rmw.OCCUPANCY_GRID))
        except (RosInputError, DecodeError) as exc:
            self.refuse(self.cfg.ros.topic(self.cfg.ros.map_topic), getattr(exc, "reason", "bad_map"), str(exc))
            return
        self.occupancy = grid
        self.node.count("ros.map")
        log.info("prior map received", extra=kv(cells=f"{grid.grid.shape[1]}x{grid.grid.shape[0]}",
                                                resolution_m=grid.resolution_m))

    def refuse(self, topic: str, reason: str, detail: str) -> None:
        """Count a refused ROS input by reason; log the first few of each reason and then every LOG_EVERY-th."""
        self.node.count(f"ros.rejected.{reason}")
        self.logged[reason] += 1
        n = self.logged[reason]
        if n <= LOG_FIRST or n % LOG_EVERY == 0:
            log.warning("ROS input rejected", extra=kv(topic=topic, reason=reason, detail=detail, count=n))

    # -- worker (main thread) ----------------------------------------------------------------------------------------
    def tick(self) -> None:
        deadline = time.monotonic() + 0.05
        while time.monotonic() < deadline:
            try:
                role, data = self.inbox.get_nowait()
            except queue.Empty:
                break
            done, failed = self.ingest.handle(role, data)
            for exc in failed:
                self.refuse(self.role_topics.get(role, role), exc.reason, exc.detail)
            for a in done:
                self._on_assembled(a)
        self._goals()
        graph = self.graphs.get(timeout_s=0.0)
        if graph is not None:
            self._publish_graph(graph)

    def _on_assembled(self, a: Assembled) -> None:
        with self.lock:
            self.latest = a
        self.node.count("frames.synchronised")
        w = self.awaiting
        if w is not None and a.stamp_s >= w.after_s:
            frame = self._publish_frame(a, goal_id=w.goal_id)
            self.awaiting = None
            if frame is not None:
                self._answer(w.goal_id, True, "reached", pose=w.pose, frame=frame)
            return
        now = time.monotonic()
        if self.cfg.stream_hz > 0 and now - self.last_stream_s >= 1.0 / self.cfg.stream_hz:
            self.last_stream_s = now
            self._publish_frame(a, goal_id=self.last_goal_id)

    def _publish_frame(self, a: Assembled, *, goal_id: int) -> Frame | None:
        try:
            frame = self.ingest.to_frame(a, goal_id=goal_id)
        except RosInputError as exc:
            self.refuse(self.role_topics["colour"], exc.reason, exc.detail)
            return None
        self.frame_pub.put(frame)
        self.node.count("frames")
        return frame

    def robot_pose(self) -> BasePose | None:
        """The base's latest pose in the world frame from TF (None when TF does not have it)."""
        r = self.cfg.ros
        try:
            T = self.ingest.sync.tf.lookup(r.world_frame, r.base_frame, None, tolerance_s=math.inf)
        except RosInputError:
            return None
        x, y, yaw = convert.planar_pose(T)
        return BasePose(x_m=x, y_m=y, yaw_rad=yaw)

    def _goals(self) -> None:
        now = time.monotonic()
        goal: Goal | None = self.goals.get(timeout_s=0.0)
        if goal is not None:
            old = self.tracker.start(goal, now)
            if old is not None:
                self._answer(old.goal_id, False, f"superseded by goal {goal.goal_id}", pose=self.robot_pose())
            if self.awaiting is not None:  # a reached goal still waiting for its frame: answer it frameless
                self._answer(self.awaiting.goal_id, True, "reached; superseded before a frame came",
                             pose=self.awaiting.pose)
                self.awaiting = None
            self.last_goal_id = goal.goal_id
            r = self.cfg.ros
            self.goal_pub.put_msg(convert.goal_to_pose_stamped(goal, frame_id=r.world_frame, stamp=time.time()))
            self.node.count("goals.sent")
            log.info("goal sent to Nav2", extra=kv(goal_id=goal.goal_id, x_m=round(goal.x_m, 3),
                                                   y_m=round(goal.y_m, 3), yaw_rad=round(goal.yaw_rad, 3)))
        arrival = self.tracker.check(self.robot_pose() if self.tracker.goal is not None else None, now)
        if arrival is not None:
            if arrival.reached and arrival.pose is not None:
                self.awaiting = _Awaiting(arrival.goal_id, self.ingest.sync.clock_s, now +
                                          self.cfg.frame_after_arrival_s, arrival.pose)
            else:
                self._answer(arrival.goal_id, False, arrival.reason, pose=arrival.pose)
        w = self.awaiting
        if w is not None and now > w.deadline_s:
            self.awaiting = None
            self._answer(w.goal_id, True, f"reached; no synchronised frame within {self.cfg.frame_after_arrival_s:g}"
                                          " s", pose=w.pose)

    def _answer(self, goal_id: int, reached: bool, reason: str, *, pose: BasePose | None,
                frame: Frame | None = None) -> None:
        result = GoalResult(goal_id=goal_id, reached=reached, reason=reason[:500],
                            frame_id=frame.frame_id if frame is not None else -1,
                            base_pose=pose or BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0),
                            T_world_cam=frame.T_world_cam if frame is not None else None, stamp_s=time.time())
        self.result_pub.put(result)
        self.node.count("goals.reached" if reached else "goals.failed")
        log.info("goal answered", extra=kv(goal_id=goal_id, reached=reached, reason=reason,
                                           frame_id=result.frame_id))

    def _publish_graph(self, graph: SceneGraph) -> None:
        stamp = time.time()
        self.marker_pub.put_msg(convert.graph_to_marker_array(graph, frame_id=self.cfg.ros.world_frame, stamp=stamp))
        self.json_pub.put_msg(convert.graph_to_json_string(graph))
        self.node.count("graphs.published")

    def robot_description(self) -> RobotDescription | None:
        """The camera and footprint for the planner: intrinsics from CameraInfo, height and pitch from the latest
        synchronised frame's pose; None until the first frame."""
        with self.lock:
            a = self.latest
        if a is None:
            return None
        T = a.T_world_cam
        pitch = math.asin(max(-1.0, min(1.0, -float(T[2, 2]))))
        return RobotDescription(intrinsics=a.intrinsics, camera_height_m=max(1e-3, float(T[2, 3])),
                                camera_pitch_rad=pitch, footprint_radius_m=self.cfg.footprint_radius_m,
                                max_range_m=self.cfg.max_range_m,
                                start_pose=self.robot_pose() or BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0))


def convert_type(role: str) -> str:
    """The ROS type of an input role."""
    from services.bridge.ingest import ROLE_TYPES

    return ROLE_TYPES[role]


#: Zenoh timestamps on every sample: the advanced publishers behind TRANSIENT_LOCAL topics refuse to start without.
TIMESTAMPING = {"timestamping/enabled": {"router": True, "peer": True, "client": True}}


def run(cfg: BridgeConfig) -> None:
    """Serve the bridge until SIGTERM/SIGINT."""
    bus = dataclasses.replace(cfg.bus, extra={**TIMESTAMPING, **cfg.bus.extra})
    with Node("bridge", bus) as node:
        ros_session: zenoh.Session | None = None
        ros: RosEndpoint | None = None
        r = cfg.ros
        try:
            if r.connect:  # the robot's rmw_zenohd: a second session, no SCOUT namespace on its keys
                ros_session = open_session(BusConfig(mode="peer", connect=r.connect, robot=cfg.bus.robot,
                                                     extra=dict(TIMESTAMPING)), stop=node.stopping)
            ros = RosEndpoint(ros_session or node.session, domain_id=r.domain_id, namespace=r.namespace,
                              node_name=r.node_name)
            bridge = Bridge(cfg, node, ros)
            log.info("bridge ready", extra=kv(domain_id=r.domain_id, namespace=r.namespace or "/",
                                              topics=sorted(bridge.role_topics.values()), session=ros.session_id))
            node.spin(tick=bridge.tick, period_s=0.005)
        finally:
            if ros is not None:
                ros.close()
            if ros_session is not None:
                ros_session.close()


def main(argv: list[str] | None = None) -> None:
    """``python -m services.bridge [--config PATH]``: exit code 2 on a bad configuration."""
    service_main("bridge", BridgeConfig, run, argv=argv, description=__doc__)
