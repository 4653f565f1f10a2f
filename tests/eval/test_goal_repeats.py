"""Goals that ask for an already achieved pose again are counted in every mission summary."""

from __future__ import annotations

import math

from common.messages import BasePose, Goal, MissionStatus
from scout.report import goal_repeats, mission_summary


def status(step: int, goal: tuple[float, float, float] | None, achieved: tuple[float, float, float] | None
           ) -> MissionStatus:
    g = Goal(goal_id=step, x_m=goal[0], y_m=goal[1], yaw_rad=goal[2], kind="semantic") if goal else None
    a = BasePose(x_m=achieved[0], y_m=achieved[1], yaw_rad=achieved[2]) if achieved else None
    return MissionStatus(mission_id="m", method="scout", step=step, max_steps=10, coverage=0.5, mean_entropy=1.0,
                         max_entropy=2.0, n_nodes=3, n_edges=1, converged=False, done=False, goal=g,
                         achieved_pose=a)


def test_repeats_within_the_pose_tolerance_are_counted_per_achieved_pose() -> None:
    sts = [
        status(1, (1.0, 1.0, 0.0), (1.03, 0.98, 0.02)),
        status(2, (1.0, 1.0, 0.0), (1.01, 1.02, -0.01)),  # the same pose again
        status(3, (1.05, 1.0, 0.05), (1.0, 1.0, 0.0)),  # again, within 10 cm and 6 degrees
        status(4, (1.0, 1.0, math.pi / 2), (1.0, 1.0, math.pi / 2)),  # same place, another heading: new
        status(5, (2.0, 0.0, 0.0), None),  # refused: nothing achieved
        status(6, (1.0, 1.0, 2 * math.pi), (1.0, 1.0, 0.0)),  # yaw wraps: the first pose once more
    ]
    repeated, worst = goal_repeats(sts)
    assert repeated == 3
    assert worst == 3  # three goals landed on the first achieved pose
    summary = mission_summary(statuses=sts, graph=None, truth=None)
    assert (summary["repeated_goals"], summary["max_goals_on_one_pose"]) == (3, 3)


def test_no_goals_no_repeats() -> None:
    assert goal_repeats([status(0, None, None)]) == (0, 0)
