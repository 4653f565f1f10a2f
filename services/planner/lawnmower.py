"""The lawnmower baseline: a fixed boustrophedon sweep of viewpoints generated offline from the prior map.

Positions lie on a square lattice over the traversable free space reachable from the start pose, visited row by
row in alternating direction (serpentine); at each position the camera turns through ``headings`` headings, the
first one along the direction of travel. The sweep never looks at the scene graph. With ``spacing_m = 0`` the
finest lattice spacing (searched from 3 m down in 5 cm steps) whose viewpoint count still fits the observation
budget is used, so both methods spend (nearly) the same budget.
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.grid import PlanningGrid, TravelField


def sweep_positions(grid: PlanningGrid, travel: TravelField, spacing_m: float) -> np.ndarray:
    """Serpentine order of the reachable lattice points with the given spacing, (P, 2) world xy."""
    step = max(1, round(spacing_m / grid.resolution_m))
    rows = np.arange(step // 2, grid.shape[0], step)
    cols = np.arange(step // 2, grid.shape[1], step)
    out = []
    for k, r in enumerate(rows):
        cs = cols if k % 2 == 0 else cols[::-1]
        for c in cs:
            if grid.traversable[r, c] and np.isfinite(travel.dist_m[r, c]):
                out.append((r, c))
    if not out:
        return np.zeros((0, 2))
    return grid.center_of(np.array(out))


def sweep_viewpoints(positions_xy: np.ndarray, headings: int) -> np.ndarray:
    """(P * headings, 3) viewpoints x, y, yaw: each position turns through evenly spaced headings."""
    views = []
    n = len(positions_xy)
    for p in range(n):
        if n > 1:
            d = positions_xy[p + 1] - positions_xy[p] if p + 1 < n else positions_xy[p] - positions_xy[p - 1]
            yaw0 = math.atan2(d[1], d[0])
        else:
            yaw0 = 0.0
        for h in range(headings):
            views.append((positions_xy[p, 0], positions_xy[p, 1], yaw0 + h * 2.0 * math.pi / headings))
    arr = np.array(views, dtype=float).reshape(-1, 3)
    arr[:, 2] = (arr[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return arr


def plan_sweep(grid: PlanningGrid, travel: TravelField, *, budget: int, headings: int,
               spacing_m: float = 0.0) -> tuple[np.ndarray, float]:
    """The sweep's viewpoints (truncated to ``budget``) and the spacing used (auto-fitted when ``spacing_m`` = 0)."""
    if spacing_m > 0:
        views = sweep_viewpoints(sweep_positions(grid, travel, spacing_m), headings)
        return views[:budget], spacing_m
    best, best_spacing = np.zeros((0, 3)), 0.0
    # Coarse to fine: keep the finest sweep that still fits the budget.
    for spacing in np.arange(3.0, 0.2, -0.05):
        views = sweep_viewpoints(sweep_positions(grid, travel, float(spacing)), headings)
        if len(views) > budget:
            break
        if len(views) >= len(best):
            best, best_spacing = views, float(spacing)
    if len(best) == 0:  # even the coarsest lattice overflows: take its first viewpoints
        views = sweep_viewpoints(sweep_positions(grid, travel, 3.0), headings)
        return views[:budget], 3.0
    return best, best_spacing
