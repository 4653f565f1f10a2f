"""The bridge process between an emulated ROS 2 robot and the real perception and graph services.

The ROS side is an independent Zenoh session that publishes CDR made by rosbags (tests/bridge/rosside.py) on
rmw_zenoh key expressions and decodes what the bridge sends with rosbags; no ROS 2 installation is involved."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from common import keys as K
from common.bus import Node, open_session
from common.messages import Frame, Goal, GoalResult, GroundTruth, SceneGraph
from common.testing import LoopbackBus, RouterSession, ServiceProcess, start_service, wait_until
from tests.bridge import rosside as R

NS = "/robot1"
CAMERA = "camera_color_optical_frame"
TOPICS = {"colour": f"{NS}/camera/color/image_raw", "depth": f"{NS}/camera/aligned_depth_to_color/image_raw",
          "camera_info": f"{NS}/camera/color/camera_info", "segmentation": f"{NS}/camera/segmentation",
          "tf": "/tf", "tf_static": "/tf_static"}
TYPES = {"colour": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image", "segmentation": "sensor_msgs/msg/Image",
         "camera_info": "sensor_msgs/msg/CameraInfo", "tf": "tf2_msgs/msg/TFMessage",
         "tf_static": "tf2_msgs/msg/TFMessage"}
#: Publication order within one stamp: the colour image last, so that it finds its depth at once.
ORDER = ("tf_static", "tf", "camera_info", "segmentation", "depth", "colour")
Scene = tuple[Frame, GroundTruth, tuple[float, float, float], list[str]]


@pytest.fixture(scope="module")
def scene() -> Iterator[Scene]:
    """One simulator render of the challenging scene (320x240, with segmentation), its truth and the base pose."""
    from services.sim.scenario import load_scenario
    from services.sim.world import World

    scenario = load_scenario("challenging")
    with World.from_scenario(scenario, renderer="tiny", width=320, height=240) as world:
        pose = world.start_pose
        r = world.render(world.camera_pose_for(pose))
        frame = Frame(frame_id=0, goal_id=0, stamp_s=0.0, T_world_cam=r.T_world_cam, intrinsics=r.intrinsics,
                      rgb=r.rgb, depth=r.depth, segmentation=r.segmentation)
        yield frame, world.ground_truth(), (pose.x_m, pose.y_m, pose.yaw_rad), list(scenario.vocabulary)


class RosRobot:
    """The emulated robot: puts rosbags CDR with rmw_zenoh attachments, collects what the bridge publishes."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.seq = 0
        self.received: dict[str, list[bytes]] = {}
        self.lock = threading.Lock()
        self.subs: list[zenoh.Subscriber] = []

    def put(self, key: str, payload: bytes) -> None:
        self.seq += 1
        self.session.put(key, payload, attachment=R.attachment(self.seq, 1_700_000_000_000_000_000 + self.seq))

    def send(self, role: str, msg: object) -> None:
        self.put(R.key(0, TOPICS[role], TYPES[role]), R.cdr(msg))

    def listen(self, name: str, fq_topic: str, ros_type: str) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            with self.lock:
                self.received.setdefault(name, []).append(sample.payload.to_bytes())
        self.subs.append(self.session.declare_subscriber(R.key(0, fq_topic, ros_type), on_sample))

    def last(self, name: str) -> bytes | None:
        with self.lock:
            got = self.received.get(name)
            return got[-1] if got else None


def test_ros_robot_frames_reach_the_graph_goals_reach_nav2_markers_reach_rviz(
        bus: LoopbackBus, client: Node, scene: Scene) -> None:
    frame, truth, (x, y, yaw), vocabulary = scene
    client.queryable(K.GROUND_TRUTH, lambda _req: truth)  # the simulated backend's privileged labels
    results: list[GoalResult] = []
    graphs: list[SceneGraph] = []
    client.subscribe(K.GOAL_RESULT, results.append)
    client.subscribe(K.GRAPH_UPDATE, graphs.append)
    env = bus.env()
    procs: list[ServiceProcess] = []
    # The robot's side: a router of its own with no Zenoh namespace (rmw_zenohd's stand-in), which the bridge
    # reaches through its second session (SCOUT_ROS__CONNECT); SCOUT's bus keeps its test namespace.
    ros_bus = LoopbackBus(namespace="")
    ros_router = RouterSession(ros_bus).__enter__()
    try:
        ros_session = open_session(ros_bus.peer_config())
    except BaseException:
        ros_router.__exit__()  # the router must not outlive a failed start
        raise
    robot: RosRobot | None = None
    try:
        robot = RosRobot(ros_session)
        procs.append(start_service("services.bridge", env={
            **env, "SCOUT_ROS__CONNECT": ros_bus.endpoint, "SCOUT_ROS__NAMESPACE": NS,
            "SCOUT_ROS__SEGMENTATION_TOPIC": "camera/segmentation",
            "SCOUT_GOAL_TIMEOUT_S": "5"}))
        procs.append(start_service("services.perception", env={
            **env, "SCOUT_BACKEND": "simulated", "SCOUT_VOCABULARY": ",".join(vocabulary)}))
        procs.append(start_service("services.graph", env={**env, "SCOUT_FRAME_WAIT_S": "2"}))
        robot.listen("goal", f"{NS}/goal_pose", "geometry_msgs/msg/PoseStamped")
        robot.listen("markers", f"{NS}/scout/scene_graph/markers", "visualization_msgs/msg/MarkerArray")
        robot.listen("json", f"{NS}/scout/scene_graph/json", "std_msgs/msg/String")
        missing = client.wait_for_services(["bridge", "perception", "graph"], timeout_s=60)
        assert not missing, "\n".join(p.log_text()[-3000:] for p in procs)
        assert procs[0].wait_for_log("bridge ready", timeout_s=20), procs[0].log_text()

        # rmw_zenoh liveliness tokens: what `ros2 node list` / `ros2 topic list` read.
        expected = ["/NN/%/%robot1/scout_bridge",
                    "/MP/%/%robot1/scout_bridge/%robot1%goal_pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_",
                    "/MS/%/%robot1/scout_bridge/%robot1%camera%color%image_raw/sensor_msgs::msg::dds_::Image_/"
                    + R.HASHES["sensor_msgs/msg/Image"] + "/::,10:,:,:,,",
                    "/MP/%/%robot1/scout_bridge/%robot1%scout%scene_graph%markers/"
                    "visualization_msgs::msg::dds_::MarkerArray_/"]
        tokens: list[str] = []

        def all_tokens() -> bool:
            tokens[:] = [str(r.ok.key_expr) for r in ros_session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
                         if r.ok is not None]
            return all(any(e in t for t in tokens) for e in expected)

        assert wait_until(all_tokens, timeout_s=15), tokens
        assert len({t.split("/")[2] for t in tokens}) == 1  # one session id: the bridge's ROS session

        # Samples on different topics may arrive in any order: each check waits until the bridge has them
        # before the clock (message time) is moved on.
        def counters() -> dict[str, int]:
            stats = client.get_stats("bridge")
            return stats.counters if stats is not None else {}

        def refused(*reasons: str) -> bool:
            got = counters()
            return all(got.get(f"ros.rejected.{r}", 0) >= 1 for r in reasons)

        def sent_all(base: dict[str, int], roles: tuple[str, ...]) -> bool:
            got = counters()
            return all(got.get(f"ros.rx.{r}", 0) > base.get(f"ros.rx.{r}", 0) for r in roles)

        # Images before any camera info: refused once the clock has moved past the wait.
        early = R.frame_messages(frame, stamp_s=50.0, T_world_base=R.base_matrix(x, y, yaw), camera_frame=CAMERA)
        base = counters()
        for role in ("tf_static", "tf", "segmentation", "depth", "colour"):
            robot.send(role, early[role])
        assert wait_until(lambda: sent_all(base, ("segmentation", "depth", "colour")), timeout_s=10)
        robot.send("tf", R.tf_message(R.transform(51.0, "map", "base_link", R.base_matrix(x, y, yaw))))
        assert wait_until(lambda: refused("missing_camera_info"), timeout_s=10), str(sorted(counters().items()))

        # A planner goal becomes a PoseStamped on goal_pose.
        goal_pub = client.publisher(K.GOAL)
        assert wait_until(lambda: goal_pub.has_subscribers, timeout_s=10)
        goal_pub.put(Goal(goal_id=1, x_m=x, y_m=y, yaw_rad=yaw, kind="manual"))
        assert wait_until(lambda: robot.last("goal") is not None, timeout_s=10), procs[0].log_text()
        pose = R.TS.deserialize_cdr(robot.last("goal"), "geometry_msgs/msg/PoseStamped")
        assert pose.header.frame_id == "map"
        assert math.isclose(pose.pose.position.x, x) and math.isclose(pose.pose.position.y, y)
        assert math.isclose(2 * math.atan2(pose.pose.orientation.z, pose.pose.orientation.w), yaw, abs_tol=1e-9)

        # The robot "arrives" and streams its camera: the bridge answers the goal with a frame.
        T_world_base = R.base_matrix(x, y, yaw)
        stamp = [100.0]

        def stream_once() -> bool:
            msgs = R.frame_messages(frame, stamp_s=stamp[0], T_world_base=T_world_base, camera_frame=CAMERA)
            for role in ORDER:
                robot.send(role, msgs[role])
            stamp[0] += 0.1
            return bool(results)

        assert wait_until(stream_once, timeout_s=20, period_s=0.1), procs[0].log_text()[-3000:]
        res = results[0]
        assert res.goal_id == 1 and res.reached and res.frame_id >= 0, res
        assert res.T_world_cam is not None and np.allclose(res.T_world_cam, frame.T_world_cam, atol=1e-6)
        assert wait_until(lambda: any(g.frame_id == res.frame_id and g.nodes for g in graphs), timeout_s=30), (
            procs[1].log_text()[-2000:] + procs[2].log_text()[-2000:])
        state: SceneGraph = client.get(K.GRAPH_STATE, timeout_s=5)
        assert state is not None and len(state.nodes) >= 3

        # The scene graph as RViz would get it.
        def markers_match() -> bool:
            data = robot.last("markers")
            if data is None:
                return False
            arr = R.TS.deserialize_cdr(data, "visualization_msgs/msg/MarkerArray")
            cubes = {m.id: m for m in arr.markers if m.ns == "scout_objects"}
            return set(cubes) == {n.node_id for n in state.nodes}
        assert wait_until(markers_match, timeout_s=10)
        arr = R.TS.deserialize_cdr(robot.last("markers"), "visualization_msgs/msg/MarkerArray")
        assert arr.markers[0].action == 3  # DELETEALL first: nodes merged away leave no stale boxes
        cubes = {m.id: m for m in arr.markers if m.ns == "scout_objects"}
        labels = {m.id: m.text for m in arr.markers if m.ns == "scout_labels"}
        for n in state.nodes:
            c = (n.box_min + n.box_max) / 2
            m = cubes[n.node_id]
            assert m.type == 1 and np.allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z], c)
            assert np.allclose([m.scale.x, m.scale.y, m.scale.z], np.maximum(n.box_max - n.box_min, 0.01))
            assert labels[n.node_id].startswith(n.label + " ")
        lines = [m for m in arr.markers if m.ns == "scout_relations"]
        assert sum(len(m.points) for m in lines) == 2 * len(state.edges)
        text = R.TS.deserialize_cdr(robot.last("json"), "std_msgs/msg/String").data
        assert '"nodes"' in text and text.count('"label"') >= len(state.nodes)

        # Bad ROS input: refused with a counted reason, the bridge keeps going.
        msgs = R.frame_messages(frame, stamp_s=stamp[0], T_world_base=T_world_base, camera_frame=CAMERA)
        bad = msgs["colour"]
        bad.encoding = "yuv422"
        robot.send("colour", bad)  # wrong_encoding
        short = R.frame_messages(frame, stamp_s=stamp[0], T_world_base=T_world_base)["depth"]
        short.data = short.data[: len(short.data) // 2]
        robot.send("depth", short)  # size_mismatch
        robot.put(R.key(0, TOPICS["colour"], "sensor_msgs/msg/Image").rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64,
                  R.cdr(msgs["colour"]))  # type_hash_mismatch
        robot.put(R.key(0, TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo"), b"\x00\x01\x00\x00\xff")  # bad_cdr
        first = ("wrong_encoding", "size_mismatch", "type_hash_mismatch", "bad_cdr")
        assert wait_until(lambda: refused(*first), timeout_s=10), (str(sorted(counters().items())),
                                                                    procs[0].log_text()[-3000:])
        images = ("segmentation", "depth", "colour")
        for camera_frame, dt, reason in (("nowhere_frame", 1.0, "unknown_tf"), (CAMERA, 6.0, "stale_tf")):
            base = counters()
            late = R.frame_messages(frame, stamp_s=stamp[0] + dt - 1.0, T_world_base=T_world_base,
                                    camera_frame=camera_frame)  # stale: 5 s after the last TF
            for role in images:
                robot.send(role, late[role])
            assert wait_until(lambda base=base: sent_all(base, images), timeout_s=10)
            clock = R.frame_messages(frame, stamp_s=stamp[0] + dt, T_world_base=T_world_base)["depth"]
            robot.send("depth", clock)  # moves the clock on (a TF sample would let TF interpolate up to it)
            assert wait_until(lambda reason=reason: refused(reason), timeout_s=10), (
                str(sorted(counters().items())), procs[0].log_text()[-3000:])
        # The prior map and the robot description the planner asks for.
        grid = R.T["nav_msgs/msg/OccupancyGrid"](
            header=R.header(stamp[0], "map"), info=R.T["nav_msgs/msg/MapMetaData"](
                map_load_time=R.T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), resolution=0.05, width=4,
                height=2, origin=R.T["geometry_msgs/msg/Pose"](
                    position=R.T["geometry_msgs/msg/Point"](x=-2.0, y=-1.0, z=0.0),
                    orientation=R.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
            data=np.array([0, 0, 100, -1, 0, 100, 100, 0], np.int8))
        robot.put(R.key(0, f"{NS}/map", "nav_msgs/msg/OccupancyGrid"), R.cdr(grid))
        assert wait_until(lambda: counters().get("ros.map", 0) >= 1, timeout_s=10)
        occ = client.get(K.OCCUPANCY, timeout_s=5)
        assert occ is not None and occ.grid.tolist() == [[0, 0, 100, -1], [0, 100, 100, 0]]
        assert (occ.origin_x_m, occ.origin_y_m, occ.resolution_m) == (-2.0, -1.0, 0.05)
        desc = client.get(K.ROBOT, timeout_s=5)
        assert desc is not None and desc.intrinsics == frame.intrinsics
        assert math.isclose(desc.camera_height_m, float(frame.T_world_cam[2, 3]), abs_tol=1e-9)

        # A goal the robot never reaches: answered reached=false after the timeout (5 s here).
        goal_pub.put(Goal(goal_id=2, x_m=x + 3.0, y_m=y, yaw_rad=yaw, kind="manual"))
        assert wait_until(lambda: any(r.goal_id == 2 for r in results), timeout_s=15), procs[0].log_text()[-2000:]
        miss = next(r for r in results if r.goal_id == 2)
        assert not miss.reached and miss.frame_id == -1 and "not reached within 5 s" in miss.reason
        assert math.isclose(miss.base_pose.x_m, x) and math.isclose(miss.base_pose.y_m, y)

        log = procs[0].log_text()
        assert "ROS input rejected" in log and "yuv422" in log and "nowhere_frame" in log
        assert all(p.alive() for p in procs)
    finally:
        for sub in robot.subs if robot is not None else []:
            sub.undeclare()
        ros_session.close()
        ros_router.__exit__()
        for p in reversed(procs):
            p.stop()
