"""A teammate's sim in a shared scene: frame ids unique across the team, its own start pose (services/sim)."""

from __future__ import annotations

import math

import pytest

from common.messages import Goal
from services.sim.config import SimConfig
from services.sim.core import Simulator
from services.sim.scenario import load_scenario
from services.sim.world import World


def test_robot_k_of_n_hands_out_ids_k_k_plus_n_and_a_restart_continues() -> None:
    world = World.from_scenario(load_scenario("simple"), renderer="tiny", width=64, height=48)
    try:
        sims = [Simulator(world, world.occupancy_map(0.05), tolerance_xy_m=0.1, tolerance_yaw_rad=0.1, seed=0,
                          publish_segmentation=False, frame_id_offset=k, frame_id_stride=3) for k in range(3)]
        ids = [[s.render_frame(goal_id=g).frame_id for g in range(2)] for s in sims]
        assert ids == [[0, 3], [1, 4], [2, 5]]
        again = Simulator(world, world.occupancy_map(0.05), tolerance_xy_m=0.1, tolerance_yaw_rad=0.1, seed=0,
                          publish_segmentation=False, frame_id_offset=1, frame_id_stride=3)
        again.restore(sims[1].state())
        assert again.render_frame(goal_id=9).frame_id == 7
        start = world.start_pose
        step = sims[0].handle_goal(Goal(goal_id=5, x_m=start.x_m, y_m=start.y_m, yaw_rad=start.yaw_rad, kind="x",
                                        reason="", scores={}, stamp_s=0.0))
        assert step.result.frame_id == 6
    finally:
        world.close()


@pytest.mark.parametrize("kw", [{"frame_id_offset": 2, "frame_id_stride": 2}, {"frame_id_stride": 0},
                                {"start_x_m": 1.0}, {"start_x_m": 1.0, "start_y_m": 0.0, "start_yaw_rad": math.inf}])
def test_bad_team_settings_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        SimConfig(**kw)  # type: ignore[arg-type]
