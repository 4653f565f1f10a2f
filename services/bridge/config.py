"""Configuration of the ROS 2 bridge (environment: ``SCOUT_<FIELD>``, ``SCOUT_ROS__<FIELD>``, e.g.
``SCOUT_ROS__NAMESPACE=/robot1``, ``SCOUT_ROS__COLOUR_TOPIC=camera/color/image_raw``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.bus import BusConfig
from services.bridge import rmw
from services.bridge.sync import SyncParams


@dataclass(kw_only=True)
class RosConfig:
    """The ROS 2 side: domain, namespace, topic names (relative names resolve in ``namespace``) and frames."""

    domain_id: int = 0  # ROS_DOMAIN_ID
    namespace: str = ""  # the robot's ROS namespace, e.g. /robot1 ("" = root)
    node_name: str = "scout_bridge"  # the name `ros2 node list` shows
    # Zenoh endpoints of the ROS side (rmw_zenohd, tcp/localhost:7447 by default on a robot); empty: the ROS keys
    # travel on the SCOUT bus session (one router for both, SCOUT's bus namespace "").
    connect: list[str] = field(default_factory=list)
    colour_topic: str = "camera/color/image_raw"
    depth_topic: str = "camera/aligned_depth_to_color/image_raw"
    camera_info_topic: str = "camera/color/camera_info"
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    pose_topic: str = ""  # with pose_source "pose": geometry_msgs/PoseStamped of the camera optical frame
    segmentation_topic: str = ""  # simulator bags only: 32SC1 object ids (the simulated perception backend)
    map_topic: str = "map"
    goal_topic: str = "goal_pose"  # Nav2's bt_navigator subscribes here
    markers_topic: str = "scout/scene_graph/markers"
    graph_json_topic: str = "scout/scene_graph/json"
    world_frame: str = "map"
    base_frame: str = "base_link"
    camera_frame: str = ""  # "" = the colour image's header frame_id
    pose_source: str = "tf"  # tf | pose

    def __post_init__(self) -> None:
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id must be within [0, 232], got {self.domain_id}")
        if self.pose_source not in ("tf", "pose"):
            raise ValueError(f"pose_source must be tf or pose, got {self.pose_source!r}")
        if self.pose_source == "pose" and not self.pose_topic:
            raise ValueError("pose_source pose needs pose_topic")
        if not self.node_name.replace("_", "a").isalnum():
            raise ValueError(f"node_name must be letters, digits and underscores, got {self.node_name!r}")
        for name in ("colour_topic", "depth_topic", "camera_info_topic", "tf_topic", "tf_static_topic", "map_topic",
                     "goal_topic", "markers_topic", "graph_json_topic", "pose_topic", "segmentation_topic"):
            value = getattr(self, name)
            if value:
                try:
                    rmw.qualified_name(self.namespace, value)
                except rmw.RmwNameError as exc:
                    raise ValueError(f"{name}: {exc}") from exc

    def topic(self, name: str) -> str:
        """Fully qualified name of one configured topic."""
        return rmw.qualified_name(self.namespace, name)


@dataclass(kw_only=True)
class BridgeConfig:
    """Bridge parameters: sync tolerances, goal arrival, what the planner is told about the robot."""

    bus: BusConfig = field(default_factory=BusConfig)
    ros: RosConfig = field(default_factory=RosConfig)
    log_level: str = "INFO"
    log_json: bool = False
    sync_tolerance_s: float = 0.05  # colour/depth/pose stamps must lie this close
    sync_max_wait_s: float = 0.5  # a colour image waits this long (message time) for its depth, camera info, pose
    # Arrival at a goal: the robot's pose (TF world_frame <- base_frame) within these of the goal; Nav2's defaults
    # are 0.25 m and 0.25 rad (SimpleGoalChecker).
    goal_tolerance_xy_m: float = 0.25
    goal_tolerance_yaw_rad: float = 0.25
    goal_timeout_s: float = 120.0  # no arrival by then: GoalResult reached=False
    frame_after_arrival_s: float = 3.0  # how long to wait for the first synchronised frame after arrival
    stream_hz: float = 0.0  # also publish synchronised frames between goals at most this often (0: only on arrival)
    footprint_radius_m: float = 0.25  # sim/robot as the planner needs it
    max_range_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("sync_tolerance_s", "sync_max_wait_s", "goal_timeout_s", "frame_after_arrival_s",
                     "footprint_radius_m", "max_range_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.goal_tolerance_xy_m < 0 or not 0 <= self.goal_tolerance_yaw_rad <= math.pi:
            raise ValueError("goal_tolerance_xy_m must be >= 0 and goal_tolerance_yaw_rad within [0, pi]")
        if self.stream_hz < 0:
            raise ValueError(f"stream_hz must be >= 0, got {self.stream_hz}")

    def sync_params(self) -> SyncParams:
        """The synchroniser's parameters from this configuration."""
        r = self.ros
        return SyncParams(tolerance_s=self.sync_tolerance_s, max_wait_s=self.sync_max_wait_s,
                          world_frame=r.world_frame, camera_frame=r.camera_frame, pose_source=r.pose_source,
                          use_segmentation=bool(r.segmentation_topic))
