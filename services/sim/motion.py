"""Base motion on the prior map: reachability, a collision-free grid path, and the seeded pose-tolerance model.

The base is teleported to the goal after checking that a collision-free path exists on the occupancy map inflated
by the robot footprint (A* on the 8-connected grid; its length is the reported ``path_length_m``). A navigation
stack declares a goal reached within a tolerance, so the achieved pose is perturbed: position uniform in a disc of
radius ``tolerance_xy_m``, yaw uniform in ``[-tolerance_yaw_rad, +tolerance_yaw_rad]``, from a seeded generator.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from common.geometry import wrap_angle
from common.messages import BasePose, OccupancyMap
from common.occupancy import footprint_blocked

SQRT2 = math.sqrt(2.0)

#: Slack around the map's bounds within which a goal is still reported with its coordinates as "off the map"; goals
#: farther out are reported without formatting them at full length (a hostile 1e308 would print 309 digits).
OFF_MAP_MARGIN_M = 1.0


@dataclass(frozen=True, kw_only=True)
class MoveOutcome:
    """Result of one goal: reached or not (with a reason), the achieved pose and the path length."""

    reached: bool
    reason: str
    pose: BasePose
    path_length_m: float


class Navigator:
    """Reachability and paths for a round robot of ``footprint_radius_m`` on an ``OccupancyMap``.

    Unknown cells (-1) count as blocked: a goal the map knows nothing about is not reachable.
    """

    def __init__(self, occupancy: OccupancyMap, *, footprint_radius_m: float, tolerance_xy_m: float = 0.10,
                 tolerance_yaw_rad: float = math.radians(6.0), seed: int = 0) -> None:
        self.map = occupancy
        self.res = occupancy.resolution_m
        # A cell is free for the base centre when no blocked cell lies within the footprint radius: the same rule the
        # planner checks its candidates with (common/occupancy.py).
        self.blocked = footprint_blocked(occupancy, footprint_radius_m)
        self.footprint_radius_m = footprint_radius_m
        self.tolerance_xy_m = tolerance_xy_m
        self.tolerance_yaw_rad = tolerance_yaw_rad
        self.rng = np.random.default_rng(seed)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the map in metres."""
        h, w = self.blocked.shape
        x0, y0 = self.map.origin_x_m, self.map.origin_y_m
        return x0, y0, x0 + w * self.res, y0 + h * self.res

    def on_map(self, x_m: float, y_m: float, *, margin_m: float = 0.0) -> bool:
        """Whether (x, y) is finite and within the map's bounds grown by ``margin_m``; float comparisons only, so
        it is safe for any float (no integer conversion of a huge or infinite value)."""
        x_min, y_min, x_max, y_max = self.bounds_m
        return (math.isfinite(x_m) and math.isfinite(y_m) and x_min - margin_m <= x_m < x_max + margin_m
                and y_min - margin_m <= y_m < y_max + margin_m)

    def cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """(row, col) of a point, or None off the map (also for a non-finite or huge coordinate)."""
        if not self.on_map(x_m, y_m):
            return None  # checked before floor(): floor(1e308 / 0.05) = floor(inf) raises OverflowError
        col = math.floor((x_m - self.map.origin_x_m) / self.res)
        row = math.floor((y_m - self.map.origin_y_m) / self.res)
        if 0 <= row < self.blocked.shape[0] and 0 <= col < self.blocked.shape[1]:
            return row, col
        return None

    def why_unreachable(self, x_m: float, y_m: float) -> str:
        """'' when a base centred at (x, y) is collision-free, else the reason."""
        if not self.on_map(x_m, y_m, margin_m=OFF_MAP_MARGIN_M):
            x_min, y_min, x_max, y_max = self.bounds_m
            return (f"goal ({x_m:.3g}, {y_m:.3g}) is off the map (map spans x {x_min:.2f}..{x_max:.2f} m, "
                    f"y {y_min:.2f}..{y_max:.2f} m)")
        c = self.cell(x_m, y_m)
        if c is None:
            return f"goal ({x_m:.2f}, {y_m:.2f}) is off the map"
        if self.blocked[c]:
            return f"goal ({x_m:.2f}, {y_m:.2f}) is inside an obstacle or within {self.footprint_radius_m} m of one"
        return ""

    def start_problem(self, x_m: float, y_m: float) -> str:
        """'' when a base standing at (x, y) can move, else why not. The start cell itself may be blocked (the
        footprint may graze an obstacle, as the tolerance model allows), but when it and all eight neighbours are
        blocked the base is inside an obstacle: ``path_length_m`` finds no path from there to anywhere, and every
        goal would fail with "no collision-free path"."""
        c = self.cell(x_m, y_m)
        if c is None:
            return f"({x_m:.3g}, {y_m:.3g}) is off the map"
        h, w = self.blocked.shape
        rows, cols = slice(max(0, c[0] - 1), min(h, c[0] + 2)), slice(max(0, c[1] - 1), min(w, c[1] + 2))
        if self.blocked[rows, cols].all():
            return (f"({x_m:.2f}, {y_m:.2f}) is inside an obstacle on the map (no cell within one step of it is "
                    f"free for the {self.footprint_radius_m} m footprint): every goal would fail")
        return ""

    def path_length_m(self, start: BasePose, goal_xy: tuple[float, float]) -> float | None:
        """Length of the shortest 8-connected grid path (octile metric), None when none exists.

        The start cell is allowed to be blocked (the tolerance model may leave the base close to an obstacle)."""
        s = self.cell(start.x_m, start.y_m)
        g = self.cell(*goal_xy)
        if s is None or g is None:
            return None
        if s == g:
            return math.hypot(goal_xy[0] - start.x_m, goal_xy[1] - start.y_m)
        h, w = self.blocked.shape

        def heuristic(c: tuple[int, int]) -> float:
            dy, dx = abs(c[0] - g[0]), abs(c[1] - g[1])
            return (max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy))

        best = {s: 0.0}
        heap = [(heuristic(s), 0.0, s)]
        steps = [(dy, dx, SQRT2 if dx and dy else 1.0) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dx or dy]
        while heap:
            _, cost, c = heapq.heappop(heap)
            if c == g:
                return cost * self.res
            if cost > best.get(c, math.inf):
                continue
            for dy, dx, step in steps:
                n = (c[0] + dy, c[1] + dx)
                if not (0 <= n[0] < h and 0 <= n[1] < w) or self.blocked[n]:
                    continue
                nc = cost + step
                if nc < best.get(n, math.inf):
                    best[n] = nc
                    heapq.heappush(heap, (nc + heuristic(n), nc, n))
        return None

    def perturb(self, x_m: float, y_m: float, yaw_rad: float, *, tries: int = 20) -> BasePose:
        """The achieved pose for a goal: uniform in the tolerance disc and yaw band, resampled (up to ``tries``)
        until collision-free; the exact goal when no sample is free or the tolerances are 0."""
        for _ in range(tries):
            r = self.tolerance_xy_m * math.sqrt(self.rng.uniform())  # sqrt: uniform over the disc's area
            a = self.rng.uniform(-math.pi, math.pi)
            dyaw = self.rng.uniform(-self.tolerance_yaw_rad, self.tolerance_yaw_rad) if self.tolerance_yaw_rad else 0.0
            x, y = x_m + r * math.cos(a), y_m + r * math.sin(a)
            if not self.why_unreachable(x, y):
                return BasePose(x_m=x, y_m=y, yaw_rad=float(wrap_angle(yaw_rad + dyaw)))
        return BasePose(x_m=x_m, y_m=y_m, yaw_rad=float(wrap_angle(yaw_rad)))

    def move(self, start: BasePose, x_m: float, y_m: float, yaw_rad: float) -> MoveOutcome:
        """Plan from ``start`` to the goal; on success the achieved pose includes the tolerance perturbation."""
        reason = self.why_unreachable(x_m, y_m)
        if reason:
            return MoveOutcome(reached=False, reason=reason, pose=start, path_length_m=0.0)
        length = self.path_length_m(start, (x_m, y_m))
        if length is None:
            return MoveOutcome(reached=False, reason=f"no collision-free path to ({x_m:.2f}, {y_m:.2f})", pose=start,
                               path_length_m=0.0)
        pose = self.perturb(x_m, y_m, yaw_rad)
        return MoveOutcome(reached=True, reason="", pose=pose, path_length_m=length)
