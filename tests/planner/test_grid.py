"""Map handling: footprint inflation, one-search travel distances (S_travel), FOV coverage (S_cov)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import OccupancyMap
from services.planner.grid import CoverageModel, PlanningGrid

RES = 0.1


def occ(grid: np.ndarray) -> OccupancyMap:
    return OccupancyMap(resolution_m=RES, origin_x_m=0.0, origin_y_m=0.0, grid=grid.astype(np.int8))


def center(r: int, c: int) -> tuple[float, float]:
    return ((c + 0.5) * RES, (r + 0.5) * RES)


def test_path_goes_around_the_wall() -> None:
    # 10 x 10 free cells, a wall in column 5 over rows 0..7: from (0, 2) to (0, 8) the path climbs to row 8,
    # crosses with two straight steps (corners may not be cut), and comes back down:
    # 2 * (6 + 2 sqrt 2) + 2 cells = 14 + 4 sqrt 2 cells.
    g = np.zeros((10, 10))
    g[0:8, 5] = 100
    grid = PlanningGrid(occ(g), resolution_m=RES, footprint_radius_m=0.01)
    field = grid.travel_field(center(0, 2))
    assert field is not None
    expected_m = (14 + 4 * math.sqrt(2)) * RES
    assert field.dist_m[0, 8] == pytest.approx(expected_m)
    assert field.at(grid, np.array([center(0, 8)]))[0] == pytest.approx(expected_m)
    # Same side of the wall: straight line, 3 cells.
    assert field.dist_m[0, 4] == pytest.approx(2 * RES)
    assert np.isinf(field.dist_m[0, 5])  # the wall itself


def test_footprint_inflation_and_unreachable_pocket() -> None:
    g = np.zeros((12, 12))
    g[:, 6] = 100  # a full wall splits the map
    grid = PlanningGrid(occ(g), resolution_m=RES, footprint_radius_m=0.15)
    # Clearance minus half a cell must reach 0.15 m: one cell from the wall (0.1 - 0.05) is too close,
    # two cells (0.2 - 0.05) fit.
    assert not grid.traversable[5, 5] and not grid.traversable[5, 7]
    assert grid.traversable[5, 4] and grid.traversable[5, 8]
    assert not grid.traversable[0, 3]  # the map border counts as an obstacle
    field = grid.travel_field(center(5, 2))
    assert field is not None
    assert np.isinf(field.dist_m[5, 9])  # other side of the wall
    assert field.dist_m[5, 4] == pytest.approx(2 * RES)


def test_robot_off_the_free_space_is_snapped() -> None:
    g = np.zeros((10, 10))
    grid = PlanningGrid(occ(g), resolution_m=RES, footprint_radius_m=0.15)
    # Row 0 is one cell from the (virtual, blocked) row outside the map: too close for a 0.15 m footprint;
    # row 1 is two cells away and fits.
    field = grid.travel_field(center(0, 5))
    assert field is not None
    assert field.start_rc == (1, 5)
    assert field.snap_m == pytest.approx(RES)
    assert field.dist_m[1, 7] == pytest.approx(RES + 2 * RES)  # the snap is part of the path length


def test_planning_grid_downsamples_conservatively() -> None:
    g = np.zeros((4, 4))
    g[0, 0] = 100
    g[3, 3] = -1
    grid = PlanningGrid(OccupancyMap(resolution_m=0.05, origin_x_m=1.0, origin_y_m=2.0, grid=g.astype(np.int8)),
                        resolution_m=0.1, footprint_radius_m=0.01)
    assert grid.shape == (2, 2)
    assert grid.occupied.tolist() == [[True, False], [False, False]]
    assert grid.free.tolist() == [[False, True], [True, False]]  # unknown inside a cell makes it not free
    np.testing.assert_allclose(grid.center_of(np.array([1, 0])), [1.05, 2.15])
    assert grid.cell_of(np.array([1.19, 2.01])).tolist() == [0, 1]


def brute_fov(shape: tuple[int, int], cam_rc: tuple[int, int], yaw: float, half_fov: float, range_m: float,
              visible_col_below: int) -> set[int]:
    out = set()
    for r in range(shape[0]):
        for c in range(shape[1]):
            if c >= visible_col_below:
                continue
            dx, dy = (c - cam_rc[1]) * RES, (r - cam_rc[0]) * RES
            if math.hypot(dx, dy) > range_m or (dx, dy) == (0.0, 0.0):
                continue
            if abs((math.atan2(dy, dx) - yaw + math.pi) % (2 * math.pi) - math.pi) > half_fov:
                continue
            out.add(r * shape[1] + c)
    return out


def test_coverage_on_a_toy_map_with_an_occluding_wall() -> None:
    g = np.zeros((10, 20))
    g[:, 8] = 100  # a wall across the map: nothing behind it can be seen from column 2
    grid = PlanningGrid(occ(g), resolution_m=RES, footprint_radius_m=0.01)
    half = math.radians(40.0)
    cov = CoverageModel(grid, max_range_m=0.95, fov_x_rad=2 * half, n_rays=360)
    cam = (5, 2)
    n_t = cov.set_targets(np.array([center(*cam)]))
    # T: every free cell within 0.95 m in any direction, left of the wall
    assert n_t == len(brute_fov((10, 20), cam, 0.0, math.pi, 0.95, 8))
    east = brute_fov((10, 20), cam, 0.0, half, 0.95, 8)
    west = brute_fov((10, 20), cam, math.pi, half, 0.95, 8)
    assert set(cov.fov_cells(*center(*cam), 0.0).tolist()) == east
    counts = cov.new_cells(np.array([center(*cam), center(*cam)]), np.array([0.0, math.pi]))
    assert counts.tolist() == [len(east), len(west)]
    assert cov.observe(*center(*cam), 0.0) == len(east)
    assert cov.coverage == pytest.approx(len(east) / n_t)
    # Once covered, the same view adds nothing; the opposite view adds only what it has not seen.
    counts = cov.new_cells(np.array([center(*cam), center(*cam)]), np.array([0.0, math.pi]))
    assert counts.tolist() == [0, len(west - east)]


def test_vectorised_new_cells_equals_per_view_fov_sets() -> None:
    g = np.zeros((30, 40))
    g[10:20, 15:18] = 100  # a pillar casting shadows
    grid = PlanningGrid(occ(g), resolution_m=RES, footprint_radius_m=0.01)
    cov = CoverageModel(grid, max_range_m=1.5, fov_x_rad=math.radians(70))
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.05, 0.05], [3.95, 2.95], size=(60, 2))
    xy = xy[grid.is_traversable_xy(xy)]
    yaw = rng.uniform(-math.pi, math.pi, size=len(xy))
    yaw[:4] = [math.pi - 0.1, -math.pi + 0.05, 3.0, -3.1]  # wedges across the ±pi seam
    cov.set_targets(xy)
    cov.covered.reshape(-1)[rng.choice(cov.covered.size, 300, replace=False)] = True
    counts = cov.new_cells(xy, yaw)
    flat_cov = cov.covered.reshape(-1)
    expected = [int((~flat_cov[cov.fov_cells(x, y, a)]).sum()) for (x, y), a in zip(xy, yaw, strict=True)]
    assert counts.tolist() == expected
    assert sum(expected) > 0
