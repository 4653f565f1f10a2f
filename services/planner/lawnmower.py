"""The lawnmower baseline: a fixed boustrophedon sweep of viewpoints generated offline from the prior map.

Positions lie on a square lattice over the traversable free space reachable from the start pose, visited row by
row in alternating direction (serpentine); at each position the camera turns through evenly spaced headings, the
first one along the direction of travel. The sweep never looks at the scene graph.

The sweep is built to the observation budget, so that SCOUT and the lawnmower spend the same number of views
(issue 13: a "finest lattice that fits" sweep gave 40 views in rooms where SCOUT got 50). See ``plan_sweep``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from services.planner.grid import PlanningGrid, TravelField

#: the coarsest lattice pitch the automatic search starts from
AUTO_MAX_SPACING_M = 3.0


def sweep_positions(grid: PlanningGrid, travel: TravelField, spacing_m: float,
                    fits: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """Serpentine order of the reachable traversable lattice points with the given spacing, (P, 2) world xy.

    The pitch is ``spacing_m`` rounded to whole planning cells (at least one cell). The lattice is centred on the
    bounding box of the reachable traversable cells: anchored at the map's corner instead, a lattice can lose its
    last row or column to the far wall and leave a strip of the room unswept. Rows run along +x, the first row
    (lowest y) left to right, the next right to left, and so on. ``fits`` (world xy -> bool) drops positions the
    simulator would refuse (its footprint test at the map's resolution), as for SCOUT's candidates.
    """
    step = max(1, round(spacing_m / grid.resolution_m))
    reachable = grid.traversable & np.isfinite(travel.dist_m)
    if not reachable.any():
        return np.zeros((0, 2))
    cells = np.argwhere(reachable)
    lo, hi = cells.min(axis=0), cells.max(axis=0)
    first = lo + ((hi - lo) % step) // 2  # equal margins at both ends of each axis
    rows = np.arange(first[0], hi[0] + 1, step)
    cols = np.arange(first[1], hi[1] + 1, step)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    cc[1::2] = cc[1::2, ::-1]  # serpentine: every other row is walked backwards
    rr, cc = rr.ravel(), cc.ravel()
    keep = reachable[rr, cc]
    if not keep.any():
        return np.zeros((0, 2))
    xy = grid.center_of(np.stack([rr[keep], cc[keep]], axis=-1))
    return xy if fits is None else xy[fits(xy)]


def sweep_viewpoints(positions_xy: np.ndarray, headings: int | Sequence[int] | np.ndarray) -> np.ndarray:
    """(sum of headings, 3) viewpoints x, y, yaw: each position turns through evenly spaced headings.

    ``headings`` is one count for every position or one count per position; the first heading of a position
    points along the direction of travel (towards the next position; the last one keeps its predecessor's).
    """
    n = len(positions_xy)
    counts = [int(headings)] * n if isinstance(headings, (int, np.integer)) else [int(h) for h in headings]
    if len(counts) != n:
        raise ValueError(f"{len(counts)} heading counts for {n} positions")
    views = []
    for p in range(n):
        if n > 1:
            d = positions_xy[p + 1] - positions_xy[p] if p + 1 < n else positions_xy[p] - positions_xy[p - 1]
            yaw0 = math.atan2(d[1], d[0])
        else:
            yaw0 = 0.0
        for h in range(counts[p]):
            views.append((positions_xy[p, 0], positions_xy[p, 1], yaw0 + h * 2.0 * math.pi / counts[p]))
    arr = np.array(views, dtype=float).reshape(-1, 3)
    arr[:, 2] = (arr[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return arr


def even_indices(n: int, k: int) -> np.ndarray:
    """``k`` increasing indices into ``range(n)`` spread evenly, first and last included (the middle for k = 1)."""
    if k <= 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    if k == 1:
        return np.array([(n - 1) // 2])
    # k <= n keeps the rounded indices distinct: consecutive targets are >= 1 apart.
    return np.round(np.linspace(0.0, n - 1, min(k, n))).astype(np.int64)


def spread_counts(total: int, n: int) -> np.ndarray:
    """``total`` split over ``n`` slots as evenly as possible (each gets floor or ceil of total / n), in order."""
    i = np.arange(n + 1)
    return np.diff((i * total) // n)


def plan_sweep(grid: PlanningGrid, travel: TravelField, *, budget: int, headings: int,
               spacing_m: float = 0.0, fits: Callable[[np.ndarray], np.ndarray] | None = None
               ) -> tuple[np.ndarray, float]:
    """The sweep's viewpoints, exactly ``budget`` of them when any lattice point is reachable, and the spacing used.

    ``spacing_m = 0`` (automatic): the sweep needs ``P = ceil(budget / headings)`` positions. Lattice pitches are
    tried from 3 m down to one planning cell, a whole cell at a time; the coarsest lattice with at least ``P``
    reachable points is taken and ``P`` of its points are kept, spread evenly along its serpentine order (first
    and last included). Why this and not padding a coarser lattice with headings: subsampling the tightest
    lattice that reaches ``P`` keeps the sweep a fair geometric one. The kept points still run row by row in
    travel order from one end of the reachable free space to the other, usually a pitch or two apart, so the
    whole area is swept, and the budget goes to positions (what covers area) instead of extra turns on the spot.
    The budget is split over the ``P`` positions as evenly as possible (``budget / P`` rounded down or up, at most
    ``headings``), so every position still makes a full turn and no single turn is cut short. When even the
    one-cell lattice has fewer than ``P`` points, all of them are used and each turns through more headings
    (``budget`` split evenly), so the budget is still spent in full. The spacing returned is the pitch of the
    lattice used (whole planning cells), 0 when no lattice point is reachable.

    ``spacing_m > 0`` (fixed lattice): the lattice with that pitch and ``headings`` per position, truncated to
    ``budget`` views; when it is shorter than the budget, its positions turn through additional evenly spaced
    headings (``budget`` split over them as evenly as possible), so both methods still get the same budget. The
    spacing returned is ``spacing_m``.

    The sweep is empty when ``budget`` < 1 or no lattice point is reachable.
    """
    empty = np.zeros((0, 3))
    if spacing_m > 0:
        positions = sweep_positions(grid, travel, spacing_m, fits)
        if budget < 1 or len(positions) == 0:
            return empty, spacing_m
        if len(positions) * headings >= budget:
            return sweep_viewpoints(positions, headings)[:budget], spacing_m
        return sweep_viewpoints(positions, spread_counts(budget, len(positions))), spacing_m
    if budget < 1:
        return empty, 0.0
    need = -(-budget // headings)
    chosen, chosen_step = np.zeros((0, 2)), 0
    # Coarse to fine: the first lattice that reaches `need` has the smallest surplus to drop; otherwise the
    # largest lattice seen is padded with headings.
    for step in range(max(1, round(AUTO_MAX_SPACING_M / grid.resolution_m)), 0, -1):
        positions = sweep_positions(grid, travel, step * grid.resolution_m, fits)
        if len(positions) >= need:
            chosen, chosen_step = positions[even_indices(len(positions), need)], step
            break
        if len(positions) > len(chosen):
            chosen, chosen_step = positions, step
    if len(chosen) == 0:
        return empty, 0.0
    return sweep_viewpoints(chosen, spread_counts(budget, len(chosen))), round(chosen_step * grid.resolution_m, 9)
