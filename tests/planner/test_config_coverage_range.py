"""The coverage range of FOV(v): 0 keeps the camera's range (paper); a shorter one (the default 2.5 m) counts only
nearer floor."""

from __future__ import annotations

import pytest

from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission


def _mission(cfg: PlannerConfig) -> Mission:
    w = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes())
    return Mission(cfg, mission_id="m1", method="scout", max_steps=50, occupancy=w.occupancy, robot=w.robot,
                   graph=w.graph())


def test_a_shorter_coverage_range_counts_less_floor_per_view() -> None:
    paper = _mission(PlannerConfig(coverage_range_m=0.0))
    near = _mission(PlannerConfig(coverage_range_m=1.5))
    assert paper.coverage.max_range_m == paper.robot.max_range_m > 1.5
    assert _mission(PlannerConfig()).coverage.max_range_m == 2.5  # the default: where `embedded` finds objects
    assert near.coverage.max_range_m == 1.5
    x, y = float(paper.pose[0]), float(paper.pose[1])
    far_cells, near_cells = paper.coverage.observe(x, y, 0.0), near.coverage.observe(x, y, 0.0)
    assert 0 < near_cells < far_cells
    # longer than the camera's range is clipped to it: nothing beyond the depth image counts
    assert _mission(PlannerConfig(coverage_range_m=99.0)).coverage.max_range_m == paper.robot.max_range_m
    with pytest.raises(ValueError, match="coverage_range_m"):
        PlannerConfig(coverage_range_m=-1.0)
