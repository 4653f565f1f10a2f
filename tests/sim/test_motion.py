"""Reachability, paths and the tolerance model on hand-made maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import BasePose, OccupancyMap
from common.occupancy import inflate
from services.sim.motion import Navigator


def room(n: int = 40, res: float = 0.1) -> OccupancyMap:
    g = np.zeros((n, n), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[5:30, 20] = 100  # a wall from y = 0.5 to 3.0 m at x = 2.0 m
    return OccupancyMap(resolution_m=res, origin_x_m=0.0, origin_y_m=0.0, grid=g)


def test_inflate_disc() -> None:
    g = np.zeros((7, 7), dtype=bool)
    g[3, 3] = True
    out = inflate(g, 2.0)
    assert out.sum() == 13  # cells within distance 2 of the centre: 1 + 4 + 4 + 4
    assert out[3, 1] and out[1, 3] and not out[1, 1]


def test_unreachable_goals_and_reasons() -> None:
    nav = Navigator(room(), footprint_radius_m=0.2, tolerance_xy_m=0.0, tolerance_yaw_rad=0.0)
    start = BasePose(x_m=1.0, y_m=2.0, yaw_rad=0.0)
    off = nav.move(start, 9.0, 1.0, 0.0)
    assert not off.reached and "off the map" in off.reason and off.pose == start
    wall = nav.move(start, 2.05, 2.0, 0.0)
    assert not wall.reached and "obstacle" in wall.reason
    near = nav.move(start, 2.15, 2.0, 0.0)  # centre free but the 0.2 m footprint touches the wall
    assert not near.reached


def test_path_goes_around_the_wall() -> None:
    nav = Navigator(room(), footprint_radius_m=0.2, tolerance_xy_m=0.0, tolerance_yaw_rad=0.0)
    out = nav.move(BasePose(x_m=1.0, y_m=2.0, yaw_rad=0.0), 3.0, 2.0, 1.0)
    assert out.reached and out.pose == BasePose(x_m=3.0, y_m=2.0, yaw_rad=1.0)
    # Straight would be 2 m; around the wall end (y = 3.0 + 0.2 m footprint) it is at least 2 * hypot(1, 1.2).
    assert out.path_length_m > 2 * math.hypot(1.0, 1.2) - 0.1
    assert out.path_length_m < 5.0


def test_tolerance_model_bounds_and_seed() -> None:
    def poses(seed: int) -> list[BasePose]:
        nav = Navigator(room(), footprint_radius_m=0.2, tolerance_xy_m=0.10, tolerance_yaw_rad=math.radians(6),
                        seed=seed)
        return [nav.perturb(1.0, 2.0, 0.5) for _ in range(200)]

    a, b = poses(3), poses(3)
    assert a == b and a != poses(4)
    d = np.array([math.hypot(p.x_m - 1.0, p.y_m - 2.0) for p in a])
    yaw = np.array([p.yaw_rad - 0.5 for p in a])
    assert d.max() <= 0.10 + 1e-12 and abs(yaw).max() <= math.radians(6) + 1e-12
    assert d.mean() == pytest.approx(2 / 3 * 0.10, abs=0.01)  # uniform over the disc: E[r] = 2R/3
    assert np.std(yaw) > math.radians(2)


def test_zero_tolerance_is_exact() -> None:
    nav = Navigator(room(), footprint_radius_m=0.2, tolerance_xy_m=0.0, tolerance_yaw_rad=0.0)
    assert nav.perturb(1.0, 2.0, 3.5) == BasePose(x_m=1.0, y_m=2.0, yaw_rad=3.5 - 2 * math.pi)


def test_a_start_inside_an_obstacle_is_named_and_a_grazing_one_is_not() -> None:
    g = np.zeros((40, 40), dtype=np.int8)
    g[10:20, 10:20] = 100  # a 1 m block
    nav = Navigator(OccupancyMap(resolution_m=0.1, origin_x_m=0.0, origin_y_m=0.0, grid=g), footprint_radius_m=0.2)
    assert nav.start_problem(3.0, 3.0) == ""
    assert nav.start_problem(2.15, 1.5) == ""  # its own cell is blocked (footprint touches the block): it can move
    inside = nav.start_problem(1.5, 1.5)
    assert "(1.50, 1.50) is inside an obstacle on the map" in inside
    start = BasePose(x_m=1.5, y_m=1.5, yaw_rad=0.0)
    assert "no collision-free path" in nav.move(start, 3.0, 3.0, 0.0).reason  # what every goal said before
    assert "off the map" in nav.start_problem(1e308, 0.0)


def test_a_goal_inside_an_obstacle_is_refused_with_the_reason() -> None:
    nav = Navigator(room(), footprint_radius_m=0.2, tolerance_xy_m=0.0, tolerance_yaw_rad=0.0)
    start = BasePose(x_m=1.0, y_m=2.0, yaw_rad=0.0)
    out = nav.move(start, 2.0, 1.0, 0.0)  # on the wall
    assert not out.reached and out.pose == start and out.path_length_m == 0.0
    assert out.reason == "goal (2.00, 1.00) is inside an obstacle or within 0.2 m of one"
