"""Spatial index of the graph's node boxes: which nodes lie near a box, without scanning all nodes.

Every per-frame step of the core concerns only the nodes near the frame: S_sp is 0 unless the boxes meet (so an
observation can only associate with a node whose box it meets), the duplicate merge needs overlapping boxes, an edge
only changes within ``edges.dirty_radius_m`` of a changed node, and a miss needs the node inside the camera's
frustum. ``BoxIndex`` answers "which boxes meet this box" from a uniform hash grid over x and y (rooms are wide and
low, so z needs no cells); the exact box test runs on the few boxes of the visited cells. The callers grow their
query boxes so that the answer is a superset of the nodes the formulas can select, then apply the formulas
unchanged: results are the same as scanning every node (``Psgg(..., spatial_index=False)`` does that).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from common.geometry import PinholeIntrinsics, transform_points

DEFAULT_CELL_M = 0.5  # about a tabletop object's neighbourhood: a query visits few cells, a cell holds few nodes
_EPS_M = 1e-6  # query boxes grow by this much more, so float rounding cannot drop a node the formulas would select


class BoxIndex:
    """Axis-aligned boxes by id in a uniform x-y hash grid of ``cell_m`` cells."""

    def __init__(self, cell_m: float = DEFAULT_CELL_M) -> None:
        if cell_m <= 0:
            raise ValueError(f"cell size must be positive, got {cell_m}")
        self.cell_m = cell_m
        self._cells: dict[tuple[int, int], set[int]] = {}
        self._boxes: dict[int, tuple[tuple[float, ...], tuple[int, int, int, int]]] = {}

    def __len__(self) -> int:
        return len(self._boxes)

    def __contains__(self, item_id: int) -> bool:
        return item_id in self._boxes

    def _span(self, bmin: Iterable[float], bmax: Iterable[float]) -> tuple[int, int, int, int]:
        lo, hi = list(bmin), list(bmax)
        c = self.cell_m
        return (math.floor(lo[0] / c), math.floor(lo[1] / c), math.floor(hi[0] / c), math.floor(hi[1] / c))

    def put(self, item_id: int, bmin: np.ndarray, bmax: np.ndarray) -> None:
        """Insert or move box ``item_id`` to [bmin, bmax]."""
        self.remove(item_id)
        box = tuple(float(v) for v in (*bmin, *bmax))
        span = self._span(box[:3], box[3:])
        x0, y0, x1, y1 = span
        for ix in range(x0, x1 + 1):
            for iy in range(y0, y1 + 1):
                self._cells.setdefault((ix, iy), set()).add(item_id)
        self._boxes[item_id] = (box, span)

    def remove(self, item_id: int) -> None:
        """Forget box ``item_id`` (nothing when absent)."""
        entry = self._boxes.pop(item_id, None)
        if entry is None:
            return
        x0, y0, x1, y1 = entry[1]
        for ix in range(x0, x1 + 1):
            for iy in range(y0, y1 + 1):
                cell = self._cells[(ix, iy)]
                cell.discard(item_id)
                if not cell:
                    del self._cells[(ix, iy)]

    def clear(self) -> None:
        """Forget every box."""
        self._cells.clear()
        self._boxes.clear()

    def query(self, qmin: np.ndarray, qmax: np.ndarray) -> set[int]:
        """Ids of the boxes that meet the closed box [qmin, qmax]."""
        x0, y0, x1, y1 = self._span(qmin, qmax)
        seen: set[int] = set()
        if (x1 - x0 + 1) * (y1 - y0 + 1) > 4 * max(1, len(self._cells)):
            seen = set(self._boxes)  # a query larger than the occupied grid: reading the boxes is cheaper
        else:
            for ix in range(x0, x1 + 1):
                for iy in range(y0, y1 + 1):
                    cell = self._cells.get((ix, iy))
                    if cell:
                        seen |= cell
        lo = [float(v) for v in qmin]
        hi = [float(v) for v in qmax]
        out = set()
        for i in seen:
            b = self._boxes[i][0]
            if (b[0] <= hi[0] and b[1] <= hi[1] and b[2] <= hi[2]
                    and lo[0] <= b[3] and lo[1] <= b[4] and lo[2] <= b[5]):
                out.add(i)
        return out

    def query_grown(self, bmin: np.ndarray, bmax: np.ndarray, grow_m: float) -> set[int]:
        """``query`` of [bmin, bmax] grown by ``grow_m`` (and a rounding margin) on every side."""
        g = grow_m + _EPS_M
        return self.query(np.asarray(bmin, np.float64) - g, np.asarray(bmax, np.float64) + g)


def frustum_box(intrinsics: PinholeIntrinsics, T_world_cam: np.ndarray, max_range_m: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """World box holding every point that projects into the image at a depth up to ``max_range_m``: the box of the
    camera centre and the image corners (one pixel wider) at that depth."""
    w, h = intrinsics.width, intrinsics.height
    xs = [(u - intrinsics.cx) / intrinsics.fx for u in (-1.0, w + 1.0)]
    ys = [(v - intrinsics.cy) / intrinsics.fy for v in (-1.0, h + 1.0)]
    z = max_range_m
    corners = np.array([[0.0, 0.0, 0.0]] + [[x * z, y * z, z] for x in xs for y in ys])
    world = transform_points(np.asarray(T_world_cam, np.float64), corners)
    return world.min(axis=0), world.max(axis=0)
