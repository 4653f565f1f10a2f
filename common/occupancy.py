"""The robot-footprint test on an occupancy map, shared by the simulator (which refuses goals with it) and the
planner (which checks its candidates with the same rule before they become goals)."""

from __future__ import annotations

import math

import numpy as np

from common.messages import OccupancyMap


def inflate(occupied: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells within ``radius_cells`` of an occupied cell (a disc dilation)."""
    out = occupied.copy()
    r = math.ceil(radius_cells)
    h, w = occupied.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if (dx or dy) and dx * dx + dy * dy <= radius_cells * radius_cells:
                src = occupied[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
                out[max(0, dy) : h - max(0, -dy), max(0, dx) : w - max(0, -dx)] |= src
    return out


def footprint_blocked(occupancy: OccupancyMap, footprint_radius_m: float) -> np.ndarray:
    """Map cells where a round base of ``footprint_radius_m`` centred in the cell would touch an occupied or unknown
    cell (the simulator's goal test: "inside an obstacle or within r m of one")."""
    grid = np.asarray(occupancy.grid)
    blocked = (grid >= occupancy.occupied_threshold) | (grid < 0)
    return inflate(blocked, footprint_radius_m / occupancy.resolution_m)


def base_fits(occupancy: OccupancyMap, blocked: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Whether a base centred at world points (…, 2) fits (``blocked`` from ``footprint_blocked``); off-map is False."""
    xy = np.asarray(xy, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        col = np.floor((xy[..., 0] - occupancy.origin_x_m) / occupancy.resolution_m)
        row = np.floor((xy[..., 1] - occupancy.origin_y_m) / occupancy.resolution_m)
    ok = np.isfinite(col) & np.isfinite(row) & (row >= 0) & (row < blocked.shape[0]) & (col >= 0) & (
        col < blocked.shape[1])
    out = np.zeros(ok.shape, dtype=bool)
    out[ok] = ~blocked[row[ok].astype(np.int64), col[ok].astype(np.int64)]
    return out
