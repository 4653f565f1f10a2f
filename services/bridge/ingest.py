"""From ROS 2 CDR payloads to SCOUT frames, and goal arrival (pure: no Zenoh, no files).

``RosIngest`` is what both the bridge node (live topics) and ``scout bag`` (a recording) feed: one call per received
message, by the role its topic has in the configuration (``colour``, ``depth``, ``camera_info``, ``tf``,
``tf_static``, ``pose``, ``segmentation``). It decodes with rosbags, converts, synchronises, and turns assembled
frames into validated ``Frame`` messages; every refusal is a ``RosInputError`` with a counted reason.
``GoalTracker`` judges arrival at a planner goal from the robot's pose, or gives up after a timeout.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from common.messages import BasePose, DecodeError, Frame, Goal, validate
from services.bridge import convert, rmw
from services.bridge.convert import RosInputError
from services.bridge.sync import Assembled, FrameSync, SyncParams

#: The ROS message type of each input role.
ROLE_TYPES = {"colour": rmw.IMAGE, "depth": rmw.IMAGE, "segmentation": rmw.IMAGE, "camera_info": rmw.CAMERA_INFO,
              "tf": rmw.TF_MESSAGE, "tf_static": rmw.TF_MESSAGE, "pose": rmw.POSE_STAMPED}


@dataclass
class RosIngest:
    """Decode, convert and synchronise ROS inputs; ``rejected`` counts refusals by reason."""

    params: SyncParams = field(default_factory=SyncParams)
    next_frame_id: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.sync = FrameSync(self.params, rejected=self.rejected)  # one counter: the sync counts what it gives up

    def handle(self, role: str, data: bytes) -> tuple[list[Assembled], list[RosInputError]]:
        """One message on the topic of ``role``; returns the frames it completed and the refusals it caused."""
        try:
            self._add(role, convert.deserialize(data, ROLE_TYPES[role]))
        except RosInputError as exc:
            self.rejected[exc.reason] += 1
            return [], [exc]
        return self.sync.poll()

    def _add(self, role: str, msg: Any) -> None:
        header: Any = getattr(msg, "header", None)
        if role == "colour":
            self.sync.add_colour(convert.stamp_s(header), convert.image_to_rgb(msg), header.frame_id)
        elif role == "depth":
            self.sync.add_depth(convert.stamp_s(header), convert.image_to_depth_m(msg))
        elif role == "segmentation":
            self.sync.add_segmentation(convert.stamp_s(header), convert.image_to_segmentation(msg))
        elif role == "camera_info":
            self.sync.set_camera_info(convert.stamp_s(header), convert.camera_info_to_intrinsics(msg))
        elif role in ("tf", "tf_static"):
            self.sync.tf.add_message(msg, static=role == "tf_static")
            self.sync.tick(self.sync.tf.newest_stamp())
        elif role == "pose":
            self.sync.add_pose(convert.stamp_s(header), convert.pose_to_matrix(msg.pose))
        else:
            raise ValueError(f"unknown role {role!r}")

    def flush(self) -> list[RosInputError]:
        """Give up on the frames still waiting (end of a recording)."""
        return self.sync.flush()

    def to_frame(self, a: Assembled, *, goal_id: int = 0) -> Frame:
        """A validated ``Frame`` with the next frame id; ``RosInputError("invalid_frame")`` when it is not one."""
        frame = Frame(frame_id=self.next_frame_id, goal_id=goal_id, stamp_s=a.stamp_s, T_world_cam=a.T_world_cam,
                      intrinsics=a.intrinsics, rgb=a.rgb, depth=a.depth_m, segmentation=a.segmentation)
        try:
            validate(frame)
        except DecodeError as exc:
            self.rejected["invalid_frame"] += 1
            raise RosInputError("invalid_frame", exc.reason) from exc
        self.next_frame_id += 1
        return frame


def wrap_angle(a: float) -> float:
    """``a`` in [-pi, pi]."""
    return math.remainder(a, math.tau)


@dataclass(frozen=True)
class Arrival:
    """How a goal ended: reached (within tolerance) or not (timeout), and where the robot was."""

    goal_id: int
    reached: bool
    reason: str
    pose: BasePose | None


@dataclass
class GoalTracker:
    """The active goal and its deadline (host monotonic seconds: a navigation timeout is wall time)."""

    tolerance_xy_m: float
    tolerance_yaw_rad: float
    timeout_s: float
    goal: Goal | None = None
    started_s: float = 0.0

    def start(self, goal: Goal, now_s: float) -> Goal | None:
        """Track ``goal`` from ``now_s``; returns the goal it supersedes (answered by the caller), if any."""
        old, self.goal, self.started_s = self.goal, goal, now_s
        return old

    def check(self, pose: BasePose | None, now_s: float) -> Arrival | None:
        """``Arrival`` when the pose is within tolerance of the goal or the timeout passed, else None."""
        g = self.goal
        if g is None:
            return None
        if pose is not None:
            dxy = math.hypot(pose.x_m - g.x_m, pose.y_m - g.y_m)
            dyaw = abs(wrap_angle(pose.yaw_rad - g.yaw_rad))
            if dxy <= self.tolerance_xy_m and dyaw <= self.tolerance_yaw_rad:
                self.goal = None
                return Arrival(g.goal_id, True, f"within {dxy:.3f} m and {dyaw:.3f} rad of the goal", pose)
        if now_s - self.started_s > self.timeout_s:
            self.goal = None
            where = "no robot pose" if pose is None else f"robot at ({pose.x_m:.2f}, {pose.y_m:.2f})"
            return Arrival(g.goal_id, False, f"not reached within {self.timeout_s:g} s ({where})", pose)
        return None
