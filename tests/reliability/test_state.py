"""Persisted state of the planner (a running mission) and of the sim (pose, frame counter): what a restarted
process resumes from, and what it refuses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from common.messages import BasePose, GoalResult, OccupancyMap
from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission
from services.planner.node import read_state, write_state
from services.sim.core import Simulator
from services.sim.motion import Navigator
from services.sim.node import load_state as sim_load_state
from services.sim.node import save_state as sim_save_state


def _mission(mission_id: str = "m1", *, occupancy=None) -> Mission:
    return Mission(PlannerConfig(), mission_id=mission_id, method="scout", max_steps=10,
                   occupancy=occupancy or S.room_map(), robot=S.robot_description(), graph=None, first_goal_id=100)


def _step(m: Mission, x_m: float, y_m: float, yaw_rad: float) -> None:
    goal = m.next_goal()
    assert goal is not None
    m.on_result(GoalResult(goal_id=goal.goal_id, reached=True, reason="", frame_id=m.step,
                           base_pose=BasePose(x_m=x_m, y_m=y_m, yaw_rad=yaw_rad), T_world_cam=np.eye(4),
                           path_length_m=1.5, stamp_s=0.0))
    m.end_step()


def test_mission_resumes_with_step_coverage_pose_history_and_goal_ids(tmp_path: Path) -> None:
    m = _mission()
    _step(m, 1.0, 1.0, 0.0)
    _step(m, 3.0, 2.0, math.pi / 2)
    m.memory.unreachable_xy.append((4.0, 3.0))
    m.memory.stubborn.add(7)
    m.memory.failed_bearings[7] = [0.5, -1.0]
    path = tmp_path / "mission_state.json"
    write_state(path, m.snapshot())
    state = read_state(path)
    assert state is not None

    resumed = _mission()
    assert resumed.coverage.covered.sum() == 0
    resumed.restore(state)
    assert resumed.resumed and resumed.step == 2 and resumed.max_steps == 10
    assert resumed.pose == (3.0, 2.0, math.pi / 2)
    assert resumed.path_length_m == pytest.approx(3.0)  # two results of 1.5 m each
    np.testing.assert_array_equal(resumed.coverage.covered, m.coverage.covered)
    assert resumed.coverage.coverage == pytest.approx(m.coverage.coverage) and resumed.coverage.coverage > 0
    assert resumed.memory.unreachable_xy == [(4.0, 3.0)] and resumed.memory.stubborn == {7}
    assert resumed.memory.failed_bearings == {7: [0.5, -1.0]}
    goal = resumed.next_goal()
    assert goal is not None and goal.goal_id == 102  # ids 100 and 101 were used before the restart
    assert resumed.step == 3


def test_finished_mission_is_not_resumed(tmp_path: Path) -> None:
    m = _mission()
    m.finish("converged", converged=True)
    path = tmp_path / "s.json"
    write_state(path, m.snapshot())
    assert read_state(path) is None
    path.write_text("{ torn")
    assert read_state(path) is None  # unreadable: logged, not resumed
    assert read_state(tmp_path / "missing.json") is None


def test_restore_refuses_another_mission_or_map() -> None:
    state = _mission().snapshot()
    with pytest.raises(ValueError, match="mission"):
        _mission("other").restore(state)
    with pytest.raises(ValueError, match="planning grid"):
        _mission(occupancy=S.room_map(width_m=6.0)).restore(state)
    with pytest.raises(ValueError, match="format"):
        _mission().restore({**state, "version": 2})
    with pytest.raises(ValueError, match="pose"):
        _mission().restore({**state, "pose": [0.0, math.nan, 0.0]})
    with pytest.raises(ValueError, match="out of range"):
        _mission().restore({**state, "covered": [10**9]})
    with pytest.raises(ValueError, match="malformed"):
        _mission().restore({k: v for k, v in state.items() if k != "step"})


class _Sim:
    """Just the attributes ``Simulator.state`` / ``restore`` touch (no world, no renderer)."""

    def __init__(self) -> None:
        self.pose = BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)
        self.next_frame_id = 0
        grid = np.zeros((40, 40), dtype=np.int8)  # 4 x 4 m around the origin, a 1 m block at x, y in [0.5, 1.5]
        grid[25:35, 25:35] = 100
        self.nav = Navigator(OccupancyMap(resolution_m=0.1, origin_x_m=-2.0, origin_y_m=-2.0, grid=grid),
                             footprint_radius_m=0.2)

    state = Simulator.state
    restore = Simulator.restore


def test_sim_resumes_pose_and_frame_counter(tmp_path: Path) -> None:
    sim = _Sim()
    sim.pose, sim.next_frame_id = BasePose(x_m=1.25, y_m=-0.5, yaw_rad=2.0), 7
    path = tmp_path / "sim_state.json"
    sim_save_state(path, sim)  # type: ignore[arg-type]
    fresh = _Sim()
    assert sim_load_state(path, fresh)  # type: ignore[arg-type]
    assert fresh.pose == BasePose(x_m=1.25, y_m=-0.5, yaw_rad=2.0) and fresh.next_frame_id == 7
    assert not sim_load_state(tmp_path / "none.json", _Sim())  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [{"x_m": 1.0}, {"x_m": "a", "y_m": 0, "yaw_rad": 0, "next_frame_id": 1},
                                 {"x_m": math.inf, "y_m": 0, "yaw_rad": 0, "next_frame_id": 1},
                                 {"x_m": 0, "y_m": 0, "yaw_rad": 0, "next_frame_id": -3}])
def test_sim_ignores_a_bad_state_file(tmp_path: Path, bad: dict) -> None:
    path = tmp_path / "sim_state.json"
    path.write_text(json.dumps(bad))
    sim = _Sim()
    assert not sim_load_state(path, sim)  # type: ignore[arg-type]
    assert sim.next_frame_id == 0 and sim.pose == BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)


def test_sim_does_not_resume_a_pose_inside_an_obstacle(tmp_path: Path) -> None:
    path = tmp_path / "sim_state.json"
    path.write_text(json.dumps({"x_m": 1.0, "y_m": 1.0, "yaw_rad": 0.5, "next_frame_id": 12}))
    sim = _Sim()
    assert sim_load_state(path, sim)  # type: ignore[arg-type]
    assert sim.pose == BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)  # back at the start ...
    assert sim.next_frame_id == 12  # ... but frame ids continue: the graph refuses ids it has integrated
