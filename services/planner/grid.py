"""The prior map M as the planner uses it: free space with the robot's footprint, travel cost, and FOV coverage.

- ``PlanningGrid``: the occupancy map resampled to ``planning_resolution_m`` (a planning cell is free only when
  every map cell inside it is free; unknown counts as not free unless ``unknown_is_free``), the traversable set
  M_free minus the robot's footprint, and an 8-connected graph over it.
- ``travel_field``: S_travel for every cell at once. One Dijkstra expansion from the robot (A* with a zero
  heuristic run to exhaustion gives the same path lengths A* gives for each goal; one search then serves all
  candidates of a decision).
- ``CoverageModel``: target cells T, covered cells C_t and FOV(v) (range-limited wedge with 2D line of sight
  against occupied map cells), for the paper's S_cov.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from common.messages import OccupancyMap

SQRT2 = math.sqrt(2.0)


class PlanningGrid:
    """Occupancy map resampled for planning. Cell (row, col) has its lower-left corner at origin + (col, row) * res."""

    def __init__(
        self,
        occ: OccupancyMap,
        *,
        resolution_m: float,
        footprint_radius_m: float,
        unknown_is_free: bool = False,
    ) -> None:
        factor = max(1, round(resolution_m / occ.resolution_m))
        self.resolution_m = occ.resolution_m * factor
        self.origin_xy = np.array([occ.origin_x_m, occ.origin_y_m])
        self.footprint_radius_m = footprint_radius_m
        fine = np.asarray(occ.grid)
        rows, cols = -(-fine.shape[0] // factor), -(-fine.shape[1] // factor)
        padded = np.full((rows * factor, cols * factor), -1, dtype=np.int16)  # padding is unknown space
        padded[: fine.shape[0], : fine.shape[1]] = fine
        blocks = padded.reshape(rows, factor, cols, factor)
        occupied_fine = blocks >= occ.occupied_threshold
        unknown_fine = blocks < 0
        #: cells that block sight and motion (any occupied map cell inside)
        self.occupied: np.ndarray = occupied_fine.any(axis=(1, 3))
        if unknown_is_free:
            self.free: np.ndarray = ~self.occupied
        else:
            self.free = ~self.occupied & ~unknown_fine.any(axis=(1, 3))
        self.shape = self.free.shape
        # Clearance of each free cell centre to the nearest non-free cell centre (the map border counts as non-free);
        # the robot's disc fits when clearance minus half a cell (the blocking cell's extent) is >= its radius.
        clearance = ndimage.distance_transform_edt(np.pad(self.free, 1, constant_values=False))[1:-1, 1:-1]
        self.clearance_m = clearance * self.resolution_m
        self.traversable: np.ndarray = self.free & (self.clearance_m - 0.5 * self.resolution_m >= footprint_radius_m)
        self._graph = self._build_graph()
        if self.traversable.any():
            _, nearest = ndimage.distance_transform_edt(~self.traversable, return_indices=True)
            self._nearest_traversable = nearest  # (2, rows, cols): row/col of the nearest traversable cell
        else:
            self._nearest_traversable = None

    # -- coordinates ----------------------------------------------------------------------------------------------
    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(…, 2) world xy -> (…, 2) integer (row, col); may lie outside the grid."""
        xy = np.asarray(xy, dtype=float)
        col = np.floor((xy[..., 0] - self.origin_xy[0]) / self.resolution_m).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin_xy[1]) / self.resolution_m).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def center_of(self, rc: np.ndarray) -> np.ndarray:
        """(…, 2) (row, col) -> (…, 2) world xy of the cell centres."""
        rc = np.asarray(rc)
        x = self.origin_xy[0] + (rc[..., 1] + 0.5) * self.resolution_m
        y = self.origin_xy[1] + (rc[..., 0] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=-1)

    def inside(self, rc: np.ndarray) -> np.ndarray:
        """Whether (…, 2) (row, col) cells lie on the grid."""
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def is_traversable_xy(self, xy: np.ndarray) -> np.ndarray:
        """Whether the robot's footprint fits at world points (…, 2) (candidates violating M_free are dropped)."""
        rc = self.cell_of(xy)
        ok = self.inside(rc)
        out = np.zeros(ok.shape, dtype=bool)
        out[ok] = self.traversable[rc[ok][:, 0], rc[ok][:, 1]]
        return out

    # -- travel ---------------------------------------------------------------------------------------------------
    def _build_graph(self) -> csr_matrix:
        rows, cols = self.shape
        n = rows * cols
        idx = np.arange(n).reshape(rows, cols)
        t = self.traversable
        src, dst, w = [], [], []
        # 4 of the 8 neighbour directions suffice for an undirected graph. Diagonal moves need both side cells
        # traversable so that paths never cut an obstacle's corner.
        for dr, dc, weight in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2)):
            r0, r1 = 0, rows - dr
            c0, c1 = max(0, -dc), cols - max(0, dc)
            a = t[r0:r1, c0:c1]
            b = t[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
            ok = a & b
            if dr and dc:
                ok &= t[r0 + dr : r1 + dr, c0:c1] & t[r0:r1, c0 + dc : c1 + dc]
            src.append(idx[r0:r1, c0:c1][ok])
            dst.append(idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok])
            w.append(np.full(int(ok.sum()), weight * self.resolution_m))
        s, d, ww = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
        return coo_matrix((ww, (s, d)), shape=(n, n)).tocsr()

    def travel_field(self, xy: tuple[float, float]) -> TravelField | None:
        """Shortest 8-connected path length (m) from the robot at ``xy`` to every cell (inf = unreachable).

        A robot whose cell is not traversable (an achieved pose close to an obstacle) is snapped to the nearest
        traversable cell and the snap distance is added. None when the map has no traversable cell at all.
        """
        if self._nearest_traversable is None:
            return None
        rc = self.cell_of(np.asarray(xy, dtype=float))
        r = int(np.clip(rc[0], 0, self.shape[0] - 1))
        c = int(np.clip(rc[1], 0, self.shape[1] - 1))
        sr, sc = int(self._nearest_traversable[0, r, c]), int(self._nearest_traversable[1, r, c])
        start_xy = self.center_of(np.array([sr, sc]))
        snap_m = float(np.hypot(*(start_xy - np.asarray(xy, dtype=float))))
        dist = dijkstra(self._graph, directed=False, indices=sr * self.shape[1] + sc)
        dist = dist.reshape(self.shape) + snap_m
        return TravelField(dist_m=dist, start_rc=(sr, sc), snap_m=snap_m)


@dataclass(frozen=True)
class TravelField:
    """Path lengths from the robot to every planning cell (S_travel), from one search."""

    dist_m: np.ndarray
    start_rc: tuple[int, int]
    snap_m: float

    def at(self, grid: PlanningGrid, xy: np.ndarray) -> np.ndarray:
        """Path length to world points (…, 2); inf outside the grid or where unreachable."""
        rc = grid.cell_of(xy)
        ok = grid.inside(rc)
        out = np.full(ok.shape, np.inf)
        out[ok] = self.dist_m[rc[ok][:, 0], rc[ok][:, 1]]
        return out


class CoverageModel:
    """Target cells T, covered cells C_t and FOV(v) for the paper's S_cov, on the planning grid.

    FOV(v) = target cells whose centre is within ``max_range_m`` of the camera, inside the horizontal field of view
    ``|bearing - yaw| <= fov_x / 2``, and in line of sight: a 2D ray from the camera cell, marched at half-cell
    steps in ``n_rays`` directions, stops at the first occupied cell (or the map border). Unknown cells do not
    block sight. The pitch and vertical field of view are not modelled (a 2D wedge).
    T = free cells that some reachable lattice position sees in some direction (``set_targets``): cells that no
    viewpoint can see (inside furniture pockets, behind walls) would otherwise make 95% coverage unreachable.
    """

    def __init__(self, grid: PlanningGrid, *, max_range_m: float, fov_x_rad: float, n_rays: int = 360) -> None:
        self.grid = grid
        self.max_range_m = max_range_m
        self.half_fov_rad = 0.5 * fov_x_rad
        self.n_rays = n_rays
        res = grid.resolution_m
        self.targets = np.zeros(grid.shape, dtype=bool)
        self.covered = np.zeros(grid.shape, dtype=bool)
        self._opaque_padded = np.pad(grid.occupied, 1, constant_values=True)  # the border stops every ray
        # Ray templates: integer cell offsets of half-cell samples along each direction.
        steps_m = np.arange(0.5 * res, max_range_m + 0.5 * res, 0.5 * res)
        phi = np.arange(n_rays) * (2.0 * math.pi / n_rays)
        self._ray_dr = np.rint(np.sin(phi)[:, None] * steps_m[None, :] / res).astype(np.int32)
        self._ray_dc = np.rint(np.cos(phi)[:, None] * steps_m[None, :] / res).astype(np.int32)
        self._steps_m = steps_m
        # Disk of cell offsets within range, with each offset's direction bin, distance and bearing.
        reach = math.ceil(max_range_m / res)
        dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        dist = np.hypot(dr, dc) * res
        keep = (dist <= max_range_m) & (dist > 0)  # the camera's own cell lies under the robot: never in view
        self._disk_dr, self._disk_dc, self._disk_dist = dr[keep], dc[keep], dist[keep]
        self._disk_bearing = np.arctan2(self._disk_dr, self._disk_dc)
        self._disk_bin = np.rint(self._disk_bearing / (2.0 * math.pi / n_rays)).astype(np.int64) % n_rays
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # -- line of sight --------------------------------------------------------------------------------------------
    def _compute(self, cells: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Visible free cells (flat indices) and their bearings from each (row, col) in ``cells`` (P, 2)."""
        out: list[tuple[np.ndarray, np.ndarray]] = []
        rows, cols = self.grid.shape
        chunk = max(1, 2_000_000 // max(1, self._ray_dr.size))
        for start in range(0, len(cells), chunk):
            cc = cells[start : start + chunk]
            rr = np.clip(cc[:, 0, None, None] + self._ray_dr[None] + 1, 0, rows + 1)
            kk = np.clip(cc[:, 1, None, None] + self._ray_dc[None] + 1, 0, cols + 1)
            blocked = self._opaque_padded[rr, kk]  # (P, n_rays, n_steps)
            first = np.argmax(blocked, axis=2)
            hit_m = self._steps_m[first]  # distance of the first opaque sample per direction
            hit_m[~blocked.any(axis=2)] = np.inf
            for p in range(len(cc)):
                r = cc[p, 0] + self._disk_dr
                c = cc[p, 1] + self._disk_dc
                ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
                ok &= self._disk_dist < hit_m[p, self._disk_bin]
                r, c = r[ok], c[ok]
                free = self.grid.free[r, c]
                out.append(((r[free] * cols + c[free]).astype(np.int64), self._disk_bearing[ok][free]))
        return out

    def visible_from(self, cells: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Cached line-of-sight sets for (P, 2) camera cells: [(flat cell indices, bearings_rad), ...]."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        keys = cells[:, 0] * self.grid.shape[1] + cells[:, 1]
        missing = sorted({int(k) for k in keys if int(k) not in self._cache})
        if missing:
            arr = np.array([[k // self.grid.shape[1], k % self.grid.shape[1]] for k in missing], dtype=np.int64)
            for k, (idx, bearing) in zip(missing, self._compute(arr), strict=True):
                order = np.argsort(bearing, kind="stable")  # sorted by bearing, for new_cells' binary searches
                self._cache[k] = (idx[order], bearing[order])
        return [self._cache[int(k)] for k in keys]

    def set_targets(self, positions_xy: np.ndarray) -> int:
        """T := free cells seen (in any direction) from these reachable positions; returns |T|."""
        self.targets[:] = False
        flat = self.targets.reshape(-1)
        cells = self.grid.cell_of(np.asarray(positions_xy, dtype=float).reshape(-1, 2))
        cells = cells[self.grid.inside(cells)]
        for idx, _ in self.visible_from(cells):
            flat[idx] = True
        return int(flat.sum())

    # -- S_cov ----------------------------------------------------------------------------------------------------
    def fov_cells(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """Flat indices of the target cells in FOV(v) for one camera pose."""
        rc = self.grid.cell_of(np.array([x_m, y_m]))
        if not bool(self.grid.inside(rc)):
            return np.zeros(0, dtype=np.int64)
        ((idx, bearing),) = self.visible_from(rc[None])
        in_wedge = np.abs((bearing - yaw_rad + math.pi) % (2.0 * math.pi) - math.pi) <= self.half_fov_rad
        idx = idx[in_wedge]
        return idx[self.targets.reshape(-1)[idx]]

    def new_cells(self, xy: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
        """|(FOV(v) ∩ T) \\ C_t| for each candidate (N, 2) positions and (N,) yaws.

        Vectorised and exact: each camera cell's visible cells are cached sorted by bearing; the uncovered ones
        of all camera cells are laid on one sorted axis (camera rank * 8π + bearing + π) and each candidate's
        wedge [yaw - fov/2, yaw + fov/2] is counted with two binary searches (split in two across ±π).
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        yaw_rad = np.asarray(yaw_rad, dtype=float).reshape(-1)
        counts = np.zeros(len(xy), dtype=np.int64)
        if len(xy) == 0:
            return counts
        cells = self.grid.cell_of(xy)
        inside = self.grid.inside(cells)
        if not inside.any():
            return counts
        keys = cells[:, 0] * self.grid.shape[1] + cells[:, 1]
        uniq, rank = np.unique(keys[inside], return_inverse=True)
        uniq_rc = np.stack([uniq // self.grid.shape[1], uniq % self.grid.shape[1]], axis=1)
        vis = self.visible_from(uniq_rc)
        lengths = np.array([len(v[0]) for v in vis], dtype=np.int64)
        idx = np.concatenate([v[0] for v in vis]) if len(vis) else np.zeros(0, np.int64)
        bearing = np.concatenate([v[1] for v in vis]) if len(vis) else np.zeros(0)
        owner = np.repeat(np.arange(len(vis)), lengths)
        uncovered = (self.targets & ~self.covered).reshape(-1)[idx]
        span = 8.0 * math.pi
        axis = (owner * span + (bearing + math.pi))[uncovered]  # sorted (bearings are cached sorted); grouped so
        # that a bearing of exactly pi lands on base + 2pi bit for bit
        base = rank * span
        yaw = yaw_rad[inside]
        lo = (yaw - self.half_fov_rad + math.pi) % (2.0 * math.pi)  # in [0, 2π) on the +π-shifted axis
        hi = lo + 2.0 * self.half_fov_rad
        first = np.minimum(hi, 2.0 * math.pi)
        n = np.searchsorted(axis, base + first, side="right") - np.searchsorted(axis, base + lo, side="left")
        wrap = hi > 2.0 * math.pi
        n[wrap] += np.searchsorted(axis, base[wrap] + hi[wrap] - 2.0 * math.pi, side="right") - np.searchsorted(
            axis, base[wrap], side="left")
        counts[inside] = n
        return counts

    def observe(self, x_m: float, y_m: float, yaw_rad: float) -> int:
        """Mark FOV(v) of an achieved pose as covered; returns the number of newly covered target cells."""
        idx = self.fov_cells(x_m, y_m, yaw_rad)
        flat = self.covered.reshape(-1)
        new = int((~flat[idx]).sum())
        flat[idx] = True
        return new

    @property
    def n_targets(self) -> int:
        return int(self.targets.sum())

    @property
    def coverage(self) -> float:
        """|C_t ∩ T| / |T| (1.0 when there is nothing to cover)."""
        n = self.n_targets
        return 1.0 if n == 0 else float((self.covered & self.targets).sum()) / n
