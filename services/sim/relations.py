"""Ground-truth relations (on, inside, belong, next_to) computed from the scene's true boxes.

The rules (also in docs/sim.md), for items with world axis-aligned boxes:
- ``on(a, s)``: a rests on support surface of s: a's bottom is within ``on_tolerance_m`` of the surface height and
  a's footprint centre lies over s's footprint, and a is not ``inside`` s. The floor is not an object.
- ``inside(a, c)``: c is a container and a's bottom is more than half of a's height below c's rim (a is mostly
  within c's walls). A lamp standing in a 5 cm tray is ``on`` it, as the paper counts it.
- ``belong(a, b)``: part-to-whole, declared in the scene file (``part_of``); the paper scenes have none.
- ``next_to(a, b)`` (undirected, emitted once with a < b): a and b stand on the same surface (the same shelf board,
  the same container, or both on the floor), the horizontal gap between their footprints is at most
  ``max_gap_m``, and no third item on that surface lies between them: no third footprint (shrunk by 2 mm, so
  touching neighbours do not count) crosses the segment joining a's and b's footprint centres. This is the paper's
  "two objects are next to each other if no third object lies between them", bounded to local adjacency.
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


def _centre_xy(it: Item) -> np.ndarray:
    return (it.box_min[:2] + it.box_max[:2]) / 2.0


def compute_relations(items: list[Item], *, max_gap_m: float, on_tolerance_m: float = 0.02,
                      shrink_m: float = 0.002) -> list[Relation]:
    """All ground-truth relations of the scene, by the rules in the module docstring; sorted, duplicates-free."""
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
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                if footprint_gap_m(a, b) > max_gap_m:
                    continue
                p, q = _centre_xy(a), _centre_xy(b)
                blocked = any(
                    segment_hits_rect(p, q, c.box_min[:2] + shrink_m, c.box_max[:2] - shrink_m)
                    for c in members
                    if c.object_id not in (a.object_id, b.object_id)
                )
                if not blocked:
                    out.append(Relation(subject=a.object_id, relation="next_to", object=b.object_id))
    return sorted(out, key=lambda r: (r.relation, r.subject, r.object))


def count_by_relation(relations: list[Relation]) -> dict[str, int]:
    """Number of relations of each type."""
    counts: dict[str, int] = {}
    for r in relations:
        counts[r.relation] = counts.get(r.relation, 0) + 1
    return counts
