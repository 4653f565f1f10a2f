"""The simulator's goal cycle, independent of the bus: goal -> move -> tolerance -> render -> (Frame, GoalResult)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from common.messages import BasePose, Frame, Goal, GoalResult, OccupancyMap
from services.sim.motion import Navigator
from services.sim.world import World


@dataclass(frozen=True, kw_only=True)
class Step:
    """What one goal produced: the frame (None when the goal was not reached) and the result to publish after it."""

    frame: Frame | None
    result: GoalResult


class Simulator:
    """Robot state on a ``World``: the base pose, the frame counter, and goal handling.

    Frame ids increment from ``frame_id_offset`` in steps of ``frame_id_stride`` over the frames actually
    rendered (0, 1, 2, ... by default); an unreachable goal renders nothing and leaves the base where it was. A
    team whose robots feed one graph gives robot k of n offset k and stride n, so that frame ids stay unique across
    the team and still grow with time (the graph's frame cache relies on both).
    """

    def __init__(self, world: World, occupancy: OccupancyMap, *, tolerance_xy_m: float, tolerance_yaw_rad: float,
                 seed: int, publish_segmentation: bool, frame_id_offset: int = 0, frame_id_stride: int = 1) -> None:
        if frame_id_offset < 0 or frame_id_stride < 1 or frame_id_offset >= frame_id_stride:
            raise ValueError(f"frame ids need 0 <= offset < stride, got offset {frame_id_offset}, "
                             f"stride {frame_id_stride}")
        self.world = world
        self.occupancy = occupancy
        self.nav = Navigator(occupancy, footprint_radius_m=world.scenario.robot.footprint_radius_m,
                             tolerance_xy_m=tolerance_xy_m, tolerance_yaw_rad=tolerance_yaw_rad, seed=seed)
        self.pose: BasePose = world.start_pose
        self.next_frame_id = frame_id_offset
        self.frame_id_stride = frame_id_stride
        self.publish_segmentation = publish_segmentation

    def state(self) -> dict[str, float | int]:
        """What a restarted simulator needs to resume: the base pose and the next frame id (JSON-ready)."""
        return {"x_m": self.pose.x_m, "y_m": self.pose.y_m, "yaw_rad": self.pose.yaw_rad,
                "next_frame_id": self.next_frame_id}

    def restore(self, state: dict[str, object]) -> None:
        """Resume from ``state()``: frame ids continue (the graph rejects a frame id it already integrated) and
        the robot stands where it stood. Raises ValueError on a malformed or non-finite state."""
        try:
            x, y, yaw = (float(state[k]) for k in ("x_m", "y_m", "yaw_rad"))  # type: ignore[arg-type]
            next_id = int(state["next_frame_id"])  # type: ignore[call-overload]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"bad sim state: {exc}") from exc
        if not all(math.isfinite(v) for v in (x, y, yaw)) or next_id < 0:
            raise ValueError(f"bad sim state: pose ({x}, {y}, {yaw}), next_frame_id {next_id}")
        self.pose = BasePose(x_m=x, y_m=y, yaw_rad=yaw)
        self.next_frame_id = next_id

    def render_frame(self, *, goal_id: int) -> Frame:
        """Render at the current pose and return it as the next Frame."""
        T = self.world.camera_pose_for(self.pose)
        r = self.world.render(T)
        frame = Frame(frame_id=self.next_frame_id, goal_id=goal_id, stamp_s=time.time(), T_world_cam=r.T_world_cam,
                      intrinsics=r.intrinsics, rgb=r.rgb, depth=r.depth,
                      segmentation=r.segmentation if self.publish_segmentation else None)
        self.next_frame_id += self.frame_id_stride
        return frame

    def handle_goal(self, goal: Goal) -> Step:
        """Move towards ``goal``; when reached, render a frame at the achieved pose."""
        outcome = self.nav.move(self.pose, goal.x_m, goal.y_m, goal.yaw_rad)
        if not outcome.reached:
            result = GoalResult(goal_id=goal.goal_id, reached=False, reason=outcome.reason, frame_id=-1,
                                base_pose=self.pose, T_world_cam=self.world.camera_pose_for(self.pose),
                                path_length_m=0.0, stamp_s=time.time())
            return Step(frame=None, result=result)
        self.pose = outcome.pose
        frame = self.render_frame(goal_id=goal.goal_id)
        result = GoalResult(goal_id=goal.goal_id, reached=True, reason="", frame_id=frame.frame_id,
                            base_pose=self.pose, T_world_cam=frame.T_world_cam, path_length_m=outcome.path_length_m,
                            stamp_s=time.time())
        return Step(frame=frame, result=result)
