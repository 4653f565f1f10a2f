"""Ground-truth relations (on, inside, belong, next_to) computed from the scene's true boxes.

The rules (also in docs/sim.md), for items with world axis-aligned boxes:
- ``on(a, s)``: a rests on support surface of s: a's bottom is within ``on_tolerance_m`` of the surface height and
  a's footprint centre lies over s's footprint, and a is not ``inside`` s. The floor is not an object.
- ``inside(a, c)``: c is a container and a's bottom is more than half of a's height below c's rim (a is mostly
  within c's walls). A lamp standing in a 5 cm tray is ``on`` it, as the paper counts it.
- ``belong(a, b)``: part-to-whole, declared in the scene file (``part_of``); the paper scenes have none.
- ``next_to(a, b)`` (undirected, emitted once with a < b), the paper's "two objects are next to each other if no
  third object lies between them": a and b stand on the same surface (the same shelf board, the same container, or
  both on the floor) and no third item on that surface lies between them, i.e. no third footprint, shrunk by
  ``shrink_m`` (2 mm, so touching neighbours do not count), crosses the segment joining a's and b's footprint
  centres. A third item's footprint is its ``footprint_xy_m`` polygon when given (e.g. the corners of an oriented
  box, so a yawed, rolled or pitched object blocks exactly what it covers) and otherwise its world axis-aligned box
  (which covers a rotated object conservatively). There is no distance bound by default (``max_gap_m=None``): two
  objects at the two ends of an otherwise empty board are next to each other, as the paper's rule says. A finite
  ``max_gap_m`` additionally requires the horizontal gap between the two footprints to be at most that, for studies
  of local adjacency only (it is not the paper's ground truth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.messages import Relation


@dataclass(frozen=True, kw_only=True)
class Item:
    """What the rules need of one object: its id, true box, and which surface it stands on.

    ``surface`` is a hashable key of the supporting surface (``("floor",)`` or ``(support_id, level)``), and
    ``support_id`` the id of the supporting item (None for the floor). ``surface_z_m`` is that surface's height.
    ``footprint_xy_m`` optionally gives points (k x 2, any order) whose convex hull is the xy footprint, e.g. the
    8 corners of a rotated object's oriented box dropped to xy; without it the footprint is the xy extent of the
    world box.
    """

    object_id: int
    box_min: np.ndarray
    box_max: np.ndarray
    surface: tuple
    support_id: int | None
    surface_z_m: float
    is_container: bool = False
    rim_z_m: float | None = None
    part_of: int | None = None
    footprint_xy_m: np.ndarray | None = None


def footprint_gap_m(a: Item, b: Item) -> float:
    """Euclidean distance between two xy footprints (0 when they touch or overlap)."""
    d = np.maximum(0.0, np.maximum(a.box_min[:2] - b.box_max[:2], b.box_min[:2] - a.box_max[:2]))
    return float(np.hypot(d[0], d[1]))


def segment_hits_rect(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the 2D segment p-q intersects the axis-aligned rectangle [lo, hi] (slab test)."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if p[k] < lo[k] or p[k] > hi[k]:
                return False
            continue
        ta, tb = (lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return False
    return True


def convex_hull_xy(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2D points (monotone chain), so that e.g. all 8 corners of a rolled box
    projected to xy can be given as a footprint: interior and repeated points are dropped."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < 3:
        return np.asarray(pts, dtype=float).reshape(-1, 2)

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for pt in seq:
            # Pop while the last turn is clockwise or straight: only left turns stay on a counter-clockwise hull.
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (pt[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (pt[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(pt)
        return out[:-1]

    return np.asarray(chain(pts) + chain(pts[::-1]), dtype=float)


def footprint_halfplanes(item: Item, *, shrink_m: float) -> np.ndarray:
    """The item's xy footprint shrunk by ``shrink_m`` as half-planes: rows (nx, ny, c) with n . x <= c inside.

    The footprint is ``item.footprint_xy_m`` (a convex polygon) when given, else the xy extent of its world box.
    Shrinking moves every edge inwards by ``shrink_m``; a footprint narrower than twice that becomes empty.
    """
    if item.footprint_xy_m is None:
        lo, hi = item.box_min[:2], item.box_max[:2]
        return np.array([[1.0, 0.0, hi[0] - shrink_m], [-1.0, 0.0, -lo[0] - shrink_m],
                         [0.0, 1.0, hi[1] - shrink_m], [0.0, -1.0, -lo[1] - shrink_m]])
    ccw = convex_hull_xy(np.asarray(item.footprint_xy_m, dtype=float).reshape(-1, 2))
    rows = []
    for a, b in zip(ccw, np.roll(ccw, -1, axis=0), strict=True):
        edge = b - a
        length_m = float(np.hypot(edge[0], edge[1]))
        if length_m < 1e-12:
            continue  # repeated corner
        normal = np.array([edge[1], -edge[0]]) / length_m  # outward for a counter-clockwise polygon
        rows.append([normal[0], normal[1], float(normal @ a) - shrink_m])
    return np.array(rows)


def segment_hits_convex(p: np.ndarray, q: np.ndarray, halfplanes: np.ndarray) -> bool:
    """Whether the 2D segment p-q meets the convex region {x: n . x <= c} (Cyrus-Beck clipping)."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for nx, ny, c in halfplanes:
        slack = c - (nx * p[0] + ny * p[1])  # >= 0 where p satisfies this half-plane
        rate = nx * d[0] + ny * d[1]
        if abs(rate) < 1e-12:
            if slack < 0:
                return False  # parallel to this edge and outside it
            continue
        t = slack / rate
        if rate > 0:
            t1 = min(t1, t)
        else:
            t0 = max(t0, t)
        if t0 > t1:
            return False
    return True


def _centre_xy(it: Item) -> np.ndarray:
    return (it.box_min[:2] + it.box_max[:2]) / 2.0


def compute_relations(items: list[Item], *, max_gap_m: float | None = None, on_tolerance_m: float = 0.02,
                      shrink_m: float = 0.002) -> list[Relation]:
    """All ground-truth relations of the scene, by the rules in the module docstring; sorted, duplicates-free.

    ``max_gap_m=None`` (the default) is the paper's next-to rule, unbounded in distance; a number also bounds the
    footprint gap of a next-to pair (not the paper's rule).
    """
    by_id = {it.object_id: it for it in items}
    out: list[Relation] = []
    for it in items:
        if it.support_id is not None:
            s = by_id[it.support_id]
            c = _centre_xy(it)
            over = bool(np.all(c >= s.box_min[:2]) and np.all(c <= s.box_max[:2]))
            rests = abs(float(it.box_min[2]) - it.surface_z_m) <= on_tolerance_m
            height = float(it.box_max[2] - it.box_min[2])
            inside = s.is_container and s.rim_z_m is not None and (s.rim_z_m - float(it.box_min[2])) > height / 2
            if over and inside:
                out.append(Relation(subject=it.object_id, relation="inside", object=s.object_id))
            elif over and rests:
                out.append(Relation(subject=it.object_id, relation="on", object=s.object_id))
        if it.part_of is not None:
            out.append(Relation(subject=it.object_id, relation="belong", object=it.part_of))

    groups: dict[tuple, list[Item]] = {}
    for it in items:
        groups.setdefault(it.surface, []).append(it)
    for members in groups.values():
        members = sorted(members, key=lambda m: m.object_id)
        blockers = {m.object_id: footprint_halfplanes(m, shrink_m=shrink_m) for m in members}
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                if max_gap_m is not None and footprint_gap_m(a, b) > max_gap_m:
                    continue
                p, q = _centre_xy(a), _centre_xy(b)
                blocked = any(segment_hits_convex(p, q, blockers[c.object_id]) for c in members
                              if c.object_id not in (a.object_id, b.object_id))
                if not blocked:
                    out.append(Relation(subject=a.object_id, relation="next_to", object=b.object_id))
    return sorted(out, key=lambda r: (r.relation, r.subject, r.object))


def count_by_relation(relations: list[Relation]) -> dict[str, int]:
    """Number of relations of each type."""
    counts: dict[str, int] = {}
    for r in relations:
        counts[r.relation] = counts.get(r.relation, 0) + 1
    return counts
