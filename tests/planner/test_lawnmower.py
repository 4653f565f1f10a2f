"""The lawnmower sweep is built to the observation budget (issue 13) and stays a serpentine over the whole area.

Maps are occupancy grids written by hand with numpy (no visibility model): a 5 x 4 m room, an L-shaped room and
two rooms joined by a doorway, walls one cell thick, planned at the map's own 0.1 m resolution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import OccupancyMap
from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.grid import PlanningGrid, TravelField
from services.planner.lawnmower import even_indices, plan_sweep, spread_counts, sweep_positions, sweep_viewpoints
from services.planner.mission import Mission

RES = 0.1
FOOTPRINT_M = 0.2
START_XY = (0.6, 0.6)
BUDGETS = (10, 40, 50, 73)


def occ(grid: np.ndarray) -> OccupancyMap:
    return OccupancyMap(resolution_m=RES, origin_x_m=0.0, origin_y_m=0.0, grid=grid.astype(np.int8))


def walled(rows: int, cols: int) -> np.ndarray:
    g = np.zeros((rows, cols))
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    return g


def room() -> np.ndarray:
    return walled(40, 50)  # 5 m along x, 4 m along y


def l_shape() -> np.ndarray:
    g = walled(60, 60)
    g[30:, 30:] = 100  # the upper right quadrant is solid: an L of two 3 x 3 m arms
    return g


def two_rooms(*, door: bool = True) -> np.ndarray:
    g = walled(40, 80)
    g[:, 40] = 100  # interior wall at x = 4 m
    if door:
        g[16:24, 40] = 0  # a 0.8 m doorway
    return g


MAPS = {"room": room, "l_shape": l_shape, "two_rooms": two_rooms}


def setup(grid: np.ndarray) -> tuple[PlanningGrid, TravelField]:
    pg = PlanningGrid(occ(grid), resolution_m=RES, footprint_radius_m=FOOTPRINT_M)
    travel = pg.travel_field(START_XY)
    assert travel is not None
    return pg, travel


def reachable_xy(pg: PlanningGrid, travel: TravelField) -> np.ndarray:
    return pg.center_of(np.argwhere(pg.traversable & np.isfinite(travel.dist_m)))


def positions_in_order(views: np.ndarray) -> np.ndarray:
    """The distinct positions of a sweep in visiting order (a position's views are consecutive)."""
    xy = views[:, :2]
    new = np.ones(len(xy), dtype=bool)
    new[1:] = np.any(np.abs(np.diff(xy, axis=0)) > 1e-9, axis=1)
    return xy[new]


@pytest.mark.parametrize("name", list(MAPS))
@pytest.mark.parametrize("budget", BUDGETS)
def test_sweep_has_exactly_the_budget_on_reachable_cells(name: str, budget: int) -> None:
    pg, travel = setup(MAPS[name]())
    views, spacing = plan_sweep(pg, travel, budget=budget, headings=4)
    assert views.shape == (budget, 3)
    assert spacing > 0
    assert pg.is_traversable_xy(views[:, :2]).all()
    assert np.isfinite(travel.at(pg, views[:, :2])).all()
    assert np.all(np.abs(views[:, 2]) <= math.pi + 1e-9)
    # Each position makes a full turn: ceil(budget / headings) positions, headings spread floor/ceil.
    pos = positions_in_order(views)
    assert len(pos) == math.ceil(budget / 4)
    assert len(np.unique(np.round(pos, 6), axis=0)) == len(pos)  # no position is visited twice


@pytest.mark.parametrize("name", list(MAPS))
@pytest.mark.parametrize("budget", BUDGETS)
def test_sweep_spans_the_reachable_free_space(name: str, budget: int) -> None:
    pg, travel = setup(MAPS[name]())
    views, spacing = plan_sweep(pg, travel, budget=budget, headings=4)
    pos = positions_in_order(views)
    free = reachable_xy(pg, travel)
    span = (pos.max(axis=0) - pos.min(axis=0)) / (free.max(axis=0) - free.min(axis=0))
    # Three positions (budget 10) cannot span both axes of a room (on the L they sit at the centres of the arms
    # and the corner); from 10 positions on they nearly do.
    assert span.min() >= (0.5 if budget <= 12 else 0.7), span
    if budget > 12:
        assert span.mean() >= 0.85, span
    # No reachable cell is far from a sweep position: within about one lattice pitch (a square lattice leaves
    # 0.71 pitch, the evenly dropped points a little more).
    nearest = np.min(np.linalg.norm(free[:, None, :] - pos[None, :, :], axis=2), axis=1)
    assert nearest.max() <= 1.5 * spacing, (nearest.max(), spacing)


@pytest.mark.parametrize("name", list(MAPS))
@pytest.mark.parametrize("budget", BUDGETS)
def test_sweep_is_serpentine(name: str, budget: int) -> None:
    pg, travel = setup(MAPS[name]())
    views, spacing = plan_sweep(pg, travel, budget=budget, headings=4)
    pos = positions_in_order(views)
    # The positions are the lattice's own serpentine order with points dropped evenly, first and last kept.
    lattice = sweep_positions(pg, travel, spacing)
    idx = [int(np.argmin(np.linalg.norm(lattice - p, axis=1))) for p in pos]
    assert np.allclose(lattice[idx], pos)
    assert idx[0] == 0 and idx[-1] == len(lattice) - 1
    gaps = np.diff(idx)
    assert gaps.min() >= 1 and gaps.max() <= math.ceil((len(lattice) - 1) / max(1, len(pos) - 1))
    # Rows go up (y never decreases) and alternate in direction: x runs + in even lattice rows, - in odd ones.
    assert np.all(np.diff(pos[:, 1]) >= -1e-9)
    row_of = np.round((pos[:, 1] - lattice[0, 1]) / spacing).astype(int)
    for r in np.unique(row_of):
        dx = np.diff(pos[row_of == r, 0])
        if len(dx):
            assert np.all(dx > 0) if r % 2 == 0 else np.all(dx < 0), (r, dx)
    # Consecutive positions are close: mostly one pitch, and the whole tour is not much longer than a pitch per
    # position (row changes at walls and the L's corner add a few longer legs). Not for three positions on a 3 m
    # lattice, where the interior wall alone takes out the middle of each row.
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    if budget >= 40:
        assert np.median(steps) <= 1.5 * spacing + 1e-9
        assert steps.sum() <= 1.8 * len(steps) * spacing


def test_headings_are_full_turns_starting_along_travel() -> None:
    pg, travel = setup(room())
    views, _ = plan_sweep(pg, travel, budget=50, headings=4)
    pos = positions_in_order(views)
    counts = []
    for p, xy in enumerate(pos):
        yaw = views[np.all(np.abs(views[:, :2] - xy) < 1e-9, axis=1), 2]
        counts.append(len(yaw))
        d = pos[p + 1] - xy if p + 1 < len(pos) else xy - pos[p - 1]
        off = math.remainder(yaw[0] - math.atan2(d[1], d[0]), 2 * math.pi)  # -pi and pi are the same heading
        assert off == pytest.approx(0.0, abs=1e-9)
        turn = np.diff(np.sort(np.mod(yaw - yaw[0], 2 * math.pi)))
        assert np.allclose(turn, 2 * math.pi / len(yaw))
    assert sum(counts) == 50 and set(counts) <= {3, 4}  # 13 positions: 11 full turns of 4, 2 of 3


@pytest.mark.parametrize("headings", [1, 3, 8])
def test_other_heading_counts_still_spend_the_budget(headings: int) -> None:
    pg, travel = setup(l_shape())
    for budget in (1, 7, 50):
        views, _ = plan_sweep(pg, travel, budget=budget, headings=headings)
        assert len(views) == budget
        assert len(positions_in_order(views)) == math.ceil(budget / headings)


def test_budget_beyond_every_lattice_is_padded_with_headings() -> None:
    g = walled(10, 10)  # 1 x 1 m, few reachable cells for the footprint
    pg, travel = setup(g)
    n_cells = int((pg.traversable & np.isfinite(travel.dist_m)).sum())
    budget = 4 * n_cells + 7
    views, spacing = plan_sweep(pg, travel, budget=budget, headings=4)
    assert len(views) == budget and spacing == pytest.approx(RES)  # the one-cell lattice: every reachable cell
    _, counts = np.unique(np.round(views[:, :2], 6), axis=0, return_counts=True)
    assert len(counts) == n_cells and counts.min() >= 4 and counts.max() - counts.min() <= 1


def test_fixed_spacing_is_truncated_or_padded() -> None:
    pg, travel = setup(room())
    lattice = sweep_positions(pg, travel, 1.0)
    full = sweep_viewpoints(lattice, 4)
    assert len(full) > 10
    views, spacing = plan_sweep(pg, travel, budget=10, headings=4, spacing_m=1.0)
    assert spacing == 1.0 and np.array_equal(views, full[:10])  # truncated: the sweep's first 10 views
    coarse = sweep_positions(pg, travel, 2.5)
    assert 0 < 4 * len(coarse) < 50
    views, spacing = plan_sweep(pg, travel, budget=50, headings=4, spacing_m=2.5)
    assert spacing == 2.5 and len(views) == 50  # padded: more headings at the same positions
    assert np.allclose(positions_in_order(views), coarse)
    _, counts = np.unique(np.round(views[:, :2], 6), axis=0, return_counts=True)
    assert counts.min() >= 4 and counts.max() - counts.min() <= 1


def test_sealed_room_is_left_out_and_the_budget_is_spent_in_the_start_room() -> None:
    pg, travel = setup(two_rooms(door=False))
    views, _ = plan_sweep(pg, travel, budget=50, headings=4)
    assert len(views) == 50
    assert np.all(views[:, 0] < 4.0)  # the start room is x < 4 m; the room behind the wall is unreachable


def test_no_reachable_cell_gives_an_empty_sweep() -> None:
    pg, _ = setup(room())
    nowhere = TravelField(dist_m=np.full(pg.shape, np.inf), start_rc=(5, 5), snap_m=0.0)
    for spacing_m in (0.0, 1.0):
        views, _ = plan_sweep(pg, nowhere, budget=50, headings=4, spacing_m=spacing_m)
        assert views.shape == (0, 3)
    pg_room, travel = setup(room())
    assert plan_sweep(pg_room, travel, budget=0, headings=4)[0].shape == (0, 3)


def test_sweep_is_deterministic() -> None:
    pg, travel = setup(l_shape())
    a, sa = plan_sweep(pg, travel, budget=50, headings=4)
    b, sb = plan_sweep(pg, travel, budget=50, headings=4)
    assert sa == sb and np.array_equal(a, b)


def test_mission_sweep_matches_the_observation_cap() -> None:
    # The planner's own map path (0.05 m map pooled to the 0.1 m planning grid, shelf in the room).
    for cap in BUDGETS:
        m = Mission(PlannerConfig(), mission_id="m", method="lawnmower", max_steps=cap,
                    occupancy=S.room_map(), robot=S.robot_description(), graph=None)
        assert len(m.sweep) == cap


def test_helpers() -> None:
    assert even_indices(10, 1).tolist() == [4]
    assert even_indices(10, 4).tolist() == [0, 3, 6, 9]
    assert even_indices(5, 5).tolist() == [0, 1, 2, 3, 4]
    assert even_indices(0, 3).tolist() == [] and even_indices(3, 0).tolist() == []
    assert spread_counts(50, 13).sum() == 50 and set(spread_counts(50, 13).tolist()) == {3, 4}
    assert spread_counts(7, 7).tolist() == [1] * 7
